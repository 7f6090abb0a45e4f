"""Every `jepax` command as a function of its composed config, and the one path that composes it.

    from jepax import commands

    cfg = commands.train.configure(["arm=jepax", "data=data/smoke", "preset=smoke"])
    run_dir = commands.train(cfg)               # what `jepax train arm=jepax ...` does

A `Command` is a name, its primary Hydra config, the config groups ``preset=`` selects, its
structured schema and the function that runs it. ``configure`` composes the config from
``key=value`` overrides exactly as the command line does (presets, schema checks, ranges, the
``out=`` check); calling the command runs it and returns what it made. Commands raise
exceptions (`jepax.errors.UsageError` for bad input, the libraries' own for bad files); only
the CLI (`jepax.cli.main`) turns them into one line and an exit code.

The pipelines made of commands (`jepax demo`, `jepax sweep`, above this module) call these
functions for their stages (`jepax.experiment`, each run by `jepax.stages.Stages.run`), so a
stage is composed and validated like a user's command and its log opens with the command line
that reruns it.
"""

from __future__ import annotations

import functools
import json
import os
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from omegaconf import DictConfig, OmegaConf

from jepax import conf
from jepax.envs.suites import (
    DEFAULT_SUITE,
    corpus_suite,
    record_suite,
    suite_named,
)
from jepax.errors import UsageError
from jepax.pipelines import default_out, pipeline_of


@dataclass(frozen=True)
class Command:
    """One `jepax` command: ``cmd.configure(overrides)`` composes its config, ``cmd(cfg)`` runs
    it."""

    name: str
    """As typed after `jepax` (``train-action-prior``)."""
    config: str
    """Its primary Hydra config under ``jepax/conf`` (a suite family may swap it:
    `jepax.pipelines.Pipeline.config`)."""
    groups: tuple[str, ...]
    """The config groups ``preset=<name>`` selects."""
    schema: Callable[[], type]
    """Returns the structured schema of its config (the keys `jepax <command> --help`
    lists), imported when asked."""
    run: Callable[[DictConfig], Any]
    """The function: composed config -> what it made (a directory or file, usually)."""
    prepare: Callable[[list[str]], list[str]] | None = None
    """Rewrites the expanded overrides before composition (``train``: an epoch budget given as
    ``train.epochs=`` turns the preset's step budget off, `jepax.train.epoch_budget`)."""
    reuse: Callable[[DictConfig, Path], None] | None = None
    """``reuse(cfg, done)``: raises `UsageError` unless the finished output ``done`` (a stage's
    done file) was made by what ``cfg`` would make; `jepax.stages.Stages.run` calls it before
    skipping a stage (None: the output's existence is enough)."""

    def configure(self, overrides: Sequence[str] = ()) -> DictConfig:
        """The config of ``jepax <name> <overrides>``: composed, schema-checked, ranges and
        ``out=`` checked (`UsageError` naming the key otherwise)."""
        if isinstance(overrides, str):  # list("arm=jepax") would be its characters
            raise UsageError(
                f"jepax {self.name}: overrides are a list of key=value strings, got the string "
                f"{overrides!r}"
            )
        cfg = compose(self, list(overrides))
        check_ranges(OmegaConf.to_container(cfg, resolve=True))
        check_out(self.name, cfg)
        return cfg

    def __call__(self, cfg: DictConfig) -> Any:
        return self.run(cfg)

    def line(self, overrides: Sequence[str]) -> str:
        """The command line that does the same: ``jepax <name> <overrides>``."""
        return " ".join(["jepax", self.name, *overrides])


