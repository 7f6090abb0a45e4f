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

import functools
import os
import sys
from pathlib import Path

from omegaconf import DictConfig, OmegaConf

from jepax.conf import PRESETS
from jepax.envs.suites import (
    DEFAULT_SUITE,
    UnknownSuiteError,
    corpus_suite,
    record_suite,
    suite_named,
)
from jepax.pipelines import default_out, pipeline_of

COMMANDS = {
    # command: (primary config name, config groups that `preset=` selects)
    "collect": ("collect", ("collect",)),
    "train": ("jepax_train", ("model", "train")),
    "experts": ("experts", ()),
    "control": ("control", ("search", "control")),
    "stats": ("stats", ()),
    "report": ("report", ()),
    "demo": ("demo", ("demo",)),
    "sweep": ("sweep", ()),
    "probe": ("probe", ("probe",)),
    "train-action-prior": ("action_prior", ("prior",)),
    "import-lewm": ("import_lewm", ()),
    "show": ("show", ()),
    "export": ("export", ()),
}


def compose(command: str, overrides: list[str]) -> DictConfig:
    """Compose the config of `command` from the packaged YAML and `key=value` overrides."""
    from hydra import compose as hydra_compose
    from hydra import initialize_config_module

    if command not in COMMANDS:
        raise SystemExit(f"unknown command {command!r}; commands: {', '.join(COMMANDS)}")
    name, groups = _variant(command, overrides)
    out: list[str] = []
    for o in overrides:
        if "=" not in o:
            raise SystemExit(f"arguments are key=value overrides, got {o!r}")
        key, value = o.split("=", 1)
        if key == "preset":
            if value not in PRESETS:
                raise SystemExit(f"preset must be one of {', '.join(PRESETS)}, got {value!r}")
            out += [f"{g}={value}" for g in groups]
            if command == "train" or not groups:  # a plain `preset` field of the schema
                out.append(f"preset={value}")
        else:
            out.append(o)
    if command == "train":
        from jepax.train import epoch_budget

        out = epoch_budget(out)
    _register_schemas()
    with initialize_config_module("jepax.conf", version_base=None):
        try:
            return hydra_compose(config_name=name, overrides=out)
        except Exception as e:  # Hydra's own errors already name the bad key / group option
            raise SystemExit(f"jepax {command}: bad arguments: {_explain(e)}") from None


def _explain(e: BaseException) -> str:
    """Hydra's message plus OmegaConf's reason (the expected type, the unknown key), one line."""
    msg = str(e).splitlines()[0]
    cause = e.__cause__ or e.__context__
    if cause is not None and "$VALUE" not in str(cause):
        reason = str(cause).splitlines()[0]
        key = next(
            (
                ln.split(":", 1)[1].strip()
                for ln in str(cause).splitlines()
                if ln.strip().startswith("full_key:")
            ),
            None,
        )
        msg += f": {reason}" + (f" (key {key})" if key and key not in reason else "")
    return msg


def _variant(command: str, overrides: list[str]) -> tuple[str, tuple[str, ...]]:
    """(primary config, preset groups) of `command`: its suite's pipeline's own
    (`jepax.pipelines.Pipeline.config`) where it has one (the single-task envs' `collect` and
    `control`), else the command's."""
    values = dict(o.split("=", 1) for o in overrides if "=" in o)
    try:
        suite = command_suite(command, values)
    except UnknownSuiteError as e:
        raise SystemExit(str(e)) from None
    return pipeline_of(suite).config(command) or COMMANDS[command]


def command_suite(command: str, values: dict):
    """The suite a command works in: its `suite=` (`collect`, `demo`), else, for `control`,
    the suite of its corpus (`data=`), else the default suite."""
    if values.get("suite"):  # LeWMControlConfig's suite is None: "the corpus's"
        return suite_named(values["suite"])
    if command == "control":
        return corpus_suite(values.get("data"))
    return suite_named(DEFAULT_SUITE)


