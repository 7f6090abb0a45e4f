"""Structured config of `jepax control` (presets in conf/control/ and conf/search/)."""

from __future__ import annotations

from dataclasses import dataclass, field

from jepax.curves import ConvergenceConfig
from jepax.plan.config import PlannerConfig


@dataclass
class ScenarioConfig:
    per_family: int = 50
    """Held-out scenarios per evaluated family (paper: 50)."""
    seed: int = 0
    """Seed of the stratified draw; the same seed gives every method the same scenarios."""
    split: str = "test"
    """Corpus split the source episodes come from."""
    families: list[str] = field(default_factory=list)
    """Restrict to these families (empty: every evaluated family the corpus has, i.e. not the
    righting/toppling labels, which are training data only; name them here to evaluate them)."""


@dataclass
class ControlRunConfig:
    """What every `jepax control` run needs, whichever suite's protocol it follows."""

    preset: str = "tiny"
    """smoke | tiny | paper: search budget and scenario count only."""
    run: str | None = None
    """Run directory (its deploy/) or LeWM checkpoint folder; not needed for random/expert."""
    allow_partial: bool = False
    """Evaluate a run that has not finished its training budget (refused otherwise)."""
    data: str | None = None
    """Corpus the scenarios are drawn from (and restored from)."""
    out: str | None = None
    """Output directory for control.json (and videos/)."""
    device: str = "auto"
    """auto | cpu | cuda."""
    history: int = 3
    """Observed frames given to the planner (capped at the model's history H)."""
    videos: int = 0
    """Write GIFs (executed frames beside the goal) of the first this-many scenarios."""
    batch: int = 1
    """Scenarios planned together: one batched CEM solve (batch x samples candidates through
    the world model at once) per round, each scenario stepping its own simulator. 1 plans them
    one by one. Each scenario keeps its own sampling stream, so only the last bits of the
    batched matrix products differ (README: batched control)."""
    planner: PlannerConfig = field(default_factory=PlannerConfig)


@dataclass
class ControlConfig(ControlRunConfig):
    """`jepax control run=<run dir> data=<corpus> planner=<cem|zcem|random|expert> out=<dir>`
    on the tabletop suite (LeWM's envs: `jepax.eval.lewm_control.LeWMControlConfig`)."""

    scenarios: ScenarioConfig = field(default_factory=ScenarioConfig)


@dataclass
class StatsConfig:
    """`jepax stats a=<control.json> b=<control.json> out=<dir>`."""

    a: str | None = None
    """control.json of method a (or its directory)."""
    b: str | None = None
    """control.json of method b, on the same scenarios."""
    out: str | None = None
    """Directory for stats.json (default: beside a)."""
    n_mc: int = 100_000
    """Monte Carlo sign assignments (p resolution 1 / (n_mc + 1))."""
    seed: int = 0
    rollouts: int = 0
    """Per family, re-run and draw this many scenarios where a succeeded and b failed
    (paired_<family>.png, Figures 10-11 style); 0 skips it."""
    labels: list[str] = field(default_factory=lambda: ["a", "b"])
    """Names of a and b in figures."""


@dataclass
class ReportConfig:
    """`jepax report runs=[<run dir>,...] refs=[<control dir>,...] out=<dir>`."""

    runs: list[str] = field(default_factory=list)
    """Run directories (each with config.yaml and eval/*.json)."""
    refs: list[str] = field(default_factory=list)
    """Control directories of reference planners (random, expert) on the same scenarios."""
    out: str | None = None
    """Report directory (report.md, report.json, figures/)."""
    n_mc: int = 100_000
    """Monte Carlo assignments of the paired sign-flip tests."""
    note: str | None = None
    """A markdown file whose text goes under the report's title (the demo's scale note)."""
    convergence: ConvergenceConfig = field(default_factory=ConvergenceConfig)
    """The rule the report judges every finished run's convergence by (``jepax.curves``)."""


@dataclass
class DemoConfig:
    """`jepax demo [preset=tiny] [out=runs/demo] [fresh=false]`."""

    preset: str = "tiny"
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
    """Training budget of every arm in optimizer steps (null: the preset's, see
    ``DEMO_STEPS``)."""
    batch_size: int | None = None
    """Training batch of every arm (null: the preset's, see ``DEMO_BATCH``)."""
    seed: int = 0
    """Training seed of every arm (the corpus is fixed by ``data_seed``)."""
    snapshots: list[float] = field(default_factory=lambda: [0.8])
    """``train.snapshots`` of every run: the model kept at these fractions of the budget is
    probed like the final one, the probe test of convergence (``jepax.curves``); [] skips it."""
    jobs: int | None = None
    """Arms trained and evaluated side by side, each in its own process with an equal share of
    the torch threads (null: the preset's, see ``DEMO_JOBS``: 2 at tiny on a CPU)."""