def command(
    name: str,
    config: str,
    groups: tuple[str, ...],
    schema: Callable[[], type] | None = None,
    reuse: Callable[[DictConfig, Path], None] | None = None,
    prepare: Callable[[list[str]], list[str]] | None = None,
):
    """Make the decorated function the command ``name``. ``schema`` returns its schema class
    (default: a job command's, from ``_job_schemas``), imported when first asked, so that
    importing this module stays cheap; ``reuse`` checks a finished output (`Command.reuse`)."""

    def wrap(fn: Callable[[DictConfig], Any]) -> Command:
        return Command(name, config, groups, schema or _schema(name), fn, prepare, reuse)

    return wrap


# ------------------------------------------------------------------------------- composition


def compose(cmd: Command, overrides: list[str]) -> DictConfig:
    """Compose the config of ``cmd`` from the packaged YAML and ``key=value`` overrides."""
    name, groups = variant(cmd, overrides)
    bad = [o for o in overrides if "=" not in o]
    if bad:
        raise UsageError(f"arguments are key=value overrides, got {bad[0]!r}")
    try:  # the one way presets are set (jepax.conf.expand_presets)
        out = conf.expand_presets(overrides, groups, field=_has_preset_field(cmd))
    except ValueError as e:
        raise UsageError(str(e)) from None
    if cmd.prepare is not None:
        out = cmd.prepare(out)
    register_schemas(cmd)
    try:
        return conf.compose(name, out)
    except Exception as e:  # Hydra's own errors already name the bad key / group option
        raise UsageError(f"jepax {cmd.name}: bad arguments: {_explain(e)}") from None


def _has_preset_field(cmd: Command) -> bool:
    import dataclasses

    schema = cmd.schema()
    return dataclasses.is_dataclass(schema) and any(
        f.name == "preset" for f in dataclasses.fields(schema)
    )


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
    if "token recognition error" in msg:
        # Hydra's override grammar takes unquoted ASCII only; a quoted value takes any text.
        bad = next((o for o in msg.split(": ") if "=" in o and not o.isascii()), None)
        key, _, value = (bad or "key=value").partition("=")
        msg += (
            f"; quote a value with non-ASCII or special characters: '{key}=\"{value}\"' "
            "(shell quotes around Hydra's quotes)"
        )
    return msg


def variant(cmd: Command, overrides: list[str]) -> tuple[str, tuple[str, ...]]:
    """(primary config, preset groups) of ``cmd``: its suite's pipeline's own
    (`jepax.pipelines.Pipeline.config`) where it has one (the single-task envs' `collect` and
    `control`), else the command's."""
    values = dict(o.split("=", 1) for o in overrides if "=" in o)
    return pipeline_of(command_suite(cmd.name, values)).config(cmd.name) or (
        cmd.config,
        cmd.groups,
    )


def command_suite(command: str, values: dict):
    """The suite a command works in: its `suite=` (`collect`, `demo`), else, for `control`,
    the suite of its corpus (`data=`), else the default suite."""
    if values.get("suite"):  # LeWMControlConfig's suite is None: "the corpus's"
        return suite_named(values["suite"])
    if command == "control":
        return corpus_suite(values.get("data"))
    return suite_named(DEFAULT_SUITE)


def register_schemas(cmd: Command) -> None:
    """Structured schemas, so that unknown keys and wrong types fail at composition: the
    command's own, the config groups' (train, planner) and the suite families' variants."""
    from hydra.core.config_store import ConfigStore

    from jepax.collect.single_task import LeWMCollectConfig
    from jepax.eval.control.single_task import LeWMControlConfig
    from jepax.plan.config import register_configs as register_plan_configs
    from jepax.train import register_configs as register_train_configs

    register_train_configs()  # jepax_train_schema
    register_plan_configs()  # action_prior_schema, planner/schema
    cs = ConfigStore.instance()
    cs.store(name=f"{cmd.config}_schema", node=cmd.schema())  # train's: the same RunConfig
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
                raise UsageError(f"{key} must be an integer >= 1{shown}")
            nonneg = leaf in NONNEGATIVE_KEYS or "seed" in leaf or path.endswith("episodes")
            if nonneg and v < 0:
                raise UsageError(f"{key} must be >= 0{shown}")
        elif hasattr(v, "items") or (hasattr(v, "__iter__") and not isinstance(v, str)):
            check_ranges(v, key)