def _register_schemas() -> None:
    """Structured schemas, so that unknown keys and wrong types fail at composition."""
    from hydra.core.config_store import ConfigStore

    from jepax.collect.config import CollectConfig, ExpertsConfig
    from jepax.collect.lewm_import import ImportLeWMConfig
    from jepax.collect.single_task import LeWMCollectConfig
    from jepax.demo import DemoConfig
    from jepax.eval.control.config import ControlConfig
    from jepax.eval.control.single_task import LeWMControlConfig
    from jepax.eval.probes.config import ProbeConfig
    from jepax.eval.report.config import ReportConfig, StatsConfig
    from jepax.models.lewm_interop import ExportConfig
    from jepax.plan.config import register_configs as register_plan_configs
    from jepax.show import ShowConfig
    from jepax.sweep import SweepConfig
    from jepax.train import register_configs as register_train_configs

    register_train_configs()  # jepax_train_schema
    register_plan_configs()  # action_prior_schema, planner/schema
    cs = ConfigStore.instance()
    cs.store(name="collect_schema", node=CollectConfig)
    cs.store(name="experts_schema", node=ExpertsConfig)
    cs.store(name="probe_schema", node=ProbeConfig)
    cs.store(name="control_schema", node=ControlConfig)
    cs.store(name="stats_schema", node=StatsConfig)
    cs.store(name="report_schema", node=ReportConfig)
    cs.store(name="demo_schema", node=DemoConfig)
    cs.store(name="sweep_schema", node=SweepConfig)
    cs.store(name="import_lewm_schema", node=ImportLeWMConfig)
    cs.store(name="show_schema", node=ShowConfig)
    cs.store(name="export_schema", node=ExportConfig)
    cs.store(name="collect_single_task_schema", node=LeWMCollectConfig)
    cs.store(name="control_single_task_schema", node=LeWMControlConfig)


POSITIVE_KEYS = frozenset(
    "epochs steps batch_size batch image_size episodes_per_shard shard_count heads depth width "
    "samples iterations elites patch_size num_layers num_heads mlp_dim hidden_size hidden "
    "horizon embed_dim dim_head ffn_dim history n_mc episode_steps val_points log_every "
    "sigreg_num_proj max_iters jobs".split()
)
"""Integer settings that count something: 0 or less is rejected before anything runs."""
NONNEGATIVE_KEYS = frozenset("workers num_workers shard_index episodes rollouts".split())
"""Integer settings where 0 is meaningful but a negative value is not (and every `*seed`)."""


def check_ranges(cfg, path: str = "") -> None:
    """Reject counts < 1, and negative seeds, indices and episode counts, naming the key."""
    items = cfg.items() if hasattr(cfg, "items") else enumerate(cfg)
    for k, v in items:
        in_list = isinstance(k, int)
        key = f"{path}.{k}" if path and not in_list else path if in_list else str(k)
        leaf = key.rsplit(".", 1)[-1]
        shown = f" ({path}[{k}] = {v})" if in_list else f", got {v}"
        if isinstance(v, bool) or v is None:
            continue
        if isinstance(v, (int, float)):
            if isinstance(v, int) and leaf in POSITIVE_KEYS and v < 1:
                raise SystemExit(f"{key} must be an integer >= 1{shown}")
            nonneg = leaf in NONNEGATIVE_KEYS or "seed" in leaf or path.endswith("episodes")
            if nonneg and v < 0:
                raise SystemExit(f"{key} must be >= 0{shown}")
        elif hasattr(v, "items") or (hasattr(v, "__iter__") and not isinstance(v, str)):
            check_ranges(v, key)


def check_out(command: str, cfg) -> None:
    """`out=` must name a directory we can create or write (a file for `probe latents`)."""
    out = cfg.get("out")
    if not out:
        return
    p = Path(out)
    wants_file = command == "probe" and cfg.get("kind") == "latents"
    if wants_file and p.is_dir():
        raise SystemExit(f"jepax {command}: out={out} is a directory; latents go to a .npz file")
    if not wants_file and p.exists() and not p.is_dir():
        raise SystemExit(f"jepax {command}: out={out} is an existing file, not a directory")
    probe = p.parent if wants_file or not p.exists() else p
    while not probe.exists():
        probe = probe.parent
    if not probe.is_dir() or not os.access(probe, os.W_OK | os.X_OK):
        raise SystemExit(f"jepax {command}: out={out} is not writable ({probe} is read-only)")


