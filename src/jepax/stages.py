"""Pipeline stages under one directory, each a real `jepax` command: what `jepax demo` and
`jepax sweep` are made of.

A stage is skipped when its output exists (and is newer than what it depends on); training is
skipped when the run's meta.json says it finished its budget, and otherwise resumes from
``ckpt/last.ckpt``. So a second invocation, or one after an interruption, redoes only what is
missing.
"""

from __future__ import annotations

import json
import shutil
import time
from pathlib import Path

from jepax import signals
from jepax.cli import main as jepax
from jepax.locks import DirLock


def run_finished(run: Path) -> bool:
    """Whether ``run/meta.json`` records a finished training budget."""
    meta = run / "meta.json"
    try:
        return bool(json.loads(meta.read_text()).get("training", {}).get("finished"))
    except (OSError, ValueError):
        return False


class Stages:
    """The stages of one experiment directory, timed, with one console line per stage."""

    def __init__(self, out: Path, label: str = "demo", fresh: bool = False):
        self.t0 = time.time()
        self.out = out
        self.label = label
        self.fresh = fresh
        self.timings: dict[str, float] = {}

    def run(self, name: str, done: Path | None, argv: list[str], after: Path | None = None):
        """Run `jepax <argv>` unless `done` exists (and is newer than `after`, when given)."""
        stamp = f"[{self.label} {time.time() - self.t0:6.0f}s]"
        if (
            done is not None
            and done.exists()
            and (after is None or done.stat().st_mtime >= after.stat().st_mtime)
        ):
            print(f"{stamp} {name}: reusing {done}")
            return
        print(f"{stamp} {name}: jepax {' '.join(argv)}", flush=True)
        t = time.time()
        jepax(argv)
        signals.check()  # never start the next stage after a stop signal
        self.timings[name] = time.time() - t

    @staticmethod
    def start(out: str | Path, fresh: bool, label: str = "demo") -> Stages:
        """A fresh or reused directory, at most 2 torch threads (the CPU default).

        Use as ``with Stages.start(out, fresh) as s:``: the directory is locked for the block
        (a second demo or sweep on it refuses at once), and ``fresh`` empties it only once
        the lock is held, so it never deletes what another live process is writing.
        """
        import torch

        s = Stages(Path(out), label, fresh)
        if torch.get_num_threads() > 2:
            torch.set_num_threads(2)
        return s

    def __enter__(self) -> Stages:
        self.lock = DirLock(self.out, "experiment")
        self.lock.acquire()
        if self.fresh:  # everything but our own lock
            for p in self.out.iterdir():
                if p.is_dir():
                    shutil.rmtree(p)
                elif p != self.lock.file:
                    p.unlink()
        return self

    def __exit__(self, *exc) -> None:
        self.lock.release()

    def train_and_probe(
        self,
        arm: str,
        corpus: Path,
        preset: str,
        seed: int,
        name: str | None = None,
        train_overrides: list[str] = (),
    ) -> Path:
        """`jepax train`, `probe latents`, `probe forecast` and `probe decode` for one arm.

        Args:
            arm: the arm to train.
            corpus: the corpus directory.
            preset: size preset of every stage.
            seed: the training seed.
            name: run directory name under ``<out>/runs`` (default: the arm).
            train_overrides: extra ``jepax train`` overrides (``train.steps=912``, ...).
        """
        run = self.out / "runs" / (name or arm)
        ev = run / "eval"
        p = f"preset={preset}"
        argv = [
            "train",
            f"arm={arm}",
            f"data={corpus}",
            p,
            f"out={run}",
            f"seed={seed}",
            "train.progress=false",
            *train_overrides,
        ]
        self.run(f"train {run.name}", run / "meta.json" if run_finished(run) else None, argv)
        self.run(
            f"latents {run.name}",
            ev / "latents.npz",
            ["probe", "latents", f"run={run}", f"data={corpus}", f"out={ev / 'latents.npz'}"],
            after=run / "deploy" / "weights.pt",
        )
        for kind in ("forecast", "decode"):  # the protocol follows the corpus (probe.protocol=auto)
            self.run(
                f"{kind} {run.name}",
                ev / f"{kind}.json",
                ["probe", kind, f"latents={ev / 'latents.npz'}", p, f"out={ev}", "progress=false"],
                after=ev / "latents.npz",
            )
        return run

    def control(self, arm: str, run: Path, corpus: Path, preset: str, planner: list[str]):
        """`jepax control` of a trained run (two videos), skipped when its control.json is
        newer than the deployed weights."""
        self.run(
            f"control {run.name}",
            run / "eval" / "control.json",
            [
                "control",
                f"run={run}",
                f"data={corpus}",
                *planner,
                f"preset={preset}",
                f"out={run / 'eval'}",
                "videos=2",
            ],
            after=run / "deploy" / "weights.pt",
        )

    def references(self, corpus: Path, preset: str) -> list[str]:
        """Random and expert control rows on the same scenarios."""
        refs = []
        for ref in ("random", "expert"):
            d = self.out / "refs" / ref
            refs.append(str(d))
            self.run(
                f"control {ref}",
                d / "control.json",
                ["control", f"data={corpus}", f"planner={ref}", f"preset={preset}", f"out={d}"],
            )
        return refs

    def report(
        self,
        runs: list[str],
        refs: list[str],
        corpus: Path,
        name: str = "report",
        note: str | None = None,
    ) -> Path:
        """`jepax report` over ``runs`` and ``refs`` into ``<out>/<name>`` (with ``note``, a
        markdown text, under its title); prints it."""
        report = self.out / name
        argv = ["report", f"runs=[{','.join(runs)}]", f"refs=[{','.join(refs)}]", f"out={report}"]
        if note:
            path = self.out / f"{name}_note.md"
            path.write_text(note)
            argv.append(f"note={path}")
        self.run("report", None, argv)
        total = time.time() - self.t0
        print(
            f"[{self.label} {total:6.0f}s] done. Stage times (s): "
            + ", ".join(f"{k} {v:.0f}" for k, v in self.timings.items())
        )
        print(f"report: {report / 'report.md'}\ncorpus: {corpus}\nruns: {self.out / 'runs'}")
        print((report / "report.md").read_text())
        return report / "report.md"