def check_out(command: str, cfg) -> None:
    """`out=` must name a directory we can create or write (a file for `probe latents`)."""
    out = cfg.get("out")
    if not out:
        return
    p = Path(out)
    long = [part for part in p.parts if len(os.fsencode(part)) > 255]
    if long:
        raise UsageError(
            f"jepax {command}: out= has a path component of {len(os.fsencode(long[0]))} bytes "
            f"({long[0][:40]}...); file systems allow 255: use a shorter out="
        )
    if len(os.fsencode(str(p.absolute()))) > 4000:
        raise UsageError(
            f"jepax {command}: out= is a path of {len(os.fsencode(str(p.absolute())))} bytes; "
            "file systems allow 4096 (with the files written below it): use a shorter out="
        )
    wants_file = command == "probe" and cfg.get("kind") == "latents"
    if wants_file and p.is_dir():
        raise UsageError(f"jepax {command}: out={out} is a directory; latents go to a .npz file")
    if not wants_file and p.exists() and not p.is_dir():
        raise UsageError(f"jepax {command}: out={out} is an existing file, not a directory")
    probe = p.parent if wants_file or not p.exists() else p
    while not probe.exists() and probe != probe.parent:
        probe = probe.parent
    if probe.exists() and not probe.is_dir():
        raise UsageError(
            f"jepax {command}: out={out} is under {probe}, which is a file, not a directory"
        )
    if not probe.is_dir() or not os.access(probe, os.W_OK | os.X_OK):
        raise UsageError(f"jepax {command}: out={out} is not writable ({probe} is read-only)")


def structured(schema: type, cfg: DictConfig):
    """``cfg`` merged onto ``schema`` and converted to the dataclass."""
    return OmegaConf.to_object(OmegaConf.merge(OmegaConf.structured(schema), cfg))


# ---------------------------------------------------------------------------------- commands


def _schema(command: str) -> Callable[[], type]:
    """The schema class of a job command, imported when asked (most import torch)."""
    return lambda: _job_schemas()[command]


def _job_schemas() -> dict[str, type]:
    from jepax.collect.config import CollectConfig, ExpertsConfig
    from jepax.collect.lewm_import import ImportLeWMConfig
    from jepax.eval.control.config import ControlConfig
    from jepax.eval.probes.config import ProbeConfig
    from jepax.eval.report.config import ReportConfig, StatsConfig
    from jepax.models.lewm_interop import ExportConfig
    from jepax.plan.config import ActionPriorRunConfig
    from jepax.show import ShowConfig
    from jepax.train import RunConfig

    return {
        "collect": CollectConfig,
        "experts": ExpertsConfig,
        "train": RunConfig,
        "probe": ProbeConfig,
        "train-action-prior": ActionPriorRunConfig,
        "control": ControlConfig,
        "stats": StatsConfig,
        "report": ReportConfig,
        "import-lewm": ImportLeWMConfig,
        "show": ShowConfig,
        "export": ExportConfig,
    }


def _reuse_corpus(cfg: DictConfig, done: Path) -> None:
    """A finished corpus is reused only if it was collected with this plan."""
    from jepax.data.plan import check_plan

    suite = command_suite("collect", dict(cfg))
    settings = getattr(pipeline_of(suite), "collect_settings", None)
    if settings is not None:
        check_plan(done.parent, settings(suite, cfg))


def _reuse_run(cfg: DictConfig, done: Path) -> None:
    """A finished run is reused only if it was trained with this config on this corpus."""
    from jepax.data.corpus import read_manifest
    from jepax.identity import corpus_fingerprint
    from jepax.train import apply_derived, check_run_dir, derived_from_corpus, resolve_config

    cfg, manifest = resolve_config(cfg), read_manifest(cfg.data)
    resolved = apply_derived(cfg, derived_from_corpus(cfg, manifest))  # as the run was built
    check_run_dir(done.parent, resolved, corpus_fingerprint(manifest))


