"""The convergence rule and the loss-curve figure (jepax.curves)."""

from __future__ import annotations

import numpy as np
import pytest

from jepax.curves import ConvergenceConfig, convergence, plot_loss_curve, val_curve


def _rows(values, every=10):
    rows = []
    for i, v in enumerate(values, 1):
        rows.append({"split": "train", "step": i * every, "loss/pred_o2o": v + 0.01, "lr": 1e-3})
        rows.append({"split": "val", "step": i * every, "loss/pred_o2o": v})
    return rows


def test_flat_tail_is_converged_and_a_falling_one_is_not():
    flat = [1.0 / k for k in range(1, 6)] + [0.1] * 15  # falls, then stays
    falling = list(np.linspace(1.0, 0.2, 20))
    v_flat, v_fall = convergence(_rows(flat)), convergence(_rows(falling))
    assert v_flat["converged"] is True and abs(v_flat["improvement"]) < 1e-9
    assert v_fall["converged"] is False and v_fall["improvement"] > 0.3
    assert v_fall["last_step"] == 200 and v_fall["points"] == 20


def test_tolerance_and_window_are_the_rules_parameters():
    # 5 % improvement over the last half: not converged at tol 2 %, converged at tol 10 %.
    values = [1.0] * 10 + list(np.linspace(1.0, 0.95, 10))
    assert (
        convergence(_rows(values), ConvergenceConfig(tol=0.02, smooth=0.05))["converged"] is False
    )
    assert convergence(_rows(values), ConvergenceConfig(tol=0.10, smooth=0.05))["converged"] is True


def test_a_loss_that_got_worse_counts_as_converged_with_negative_improvement():
    v = convergence(_rows([0.5] * 15 + [0.6] * 5))
    assert v["converged"] is True and v["improvement"] < 0


def test_too_few_points_or_a_nan_give_no_verdict():
    assert convergence(_rows([1.0, 0.9, 0.8]))["converged"] is None
    assert convergence(_rows([1.0] * 8 + [float("nan")]))["converged"] is None


def test_val_curve_ignores_training_rows_and_sorts(tmp_path):
    rows = _rows([3.0, 2.0, 1.0])[::-1]
    steps, values = val_curve(rows)
    assert steps.tolist() == [10, 20, 30] and values.tolist() == [3.0, 2.0, 1.0]
    path = plot_loss_curve(rows, tmp_path / "loss_curve.png", title="t")
    assert path.is_file() and path.stat().st_size > 1000
    assert not list(tmp_path.glob("*.tmp.png"))


@pytest.mark.parametrize("points", [1, 3, 7])
def test_validation_steps_are_spread_and_end_at_the_budget(points):
    from jepax.train import validation_steps

    steps = validation_steps(100, points)
    assert steps[-1] == 100 and len(steps) == points and steps == sorted(set(steps))


def test_a_budget_is_stable_when_drift_and_r2_hold_at_the_next_one():
    from jepax.eval.report_runs import budget_stable

    cell = {"drift": [0.50, 0.52], "r2": [0.95, 0.96]}
    assert budget_stable(cell, {"drift": [0.51, 0.52], "r2": [0.955, 0.96]}) is True
    assert budget_stable(cell, {"drift": [0.40, 0.41], "r2": [0.95, 0.96]}) is False  # -20 %
    assert budget_stable(cell, {"drift": [0.51, 0.51], "r2": [0.98, 0.99]}) is False  # +0.03
    assert budget_stable(cell, None) is None
    assert budget_stable(cell, {"drift": [], "r2": []}) is None
