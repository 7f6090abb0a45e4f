"""The `jepax` command: `jepax <command> [key=value ...]` (Hydra overrides).

    jepax demo [preset=tiny] [out=runs/demo] [fresh=true]  # the whole pipeline, then a report
    jepax collect preset=smoke out=data/smoke          # calibrate, collect, merge a corpus
    jepax collect preset=paper out=/data/jepax shard_index=3 shard_count=64 stage=collect
    jepax collect out=/data/jepax stage=merge           # after an array job
    jepax collect suite=tworoom preset=tiny out=data/tworoom  # LeWM's Push-T/Two-Room/Cube/Reacher
    jepax experts episodes=50 out=runs/experts          # success of the scripted experts
    jepax train arm=jepax data=data/smoke preset=smoke out=runs/jepax-smoke
    jepax probe forecast latents=runs/z.npz out=runs/probe probe.steps=3000 probe.head=residual
    jepax probe decode latents=runs/z.npz out=runs/probe      # decode.json (needs `target`)
    jepax probe rank latents=runs/z.npz out=runs/probe rank.ks=[32,16]
    jepax probe latents run=runs/jepax data=data/smoke out=runs/z.npz  # encode a corpus
    jepax probe imagine run=runs/jepax data=data/smoke out=runs/imagine  # Figure 9 rollouts
    jepax train-action-prior data=data/smoke out=runs/prior preset=smoke  # z-CEM's action VAE
    jepax control run=runs/jepax data=data/smoke planner=zcem planner.prior=runs/prior/action_prior
    jepax control data=data/smoke planner=random|expert   # reference rows, same scenarios
    jepax stats a=runs/a/eval b=runs/b/eval              # paired sign-flip + McNemar
    jepax report runs=[runs/visual,runs/jepax] refs=[runs/random] out=runs/report
    jepax sweep data=data/tw arms=[visual,jepax] seeds=[0,1,2] out=runs/sweep  # arms x seeds
    jepax import-lewm src=tworoom.h5 env=tworoom out=data/tworoom   # LeWM's released datasets
    jepax show run=runs/jepax          # what a run (or corpus=<dir>) is, in a few lines
    jepax export run=runs/jepax out=ckpt/jepax [layout=swm|lewm-repo]  # for swm's load_pretrained

A token without `=` right after the command names a sub-command and becomes `kind=<token>`
(`jepax probe forecast` is `jepax probe kind=forecast`; kinds: jepax.eval.probes.dispatch.PROBES).

`preset=smoke|tiny|paper` selects the size presets of the command's config groups; every other
key overrides one field. The resolved config is printed and saved beside the results.
"""

from __future__ import annotations

import os
import sys

from omegaconf import DictConfig

from jepax import commands
from jepax.commands import Command
from jepax.demo import demo
from jepax.envs.suites import UnknownSuiteError
from jepax.errors import UsageError
from jepax.sweep import sweep

COMMANDS: dict[str, Command] = {**commands.STAGE_COMMANDS, demo.name: demo, sweep.name: sweep}
"""Every `jepax` command (`jepax.commands.Command`: its config, preset groups, schema and
function): the job commands, then the two made of them."""


def command_named(name: str) -> Command:
    """The command ``name``, or one line listing the commands."""
    if name not in COMMANDS:
        raise SystemExit(f"unknown command {name!r}; commands: {', '.join(COMMANDS)}")
    return COMMANDS[name]


def compose(command: str, overrides: list[str]) -> DictConfig:
    """The config of ``jepax <command> <overrides>`` (`jepax.commands.compose`); a bad
    argument exits with one line."""
    try:
        return commands.compose(command_named(command), overrides)
    except (UsageError, UnknownSuiteError) as e:
        raise SystemExit(str(e)) from None


def _variant(command: str, overrides: list[str]) -> tuple[str, tuple[str, ...]]:
    """(primary config, preset groups) of ``jepax <command> <overrides>``
    (`jepax.commands.variant`)."""
    try:
        return commands.variant(command_named(command), overrides)
    except UnknownSuiteError as e:
        raise SystemExit(str(e)) from None


def _debug() -> bool:
    """Tracebacks for anticipated errors too (``-v`` / ``--verbose`` or ``JEPAX_DEBUG=1``)."""
    return os.environ.get("JEPAX_DEBUG", "") not in ("", "0")


def main(argv: list[str] | None = None) -> None:
    argv = sys.argv[1:] if argv is None else argv
    if any(a in ("-v", "--verbose") for a in argv):
        os.environ["JEPAX_DEBUG"] = "1"
        argv = [a for a in argv if a not in ("-v", "--verbose")]
    if not argv or argv[0] in ("-h", "--help", "help"):
        print(__doc__)
        return
    command, overrides = argv[0], argv[1:]
    if any(a in ("-h", "--help") for a in overrides):
        from jepax.cli_help import command_help

        print(command_help(command_named(command)))
        return
    cmd = command_named(command)
    if overrides and "=" not in overrides[0]:  # `jepax probe forecast ...`: a sub-command
        overrides = [f"kind={overrides[0]}", *overrides[1:]]
    from jepax import signals
    from jepax.data.corpus import CorpusError
    from jepax.errors import JobFailedError
    from jepax.eval.probes.latents import LatentsFileError
    from jepax.identity import RunMismatchError
    from jepax.locks import LockedError
    from jepax.models.lewm_interop import CheckpointError

    try:
        cfg = cmd.configure(overrides)  # composed and checked: nothing has run yet
    except (UsageError, UnknownSuiteError) as e:
        if _debug():
            raise
        raise SystemExit(str(e)) from None
    previous = signals.install()
    try:
        cmd(cfg)
        signals.check()  # a signal whose exception was swallowed still stops the job
    except signals.Interrupted as e:
        # Everything on disk is whole (atomic writes) and resumable: say so, exit 128 + n.
        print(
            f"jepax {command}: stopped by {e.name}; what is written is kept and the same "
            "command resumes from it",
            file=sys.stderr,
            flush=True,
        )
        raise SystemExit(e.exit_code) from None
    except (UsageError, JobFailedError) as e:
        if _debug():
            raise
        text = str(e)  # most messages name their command already
        prefix = "" if text.startswith("jepax ") else f"jepax {command}: "
        raise SystemExit(prefix + text) from None
    except (
        CorpusError,
        LatentsFileError,
        FileNotFoundError,
        RunMismatchError,
        LockedError,
        FloatingPointError,
        NotADirectoryError,
        PermissionError,
        UnknownSuiteError,
        CheckpointError,
    ) as e:
        if _debug():
            raise
        # Anticipated faults: one clear line naming the file or value, not a traceback.
        text = str(e)
        raise SystemExit(
            text if text.startswith("jepax ") else f"jepax {command}: {text}"
        ) from None
    finally:
        signals.restore(previous)


if __name__ == "__main__":
    main()