def _reuse_control(cfg: DictConfig, done: Path) -> None:
    """A finished control result is reused only if it was drawn on this corpus with this
    planner and these scenario settings."""
    from jepax.data.corpus import read_manifest
    from jepax.identity import corpus_fingerprint, flatten

    try:
        old = json.loads(done.read_text())
    except (OSError, ValueError) as e:
        raise UsageError(f"{done}: not a readable control result ({e}); delete it") from None
    how = f"delete {done.parent} or use another out="
    here = corpus_fingerprint(read_manifest(cfg.data))
    if old.get("corpus_fingerprint") not in (None, here):
        raise UsageError(
            f"{done} was evaluated on corpus {old['corpus_fingerprint']}, not on {cfg.data} "
            f"({here}): not the same scenarios; {how}"
        )
    protocol = old.get("protocol") or {}
    if protocol.get("planner") not in (None, cfg.planner.name):
        raise UsageError(
            f"{done} is a result of planner {protocol['planner']!r}, not {cfg.planner.name!r}; "
            f"{how}"
        )
    asked = flatten(OmegaConf.to_container(cfg.scenarios, resolve=True))
    differ = {
        k: (v, asked[k])
        for k, v in flatten(protocol.get("scenarios") or {}).items()
        if k in asked and asked[k] != v
    }
    if differ:
        shown = ", ".join(f"scenarios.{k}: {a!r} -> {b!r}" for k, (a, b) in differ.items())
        raise UsageError(f"{done} was drawn with other scenarios ({shown}); {how}")


@command("collect", "collect", ("collect",), reuse=_reuse_corpus)
def collect(cfg: DictConfig) -> Path:
    """Calibrate, collect and merge a corpus (the suite's own collector); its directory."""
    suite = command_suite("collect", dict(cfg))
    return pipeline_of(suite).collect(suite, cfg)


@command("experts", "experts", ())
def experts(cfg: DictConfig) -> Path:
    """Success of the tabletop suite's scripted experts; the results file."""
    from jepax.collect.config import ExpertsConfig
    from jepax.envs.tabletop.evaluate import run
    from jepax.envs.tabletop.tasks import known_configs

    c = structured(ExpertsConfig, cfg)
    path = run(known_configs(c.configs), c.episodes, c.k, c.seed, c.out or default_out("experts"))
    print(f"expert results written to {path}")
    return Path(path)


def _epoch_budget(overrides: list[str]) -> list[str]:
    from jepax.train import epoch_budget

    return epoch_budget(overrides)


@command("train", "jepax_train", ("model", "train"), reuse=_reuse_run, prepare=_epoch_budget)
def train(cfg: DictConfig) -> Path:
    """Train one arm on a corpus; the run directory."""
    from jepax.train import train_on_corpus

    run_dir = train_on_corpus(cfg, default_out=default_out)
    print(f"run directory: {run_dir} (deployed model: {run_dir / 'deploy'})")
    return Path(run_dir)


@command("probe", "probe", ("probe",))
def probe(cfg: DictConfig) -> Any:
    """One probe (``kind=``: latents, forecast, decode, rank, imagine); what it wrote."""
    from jepax.eval.probes.dispatch import run_probe
    from jepax.pipelines import probe_protocol_of

    out = default_out(f"probe-{cfg.kind}")
    return run_probe(cfg, default_out=out, protocol_of=probe_protocol_of)


