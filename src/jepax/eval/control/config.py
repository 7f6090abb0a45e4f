"""Structured config of `jepax control` (presets in conf/control/ and conf/search/)."""

from __future__ import annotations

from dataclasses import dataclass, field

from jepax.conf import DEFAULT_PRESET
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
    protocol: str = "subtask"
    """subtask: a whole subtask segment, goal = its end frame (the paper's Tables 4-5 layout,
    jepax's reading: the paper does not name its goal frame) | goal_offset: LeWM's protocol, a
    random start inside a segment and the row `goal_offset` chunks later
    (`jepax.envs.tabletop.scenarios`)."""
    goal_offset: int = 5
    """goal_offset protocol: chunks from start to goal (5 = one planning horizon = LeWM's 25
    env steps); the budget is twice this."""


@dataclass
class ControlRunConfig:
    """What every `jepax control` run needs, whichever suite's protocol it follows."""

    preset: str = DEFAULT_PRESET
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
    batched matrix products differ (docs/results.md: batched control evaluation)."""
    planner: PlannerConfig = field(default_factory=PlannerConfig)


@dataclass
class ControlConfig(ControlRunConfig):
    """`jepax control run=<run dir> data=<corpus> planner=<cem|zcem|random|expert> out=<dir>`
    on the tabletop suite (LeWM's envs: `jepax.eval.control.single_task.LeWMControlConfig`)."""

    scenarios: ScenarioConfig = field(default_factory=ScenarioConfig)
    success_at: str = "any"
    """any: a scenario succeeds at the first executed chunk after which its success test holds
    (LeWM's convention; the paper is silent) | end: only the state at the end of the budget
    counts. Both readings are recorded per scenario (`success_any`, `success_end`,
    `success_chunk`); this one is `success`."""
    stop_at_success: bool = False
    """End a scenario at its first success (saves simulating solved scenarios, e.g. for the
    simulator ceiling rungs); its `end` reading is then not measured. Needs success_at=any."""
    workers: int = 1
    """Processes the simulator rungs (planner.dynamics=sim) roll candidates out in, one thread
    each; 1 rolls them out in this process. The costs do not depend on it."""
