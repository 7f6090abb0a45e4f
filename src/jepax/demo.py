"""`jepax demo`: the whole pipeline at one preset, each stage a `jepax` command (`jepax.commands`).

    jepax demo                          # preset=tiny, out=runs/demo (the CPU default)
    jepax demo preset=smoke out=/tmp/d  # a minute or two: what CI runs
    jepax demo fresh=true               # start clean instead of reusing finished stages
    jepax demo suite=tworoom            # LeWM's Two-Room: visual, jepax, shuffle (Tables 1-2)

Stages (each skipped when its output already exists, so a second run reuses everything):

    <out>/corpus                        jepax collect preset=<p>
    <out>/action_prior                  jepax train-action-prior
    <out>/runs/<arm>                    jepax train arm=<arm>          for each arm
    <out>/runs/<arm>/eval/latents.npz   jepax probe latents
    <out>/runs/<arm>/eval/{forecast,decode}.json   jepax probe forecast | decode
    <out>/runs/<arm>/eval/imagine.*     jepax probe imagine            (visual, jepax)
    <out>/runs/<arm>/eval/control.json  jepax control planner=zcem
    <out>/refs/{random,expert}          jepax control planner=random | expert
    <out>/report                        jepax report
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

from omegaconf import DictConfig

from jepax import commands
from jepax.conf import DEFAULT_PRESET
from jepax.data.corpus import read_manifest
from jepax.envs.suites import Suite
from jepax.errors import UsageError
from jepax.experiment import Experiment
from jepax.pipelines import pipeline_of
from jepax.stages import check_snapshots


@dataclass
class DemoConfig:
    """`jepax demo [preset=tiny] [out=runs/demo] [fresh=false]`."""

    preset: str = DEFAULT_PRESET
    """smoke | tiny | paper, passed to every stage."""
    suite: str = "tworoom"
    """tworoom (the default: LeWM's Two-Room, where the tiny models train to convergence in
    minutes), another single-task env (LeWM's pusht | cube | reacher, or any registered suite:
    `jepax.envs.suites.known_suites()`), or tabletop (the 22-configuration multi-task suite;
    its tiny models do not decode objects or plan: see the README)."""
    out: str | None = None
    """Directory holding the corpus, runs, references and report (default runs/demo-<suite>)."""
    arms: list[str] | None = None
    """Arms to train and evaluate (default: visual, jepax on a LeWM env; visual, jepax,
    regress, shuffle on the tabletop suite)."""
    fresh: bool = False
    """Delete `out` first instead of reusing finished stages."""
    data_seed: int = 0
    """Seed of the corpus (collection, splits) and so of the control scenarios."""
    steps: int | None = None
    """Training budget of every arm in optimizer steps (null: the train preset's own). The
    command line's default is the preset's, conf/demo/<preset>.yaml (tiny: 912)."""
    batch_size: int | None = None
    """Training batch of every arm (null: the train preset's own)."""
    seed: int = 0
    """Training seed of every arm (the corpus is fixed by ``data_seed``)."""
    snapshots: list[float] = field(default_factory=lambda: [0.4])
    """``train.snapshots`` of every run: the model kept at these fractions of the budget is
    probed like the final one, the probe test of convergence (``jepax.curves``); [] skips it."""
    snapshot_cooldown: float = 0.1
    """``train.snapshot_cooldown`` of every run: each snapshot annealed to zero over this
    fraction of the budget, so [0.4] with 0.1 is the model of half the budget and the probe
    test is a doubling test (``jepax.curves``); 0: raw snapshots."""
    snapshot_control: bool = False
    """Also evaluate each snapshot in closed loop on the final model's scenarios, the control
    test of convergence (``jepax.curves.control_settling``; one more control per arm, so off
    here to keep the demo short; ``jepax sweep`` runs it by default)."""
    jobs: int | None = None
    """Arms trained and evaluated side by side, each in its own process with an equal share of
    the torch threads (null: 1). The command line's default is the preset's,
    conf/demo/<preset>.yaml (tiny: 2 on a CPU)."""


TABLETOP_ARMS = ["visual", "jepax", "regress", "shuffle"]
"""Arms of `jepax demo suite=tabletop` unless `arms=` is given."""
LEWM_ARMS = ["visual", "jepax"]
"""Arms of `jepax demo suite=<env>` unless `arms=` is given: the comparison the demo is for
(add shuffle, regress, ... with `arms=`; each costs another training run)."""


def _budget(c: DemoConfig) -> tuple[int | None, int | None]:
    """(steps, batch) of the demo's runs (None: the train preset's own)."""
    return c.steps, c.batch_size


def _train_overrides(c: DemoConfig) -> list[str]:
    steps, batch = _budget(c)
    return [f"train.steps={steps}"] * (steps is not None) + [f"train.batch_size={batch}"] * (
        batch is not None
    )


def _train_and_probe(c: DemoConfig, s: Experiment, arm: str, corpus: Path) -> Path:
    """One arm's training run (the demo's budget, batch and snapshots) and its probes."""
    return s.train_and_probe(
        arm,
        corpus,
        c.preset,
        c.seed,
        train_overrides=_train_overrides(c),
        snapshots=c.snapshots,
        snapshot_cooldown=c.snapshot_cooldown,
    )


def _jobs(c: DemoConfig) -> int:
    return c.jobs or 1


def _probe_test_words(c: DemoConfig) -> str:
    if not c.snapshots:
        return "not run: `snapshots=[]`"
    at = min(c.snapshots, key=lambda f: abs(f + c.snapshot_cooldown - 0.5))
    if c.snapshot_cooldown:
        return (
            f"from the model of {at + c.snapshot_cooldown:.0%} of the budget, the run at "
            f"{at:.0%} annealed over {c.snapshot_cooldown:.0%} more steps, to the final one"
        )
    return f"from the un-annealed model at {max(c.snapshots):.0%} of the budget to the final one"


def _scale_note(c: DemoConfig, corpus: Path, arms: list[str]) -> str:
    """What the demo is and is not, in words, for the top of its report."""
    m = read_manifest(corpus)
    steps, batch = _budget(c)
    budget = f"{steps} optimizer steps" if steps else f"the `{c.preset}` preset's epochs"
    if batch is not None:
        budget += f" of batch {batch}"
    n = len(m["episodes"])
    split = {k: len(v) for k, v in m["splits"].items()}
    return (
        f"**Scale.** `jepax demo` (preset `{c.preset}`): environment `{c.suite}`, {n} episodes "
        f"at {m['image_size']} px (splits {split}), arms {', '.join(arms)}, each trained for "
        f"{budget} with training seed {c.seed} on a corpus of data seed {c.data_seed}. One "
        "seed: a demonstration of the pipeline and of the direction of the effect, not a "
        "result. It does not show the paper's scale (224 px, ViT-Tiny, 40 epochs on a GPU), "
        "the variation over seeds (`jepax sweep seeds=[0,1,2]`), or the multi-task tabletop "
        "suite (`jepax demo suite=tabletop`). Convergence: each run's verdict below follows "
        "two stated tests (`jepax.curves`): the loss test (the last 20 % of steps gain < 2 % "
        "of the loss; annealing alone lowers any run's loss by several per cent in its tail, "
        "so a JEPA whose loss keeps falling fails it) and the probe test "
        f"({_probe_test_words(c)}: drift moves < 5 % and R² < 0.01); a run passing either "
        "counts as converged, and a run failing both is still learning what the comparison "
        "measures. "
        "The budget comes from the budget sweeps of docs/results.md "
        "(`conf/demo/<preset>.yaml` says which; `jepax sweep steps=[N, 2N]` measures the same "
        "for your own corpus)."
    )


@commands.command("demo", "demo", ("demo",), lambda: DemoConfig)
def demo(cfg: DictConfig) -> Path:
    """`jepax demo`: the demo of the suite's family (``DEMOS``); its report.md."""
    c = commands.structured(DemoConfig, cfg)
    if c.steps is not None and c.steps < 1:
        raise UsageError(f"jepax demo: steps must be >= 1 (or null), got {c.steps}")
    suite = commands.command_suite("demo", {"suite": c.suite})
    c.out = c.out or f"runs/demo-{suite.name}"
    pipeline = pipeline_of(suite)
    run = DEMOS.get(pipeline.name) or getattr(pipeline, "demo", None)
    if run is None:
        raise UsageError(
            f"jepax demo: the {pipeline.name!r} pipeline of suite {suite.name!r} has no demo"
        )
    return run(c, suite)


def run_lewm_demo(c: DemoConfig, suite: Suite) -> Path:
    """`jepax demo suite=<single-task env>`: collect -> train each arm -> latents,
    forecast (single-task residual protocol), decode -> control with LeWM's protocol (CEM) and
    the random / expert references -> report (Tables 1-2 layout), trained runs planned with
    the suite's planner (`Suite.control_defaults`: CEM, LeWM's)."""
    check_snapshots("jepax demo", c.snapshots, c.snapshot_cooldown)
    with Experiment.start(c.out, c.fresh, plan={"command": "demo", "suite": suite.name}) as s:
        return _lewm_demo(c, s, suite, c.arms or LEWM_ARMS)


def _lewm_demo(c: DemoConfig, s: Experiment, suite: Suite, arms: list[str]) -> Path:
    corpus, planner = s.out / "corpus", suite.control_defaults.planner
    s.run(
        "collect",
        corpus / "manifest.json",
        commands.collect,
        [
            f"suite={suite.name}",
            f"preset={c.preset}",
            f"out={corpus}",
            f"seed={c.data_seed}",
        ],
    )
    jobs = [(arm, _lewm_arm, (c, arm, corpus, [f"planner={planner}"])) for arm in arms]
    runs = [str(run) for run in s.parallel(jobs, _jobs(c))]
    refs = s.references(corpus, c.preset)
    return s.report(runs, refs, corpus, note=_scale_note(c, corpus, arms))


def _lewm_arm(s: Experiment, c: DemoConfig, arm: str, corpus: Path, planner: list[str]) -> Path:
    """One arm of the single-task demo: train, probe, control (a job of ``Experiment.parallel``)."""
    run = _train_and_probe(c, s, arm, corpus)
    s.control(arm, run, corpus, c.preset, planner, snapshots=c.snapshot_control)
    return run


def run_demo(c: DemoConfig, suite: Suite) -> Path:
    """`jepax demo suite=tabletop`: the multi-task suite's whole pipeline (22 configurations at
    the tiny preset), z-CEM control with an action prior, imagination (Figure 9)."""
    check_snapshots("jepax demo", c.snapshots, c.snapshot_cooldown)
    with Experiment.start(c.out, c.fresh, plan={"command": "demo", "suite": suite.name}) as s:
        return _tabletop_demo(c, s, suite, c.arms or TABLETOP_ARMS)


def _tabletop_demo(c: DemoConfig, s: Experiment, suite: Suite, arms: list[str]) -> Path:
    corpus, prior = s.out / "corpus", s.out / "action_prior"
    p = f"preset={c.preset}"
    s.run(
        "collect",
        corpus / "manifest.json",
        commands.collect,
        [f"suite={suite.name}", p, f"out={corpus}", f"seed={c.data_seed}"],
    )
    s.run(
        "action prior",
        prior / "action_prior" / "weights.pt",
        commands.train_action_prior,
        [f"data={corpus}", p, f"out={prior}", f"seed={c.seed}"],
    )
    # Figure 9 uses a stacking episode (the paper's eraser-on-block when the corpus has it).
    configs = read_manifest(corpus)["configs"]
    stacks = [x for x in configs if x.startswith("stack-")]
    imagine_cfg = (
        "stack-eraser-on-block"
        if "stack-eraser-on-block" in stacks
        else (stacks[0] if stacks else configs[0])
    )
    planner = ["planner=zcem", f"planner.prior={prior / 'action_prior'}"]
    jobs = [(arm, _tabletop_arm, (c, arm, corpus, imagine_cfg, planner)) for arm in arms]
    runs = [str(run) for run in s.parallel(jobs, _jobs(c))]
    refs = s.references(corpus, c.preset)
    return s.report(runs, refs, corpus, note=_scale_note(c, corpus, arms))


def _tabletop_arm(
    s: Experiment, c: DemoConfig, arm: str, corpus: Path, imagine_cfg: str, planner: list[str]
) -> Path:
    """One arm of the tabletop demo: train, probe, imagine (visual, jepax), control (a job of
    ``Experiment.parallel``)."""
    run = _train_and_probe(c, s, arm, corpus)
    ev = run / "eval"
    if arm in ("visual", "jepax"):  # Figure 9: imagined rollouts of a stacking episode
        s.run(
            f"imagine {arm}",
            ev / "imagine.json",
            commands.probe,
            [
                "kind=imagine",
                f"run={run}",
                f"data={corpus}",
                f"preset={c.preset}",
                f"out={ev}",
                f"imagine.configs=[{imagine_cfg}]",
                "imagine.episodes=2",
                "progress=false",
            ],
            after=run / "deploy" / "weights.pt",
        )
    s.control(arm, run, corpus, c.preset, planner, snapshots=c.snapshot_control)
    return run


DEMOS: dict[str, Callable[[DemoConfig, Suite], Path]] = {
    "single_task": run_lewm_demo,
    "tabletop": run_demo,
}
"""Pipeline family (`jepax.pipelines.Pipeline.name`) -> its demo. A family added through the
``jepax.pipelines`` entry points brings its own as a ``demo(config, suite)`` method."""