@command("train-action-prior", "action_prior", ("prior",))
def train_action_prior(cfg: DictConfig) -> Path:
    """z-CEM's action VAE on a corpus's action chunks; the prior's directory."""
    from jepax.plan.action_vae import train_action_prior as train_prior
    from jepax.plan.config import ActionPriorRunConfig

    c = structured(ActionPriorRunConfig, cfg)
    if not c.data:
        raise UsageError("jepax train-action-prior needs data=<corpus directory>")
    c.out = c.out or default_out("action-prior")
    print(f"jepax train-action-prior: preset={c.preset} data={c.data} -> {c.out}")
    path = train_prior(c)
    print(f"action prior written to {path}")
    return Path(path)


@command("control", "control", ("search", "control"), reuse=_reuse_control)
def control(cfg: DictConfig) -> Path:
    """Closed-loop control on the corpus's scenarios (its suite's protocol); control.json."""
    suite = command_suite("control", dict(cfg))
    return pipeline_of(suite).control(suite, cfg)


def _one_or_many(v: Any) -> list[str]:
    """A path argument given once (`a=<dir>`) or as a list (`a=[<dir>,<dir>]`), as a list."""
    if isinstance(v, Sequence) and not isinstance(v, str):
        return [str(x) for x in v]
    return [str(v)]


@command("stats", "stats", ())
def stats(cfg: DictConfig) -> Path:
    """Paired sign-flip and McNemar tests of two control results (or of two lists of them,
    one per training seed, pooled as the paper does); stats.json."""
    from jepax.data.corpus import write_json_atomic
    from jepax.eval.report.config import StatsConfig
    from jepax.eval.report.ladder import control_json_path
    from jepax.stats import compare_control, compare_control_pooled, format_rate

    c = structured(StatsConfig, cfg)
    if not c.a or not c.b:
        raise UsageError("jepax stats needs a=<control.json> b=<control.json>")
    sides = [_one_or_many(c.a), _one_or_many(c.b)]
    if len(sides[0]) != len(sides[1]):
        raise UsageError(
            f"jepax stats: a lists {len(sides[0])} control results and b {len(sides[1])}; "
            "give one per training seed on each side, in the same order"
        )
    if c.rollouts and len(sides[0]) > 1:
        raise UsageError("jepax stats: rollouts= needs one control result each for a and b")
    paths = [[control_json_path(p) for p in side] for side in sides]
    for p in paths[0] + paths[1]:
        if not p.is_file():
            raise UsageError(f"{p}: no such control.json")
    results = [[json.loads(p.read_text()) for p in s] for s in paths]
    pairs = list(zip(*results, strict=True))
    try:
        per_pair = [compare_control(a, b, c.n_mc, c.seed) for a, b in pairs]
        pooled = compare_control_pooled(pairs, c.n_mc, c.seed) if len(pairs) > 1 else None
    except ValueError as e:
        raise UsageError(f"jepax stats: {e}") from None
    out = Path(c.out) if c.out else paths[0][0].parent
    out.mkdir(parents=True, exist_ok=True)
    if pooled is None:
        res = {"a": str(paths[0][0]), "b": str(paths[1][0]), "comparisons": per_pair[0]}
    else:
        res = {
            "pairs": [
                {"a": str(pa), "b": str(pb), "comparisons": r}
                for pa, pb, r in zip(paths[0], paths[1], per_pair, strict=True)
            ],
            "pooled": pooled,
        }
    if c.rollouts:
        from jepax.eval.control.paired import paired_rollouts

        a, b = pairs[0]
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
    for i, comparisons in enumerate(per_pair):
        if len(per_pair) > 1:
            print(f"pair {i}: {paths[0][i]} vs {paths[1][i]}")
        for name, r in comparisons.items():
            print(
                f"{name:10s} a {format_rate(r['rate_a'])}  b {format_rate(r['rate_b'])}  "
                f"sign-flip p {r['sign_flip']['p_value']:.2g} ({r['sign_flip']['n_clusters']} "
                f"episodes)  McNemar p {r['mcnemar']['p_value']:.2g}"
            )
    if pooled is not None:
        sf = pooled["sign_flip"]
        print(
            f"pooled over {pooled['seeds']} pairs ({pooled['n']} scenario-seeds): a "
            f"{100 * pooled['success_a']:.1f} %  b {100 * pooled['success_b']:.1f} %  "
            f"a - b {100 * pooled['mean_diff']:+.1f} pp  clustered sign-flip p "
            f"{sf['p_value']:.2g} ({sf['n_clusters']} episodes)"
        )
    print(f"stats written to {out / 'stats.json'}")
    return out / "stats.json"