def cmd_collect(cfg: DictConfig) -> None:
    suite = command_suite("collect", dict(cfg))
    pipeline_of(suite).collect(suite, cfg)


def cmd_experts(cfg: DictConfig) -> None:
    from jepax.collect.config import ExpertsConfig
    from jepax.envs.tabletop.evaluate import run
    from jepax.envs.tabletop.tasks import known_configs

    c = OmegaConf.to_object(OmegaConf.merge(OmegaConf.structured(ExpertsConfig), cfg))
    path = run(known_configs(c.configs), c.episodes, c.k, c.seed, c.out or default_out("experts"))
    print(f"expert results written to {path}")


def cmd_train(cfg: DictConfig) -> None:
    from jepax.data.corpus import open_corpus
    from jepax.data.windows import WindowDataset
    from jepax.objectives import get_arm
    from jepax.train import Derived, resolve_config, train

    try:
        cfg = resolve_config(cfg)
    except ValueError as e:
        raise SystemExit(f"jepax train: {e}") from None
    if not cfg.data:
        raise SystemExit("jepax train needs data=<corpus dir> (made by `jepax collect`)")
    manifest = open_corpus(Path(cfg.data))
    if manifest["image_size"] != cfg.model.vision.image_size:
        raise SystemExit(
            f"corpus {cfg.data} has {manifest['image_size']} px frames but the model expects "
            f"{cfg.model.vision.image_size} px (model.vision.image_size); collect with the same "
            "preset or override one of them"
        )
    # The corpus fixes the action encoder's input width: a derived value, recorded in the run's
    # resolved.yaml and meta.json, not written into its config.yaml.
    chunk = manifest.get("action", {}).get("chunk_dim", cfg.model.action_dim)
    derived = []
    if chunk != cfg.model.action_dim:
        print(
            f"jepax train: model.action_dim {cfg.model.action_dim} -> {chunk} (the corpus's chunk)"
        )
        derived.append(Derived("model.action_dim", chunk, "the corpus's action chunk width"))
    partner = cfg.seed if get_arm(cfg.arm).partner else None
    # The cache budget is for all processes: every DataLoader worker holds its own copy.
    cache = cfg.train.frame_cache_mb / max(1, cfg.train.num_workers)
    train_ds = WindowDataset(
        cfg.data, "train", history=cfg.model.history, partner_seed=partner, frame_cache_mb=cache
    )
    # Validation evaluates the arm's own objective on held-out episodes: for shuffle, with the
    # validation episodes deranged the same way, so its val curve is its training loss's.
    val_partner = partner
    eps = manifest["episodes"]
    long_enough = [
        i for i in manifest["splits"].get("val", []) if eps[i]["length"] > cfg.model.history
    ]
    if partner is not None and len(long_enough) < 2:
        print(
            "jepax train: the val split has < 2 episodes, too few to derange: shuffle is "
            "validated on the true pairing"
        )
        val_partner = None
    val_ds = WindowDataset(
        cfg.data, "val", history=cfg.model.history, partner_seed=val_partner, frame_cache_mb=cache
    )
    cfg.out = cfg.out or default_out(f"train-{cfg.arm}")
    print(
        f"jepax train: arm={cfg.arm} preset={cfg.preset} data={cfg.data} "
        f"({len(train_ds)} train / {len(val_ds)} val windows) -> {cfg.out}"
    )
    from jepax.identity import corpus_fingerprint

    run_dir = train(
        cfg, train_ds, val_ds, corpus_fingerprint=corpus_fingerprint(manifest), derived=derived
    )
    print(f"run directory: {run_dir} (deployed model: {run_dir / 'deploy'})")


