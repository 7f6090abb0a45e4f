"""Structured configs of `jepax report` and `jepax stats` (the comparison of two control
results)."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from jepax.curves import ConvergenceConfig


@dataclass
class StatsConfig:
    """`jepax stats a=<control.json> b=<control.json> out=<dir>`, or `a=[..] b=[..]`: one
    control result per training seed on each side, paired by position and pooled."""

    a: Any = None
    """control.json of method a (or its directory), or a list of them: one per training seed
    (any two sets of results on the same scenarios: two arms, two cameras, two budgets)."""
    b: Any = None
    """control.json of method b on the same scenarios, or a list as long as a's, paired with
    a's by position."""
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
    ladder: list[str] = field(default_factory=list)
    """Control directories of the ladder's rungs (planner.dynamics=sim rungs, expert, random)
    on the runs' corpus, scenario protocol and camera; they may cover a prefix of the runs'
    scenario draw (each row states its N). The runs' own control results are its model rows."""
    control_result: str = "control"
    """Which control result of each run is reported: ``eval/<name>.json`` or
    ``eval/<name>/control.json`` (e.g. ``control_result=control-goal_offset`` for results
    written by ``jepax control ... out=<run>/eval/control-goal_offset``)."""
    out: str | None = None
    """Report directory (report.md, report.json, figures/)."""
    n_mc: int = 100_000
    """Monte Carlo assignments of the paired sign-flip tests."""
    note: str | None = None
    """A markdown file whose text goes under the report's title (the demo's scale note)."""
    convergence: ConvergenceConfig = field(default_factory=ConvergenceConfig)
    """The rule the report judges every finished run's convergence by (``jepax.curves``)."""
    baseline: str | None = None
    """The arm every paired test compares the other arms with (null: visual). E.g.
    ``baseline=jepax`` tests each ablation against JEPA-x on the same seeds and scenarios."""
    allow_mixed: bool = False
    """Compare runs that differ in more than arm and seed (corpus, training budget, model,
    optimisation, probe or control protocol); the differences are then stated at the top of
    the report. Without it such runs are refused with a line naming the differences."""