@command("report", "report", ())
def report(cfg: DictConfig) -> Path:
    """The paper-layout tables, figures and paired tests of runs; report.md."""
    from jepax.eval.report.build import build_report
    from jepax.eval.report.config import ReportConfig
    from jepax.pipelines import family_of

    c = structured(ReportConfig, cfg)
    if not c.runs:
        raise UsageError("jepax report needs runs=[<run dir>,...]")
    path = build_report(
        c.runs,
        c.refs,
        c.out or default_out("report"),
        c.n_mc,
        c.note,
        c.convergence,
        baseline=c.baseline,
        allow_mixed=c.allow_mixed,
        ladder=list(c.ladder),
        control=c.control_result,
        family_of=family_of,
    )
    print(f"report written to {path}")
    return Path(path)


@command("import-lewm", "import_lewm", ())
def import_lewm(cfg: DictConfig) -> Path:
    """A corpus from one of LeWM's released .h5 datasets; its directory."""
    from jepax.collect.lewm_import import ImportLeWMConfig, LeWMImportError
    from jepax.collect.lewm_import import import_lewm as import_file

    c = structured(ImportLeWMConfig, cfg)
    if not c.src or not c.env:
        raise UsageError(
            "jepax import-lewm needs src=<LeWM .h5 file> env=<pusht|tworoom|cube|reacher>"
        )
    c.out = c.out or default_out(f"lewm-{c.env}")
    print(f"jepax import-lewm: {c.src} (env={c.env}, frameskip={c.frameskip}) -> {c.out}")
    try:
        out = import_file(c)
    except LeWMImportError as e:
        raise UsageError(f"jepax import-lewm: {e}") from None
    print(f"corpus written to {out} (manifest: {Path(out) / 'manifest.json'})")
    return Path(out)


@command("show", "show", ())
def show(cfg: DictConfig) -> list[str]:
    """What a run or a corpus is, in a few lines (printed and returned)."""
    from jepax.show import ShowConfig
    from jepax.show import show as describe

    lines = describe(structured(ShowConfig, cfg))
    print("\n".join(lines))
    return lines


@command("export", "export", ())
def export(cfg: DictConfig) -> Path:
    """A run's model in stable-worldmodel's (or LeWM's repository's) checkpoint layout."""
    from jepax.models.lewm_interop import ExportConfig, export_checkpoint

    c = structured(ExportConfig, cfg)
    if not c.run or not c.out:
        raise UsageError(
            "jepax export needs run=<jepax run dir or LeWM checkpoint> out=<folder> "
            "[layout=swm|lewm-repo]"
        )
    from jepax.dirkind import check_kind
    from jepax.identity import check_evaluable

    run = Path(c.run)
    check_evaluable(run.parent if run.name == "deploy" else run, None, c.allow_partial)
    check_kind(Path(c.out), "export", "jepax export")
    try:
        out = export_checkpoint(c)
    except ValueError as e:
        raise UsageError(f"jepax export: {e}") from None
    print(f"jepax export: {c.run} -> {out} (layout={c.layout}: weights.pt + config.json)")
    return Path(out)


STAGE_COMMANDS: dict[str, Command] = {
    c.name: c
    for c in (
        collect,
        experts,
        train,
        probe,
        train_action_prior,
        control,
        stats,
        report,
        import_lewm,
        show,
        export,
    )
}
"""The commands that run one job; `jepax demo` and `jepax sweep` (`jepax.demo`, `jepax.sweep`)
are made of them."""