def cmd_probe(cfg: DictConfig) -> None:
    from jepax.eval.probes.dispatch import run_probe

    run_probe(cfg, default_out=default_out(f"probe-{cfg.kind}"))


def cmd_train_action_prior(cfg: DictConfig) -> None:
    from jepax.plan.action_vae import train_action_prior
    from jepax.plan.config import ActionPriorRunConfig

    c = OmegaConf.to_object(OmegaConf.merge(OmegaConf.structured(ActionPriorRunConfig), cfg))
    if not c.data:
        raise SystemExit("jepax train-action-prior needs data=<corpus directory>")
    c.out = c.out or default_out("action-prior")
    print(f"jepax train-action-prior: preset={c.preset} data={c.data} -> {c.out}")
    path = train_action_prior(c)
    print(f"action prior written to {path}")


def cmd_control(cfg: DictConfig) -> None:
    suite = command_suite("control", dict(cfg))
    pipeline_of(suite).control(suite, cfg)


def cmd_stats(cfg: DictConfig) -> None:
    import json

    from jepax.data.corpus import write_json_atomic
    from jepax.eval.report.config import StatsConfig
    from jepax.eval.stats import compare_control

    c = OmegaConf.to_object(OmegaConf.merge(OmegaConf.structured(StatsConfig), cfg))
    if not c.a or not c.b:
        raise SystemExit("jepax stats needs a=<control.json> b=<control.json>")
    paths = [Path(p) / "control.json" if Path(p).is_dir() else Path(p) for p in (c.a, c.b)]
    for p in paths:
        if not p.is_file():
            raise SystemExit(f"{p}: no such control.json")
    a, b = (json.loads(p.read_text()) for p in paths)
    try:
        res = compare_control(a, b, c.n_mc, c.seed)
    except ValueError as e:
        raise SystemExit(f"jepax stats: {e}") from None
    res = {"a": str(paths[0]), "b": str(paths[1]), "comparisons": res}
    out = Path(c.out) if c.out else paths[0].parent
    out.mkdir(parents=True, exist_ok=True)
    if c.rollouts:
        from jepax.eval.control.paired import paired_rollouts

        suite = record_suite(a)
        res["paired_rollouts"] = paired_rollouts(
            a,
            b,
            out,
            functools.partial(pipeline_of(suite).replay, suite),
            tuple(c.labels),
            c.rollouts,
        )
    write_json_atomic(out / "stats.json", res)
    for name, r in res["comparisons"].items():
        print(
            f"{name:10s} a {r['success_a']:.2f}  b {r['success_b']:.2f}  "
            f"sign-flip p {r['sign_flip']['p_value']:.2g}  McNemar p {r['mcnemar']['p_value']:.2g}"
        )
    print(f"stats written to {out / 'stats.json'}")


def cmd_report(cfg: DictConfig) -> None:
    from jepax.eval.report.build import build_report
    from jepax.eval.report.config import ReportConfig

    c = OmegaConf.to_object(OmegaConf.merge(OmegaConf.structured(ReportConfig), cfg))
    if not c.runs:
        raise SystemExit("jepax report needs runs=[<run dir>,...]")
    try:
        path = build_report(
            c.runs,
            c.refs,
            c.out or default_out("report"),
            c.n_mc,
            c.note,
            c.convergence,
            baseline=c.baseline,
            allow_mixed=c.allow_mixed,
        )
    except FileNotFoundError as e:
        raise SystemExit(f"jepax report: {e}") from None
    print(f"report written to {path}")


def cmd_demo(cfg: DictConfig) -> None:
    from jepax.demo import DemoConfig

    c = OmegaConf.to_object(OmegaConf.merge(OmegaConf.structured(DemoConfig), cfg))
    if c.steps is not None and c.steps < 1:
        raise SystemExit(f"jepax demo: steps must be >= 1 (or null), got {c.steps}")
    suite = command_suite("demo", {"suite": c.suite})
    c.out = c.out or f"runs/demo-{suite.name}"
    pipeline_of(suite).demo(suite, c, main)


