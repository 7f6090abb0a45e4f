"""The control test pooled over seeds (`jepax.eval.report.runs.pooled_control_test`)."""

from __future__ import annotations

import pytest

from jepax.curves import ConvergenceConfig
from jepax.eval.report.runs import pooled_control_test


def _result(successes: set[int], n: int = 30) -> dict:
    """A control.json of n scenarios, one per source episode, solved where the id is given."""
    return {
        "scenarios": [
            {
                "id": i,
                "episode": i,
                "config": "c",
                "family": "f",
                "start_row": 0,
                "success": i in successes,
            }
            for i in range(n)
        ]
    }


def _run(seed: int, final: set[int], snapshot: set[int]) -> dict:
    return {
        "suite": "tworoom",
        "arm": "visual",
        "steps": 2736,
        "seed": seed,
        "control": _result(final),
        "snapshot_control": _result(snapshot),
    }


def test_seeds_that_each_pass_can_fail_together():
    """Per seed the final model solves 4 more of 30 scenarios than its half-budget model (exact
    McNemar p 0.125: each run alone passes); pooled over three seeds, 12 episodes all moving
    the same way (+13.3 points, clustered sign-flip p ~ 2^-11), control has not settled."""
    base = set(range(10))
    runs = [_run(s, base | {10 + 4 * s + k for k in range(4)}, base) for s in range(3)]
    md, numbers = pooled_control_test(runs, n_mc=20_000)
    cell = numbers["tworoom/visual/2736"]
    assert cell["seeds"] == [0, 1, 2] and cell["n"] == 90
    assert cell["mean_diff"] == pytest.approx(4 / 30)
    assert [m["p_value"] for m in cell["mcnemar_per_seed"]] == pytest.approx([0.125] * 3)
    assert cell["sign_flip"]["p_value"] < 0.01 and cell["settled"] is False
    assert "| Two-Room | Visual | 2736 | 0, 1, 2 | 33.3 -> 46.7 % (N = 90) | +13.3 pp |" in md
    loose = ConvergenceConfig(control_tol=0.2)  # a change under the tolerance is settled
    assert pooled_control_test(runs, loose, n_mc=2_000)[1]["tworoom/visual/2736"]["settled"]


def test_runs_without_snapshot_control_give_no_table():
    run = _run(0, {1}, {1})
    run["snapshot_control"] = None
    assert pooled_control_test([run]) == ("", {})
