"""A control scenario: the unit every suite's sampler draws and every control harness runs.

A scenario is a start row and a goal row of one held-out episode of a corpus: the simulator is
restored to the start, the goal image is the goal row's frame, and the controller has
`budget_rows` model rows to reach it. The episode is the cluster of the paired tests.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass


@dataclass(frozen=True)
class Scenario:
    """One control scenario.

    Attributes:
        id: index in the scenario list.
        episode: global episode id (manifest row), the cluster for paired tests.
        config: configuration name.
        family: evaluated family (subtask label).
        start_row, goal_row: rows of the source episode (goal_row is where the segment ends).
        budget_rows: model rows (5 env steps each) the controller may execute.
    """

    id: int
    episode: int
    config: str
    family: str
    start_row: int
    goal_row: int
    budget_rows: int

    def to_json(self) -> dict:
        return asdict(self)