def cmd_sweep(cfg: DictConfig) -> None:
    from jepax.sweep import SweepConfig, run_sweep

    c = OmegaConf.to_object(OmegaConf.merge(OmegaConf.structured(SweepConfig), cfg))
    c.out = c.out or default_out("sweep")
    print(f"jepax sweep: arms={c.arms} seeds={c.seeds} steps={c.steps} data={c.data} -> {c.out}")
    run_sweep(c, main)


def cmd_import_lewm(cfg: DictConfig) -> None:
    from jepax.collect.lewm_import import ImportLeWMConfig, LeWMImportError, import_lewm

    c = OmegaConf.to_object(OmegaConf.merge(OmegaConf.structured(ImportLeWMConfig), cfg))
    if not c.src or not c.env:
        raise SystemExit(
            "jepax import-lewm needs src=<LeWM .h5 file> env=<pusht|tworoom|cube|reacher>"
        )
    c.out = c.out or default_out(f"lewm-{c.env}")
    print(f"jepax import-lewm: {c.src} (env={c.env}, frameskip={c.frameskip}) -> {c.out}")
    try:
        out = import_lewm(c)
    except LeWMImportError as e:
        raise SystemExit(f"jepax import-lewm: {e}") from None
    print(f"corpus written to {out} (manifest: {Path(out) / 'manifest.json'})")


def cmd_show(cfg: DictConfig) -> None:
    from jepax.show import ShowConfig, show

    c = OmegaConf.to_object(OmegaConf.merge(OmegaConf.structured(ShowConfig), cfg))
    print("\n".join(show(c)))


def cmd_export(cfg: DictConfig) -> None:
    from jepax.models.lewm_interop import ExportConfig, export_checkpoint

    c = OmegaConf.to_object(OmegaConf.merge(OmegaConf.structured(ExportConfig), cfg))
    if not c.run or not c.out:
        raise SystemExit(
            "jepax export needs run=<jepax run dir or LeWM checkpoint> out=<folder> "
            "[layout=swm|lewm-repo]"
        )
    try:
        out = export_checkpoint(c)
    except (ValueError, FileNotFoundError) as e:
        raise SystemExit(f"jepax export: {e}") from None
    print(f"jepax export: {c.run} -> {out} (layout={c.layout}: weights.pt + config.json)")


HANDLERS = {
    "collect": cmd_collect,
    "train": cmd_train,
    "experts": cmd_experts,
    "probe": cmd_probe,
    "train-action-prior": cmd_train_action_prior,
    "control": cmd_control,
    "stats": cmd_stats,
    "report": cmd_report,
    "demo": cmd_demo,
    "sweep": cmd_sweep,
    "import-lewm": cmd_import_lewm,
    "show": cmd_show,
    "export": cmd_export,
}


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
        if command not in COMMANDS:
            raise SystemExit(f"unknown command {command!r}; commands: {', '.join(COMMANDS)}")
        from jepax.cli_help import command_help

        print(command_help(command, COMMANDS[command][1]))
        return
    if overrides and "=" not in overrides[0]:  # `jepax probe forecast ...`: a sub-command
        overrides = [f"kind={overrides[0]}", *overrides[1:]]
    cfg = compose(command, overrides)
    check_ranges(OmegaConf.to_container(cfg, resolve=True))
    check_out(command, cfg)
    from jepax import signals
    from jepax.data.corpus import CorpusError
    from jepax.errors import JobFailedError, UsageError
    from jepax.eval.probes.latents import LatentsFileError
    from jepax.identity import RunMismatchError
    from jepax.locks import LockedError

    previous = signals.install()
    try:
        HANDLERS[command](cfg)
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
    ) as e:
        if _debug():
            raise
        # Anticipated faults: one clear line naming the file or value, not a traceback.
        raise SystemExit(f"jepax {command}: {e}") from None
    finally:
        signals.restore(previous)


if __name__ == "__main__":
    main()
