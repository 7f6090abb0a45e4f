"""What a report section is: the tables of one family of suites (`jepax report`).

A suite family (`jepax.pipelines.Pipeline`) names the section its runs fill as its
``report_section``; the report (`jepax.eval.report.build`) asks each run's family for it and
never branches on a section's or a suite's name:

    section = family_of(run["suite"]).report_section     # None: its runs cannot be reported
    md, numbers = section(runs, inputs, show=True)

The built-in sections: the multi-task tables (`jepax.eval.report.multitask`, Tables 4-5) and
the single-task tables (`jepax.eval.report.singletask`, Tables 1-2).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Protocol


@dataclass(frozen=True)
class Inputs:
    """What every section reads besides its own runs."""

    loaded: list[dict]
    """The runs compared (`jepax.eval.report.load.load_run`), at the largest common budget."""
    refs: dict[str, dict[str, dict]]
    """The reference control results, {environment: {planner: control.json}} (``load_refs``)."""
    ladder: list[str]
    """Control directories of the control ladder's rungs (`jepax.eval.report.ladder`)."""
    n_mc: int
    """Monte Carlo assignments of the paired sign-flip tests."""
    out: Path
    """The report directory (its figures go to ``out / "figures"``)."""
    baseline: str
    """The arm every paired test compares the others with."""


class Section(Protocol):
    """The tables of one family of suites."""

    name: str
    """Names the section; the runs of every suite whose family gives this name share it."""
    key: str
    """Where its numbers go in report.json; the default suite's section
    (`jepax.envs.suites.DEFAULT_SUITE`) is the report's first and fills the top level."""
    per_environment: bool
    """Its tables have a row per environment: the report's runs line then counts the runs of
    each environment."""

    def __call__(self, runs: list[dict], inputs: Inputs, show: bool) -> tuple[list[str], dict]:
        """Markdown lines (its tables only when `show`) and report.json numbers of `runs`,
        the loaded runs of its suites (none: the default suite's section of a report without
        its runs)."""
        ...
