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


# Validation curves measured on Two-Room (tiny, Visual, seed 0, 12 points): 228 and 912 steps,
# and on the tabletop slice (912 steps), all under the cosine schedule.
TWOROOM_228 = [0.5252, 0.4760, 0.4324, 0.4072, 0.3584, 0.3224, 0.2835, 0.2531, 0.2321, 0.2229,
               0.2157, 0.2149]  # fmt: skip
TWOROOM_912 = [0.4585, 0.2489, 0.1143, 0.0785, 0.0626, 0.0526, 0.0543, 0.0465, 0.0437, 0.0411,
               0.0401, 0.0395]  # fmt: skip
TABLETOP_912 = [0.2818, 0.2353, 0.2237, 0.2224, 0.2203, 0.2156, 0.2207, 0.2173, 0.2195, 0.2177,
                0.2181, 0.2179]  # fmt: skip


def _measured(values, budget):
    steps = np.linspace(budget / len(values), budget, len(values)).round().astype(int)
    return [
        {"split": "val", "step": int(t), "loss/pred_o2o": v}
        for t, v in zip(steps, values, strict=True)
    ]


def test_annealing_fools_the_level_test_and_the_share_test_separates_one_arms_budgets():
    """Under cosine annealing the tail's relative gain is as large at 912 steps as at 228
    (level test, the default: both unconverged); within one arm, the share of the run's
    learning separates them."""
    either = ConvergenceConfig(measure="either")
    short = convergence(_measured(TWOROOM_228, 228), either)
    long = convergence(_measured(TWOROOM_912, 912), either)
    level = ConvergenceConfig(measure="level")
    assert convergence(_measured(TWOROOM_228, 228), level)["converged"] is False
    assert convergence(_measured(TWOROOM_912, 912), level)["converged"] is False
    assert convergence(_measured(TWOROOM_912, 912))["converged"] is False  # default: level
    assert short["converged"] is False and long["converged"] is True
    assert short["share"] > 0.05 and long["share"] < 0.01
    plateau = convergence(_measured(TABLETOP_912, 912))  # flat early: the level test decides
    assert plateau["converged"] is True and plateau["improvement"] < 0.01
    assert (
        convergence(_measured(TABLETOP_912, 912), ConvergenceConfig(measure="share"))["converged"]
        is False
    )
    with pytest.raises(ValueError, match="level, share or either"):
        convergence(_measured(TABLETOP_912, 912), ConvergenceConfig(measure="bogus"))


# Two-Room, tiny, seed 0, 912 steps, one corpus (the README's four-arm sweep): JEPA-x and Visual.
JEPAX_912 = [0.1961, 0.0897, 0.0706, 0.0659, 0.0544, 0.0487, 0.0461, 0.0442, 0.0414, 0.0403,
             0.0377, 0.0373]  # fmt: skip
VISUAL_912 = [0.4563, 0.2455, 0.1142, 0.0768, 0.0617, 0.0526, 0.0545, 0.0462, 0.0435, 0.0409,
              0.0399, 0.0394]  # fmt: skip


def test_the_share_test_favours_the_arm_that_starts_slowly_and_the_default_does_not():
    """Same tail (gain 0.0039 in both), different first validations (0.196 vs 0.456): the
    share test passes Visual and fails JEPA-x for learning faster early; the level test (the
    default) judges the two curves alike."""
    share = ConvergenceConfig(measure="share")
    j, v = (convergence(_measured(c, 912), share) for c in (JEPAX_912, VISUAL_912))
    assert j["loss_start"] - j["loss_end"] == pytest.approx(
        v["loss_start"] - v["loss_end"], abs=2e-4
    )
    assert j["converged"] is False and v["converged"] is True
    j, v = (convergence(_measured(c, 912)) for c in (JEPAX_912, VISUAL_912))
    assert j["converged"] is v["converged"] is False
    assert abs(j["improvement"] - v["improvement"]) < 0.01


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
    from jepax.eval.report.runs import budget_stable

    cell = {"drift": [0.50, 0.52], "r2": [0.95, 0.96]}
    assert budget_stable(cell, {"drift": [0.51, 0.52], "r2": [0.955, 0.96]}) is True
    assert budget_stable(cell, {"drift": [0.40, 0.41], "r2": [0.95, 0.96]}) is False  # -20 %
    assert budget_stable(cell, {"drift": [0.51, 0.51], "r2": [0.98, 0.99]}) is False  # +0.03
    assert budget_stable(cell, None) is None
    assert budget_stable(cell, {"drift": [], "r2": []}) is None


# ------------------------------------------------------------------------- the probe test


def _probes(ev, drift, r2, group="effector_pos"):
    import json

    ev.mkdir(parents=True, exist_ok=True)
    (ev / "forecast.json").write_text(json.dumps({"drift_mean": drift}))
    (ev / "decode.json").write_text(json.dumps({"r2": {group: r2}}))


def test_probes_that_hold_settle_and_ones_that_move_do_not(tmp_path):
    from jepax.curves import probe_settling

    run = tmp_path / "run"
    _probes(run / "eval", drift=0.100, r2=0.995)
    _probes(run / "eval" / "snapshots" / "step-000730", drift=0.103, r2=0.994)
    held = probe_settling(run, 912)
    assert held["settled"] is True and held["snapshot_step"] == 730
    assert held["drift_change"] == pytest.approx((0.100 - 0.103) / 0.103)
    assert held["r2_change"] == pytest.approx(0.001)
    _probes(run / "eval", drift=0.090, r2=0.995)  # -12.6 % drift: still moving
    assert probe_settling(run, 912)["settled"] is False
    _probes(run / "eval", drift=0.103, r2=0.975)  # R² +0.019 > 0.01
    assert probe_settling(run, 912)["settled"] is False
    loose = ConvergenceConfig(r2_tol=0.05)
    assert probe_settling(run, 912, loose)["settled"] is True


def test_the_snapshot_nearest_the_tail_start_is_compared(tmp_path):
    from jepax.curves import probe_settling

    run = tmp_path / "run"
    _probes(run / "eval", drift=0.10, r2=0.99)
    _probes(run / "eval" / "snapshots" / "step-000456", drift=0.20, r2=0.90)
    _probes(run / "eval" / "snapshots" / "step-000730", drift=0.10, r2=0.99)
    (run / "eval" / "snapshots" / "step-000800").mkdir()  # no probes yet: ignored
    assert probe_settling(run, 912)["snapshot_step"] == 730
    assert probe_settling(run, 912, ConvergenceConfig(window=0.5))["snapshot_step"] == 456


def _snapshot_record(run, step, cooldown):
    import json

    folder = run / "snapshots" / f"step-{step:06d}"
    folder.mkdir(parents=True, exist_ok=True)
    info = {"step": step, **({"cooldown_steps": cooldown} if cooldown else {})}
    (folder / "config.json").write_text(json.dumps({"jepax": info}))


def test_an_annealed_snapshot_of_half_the_budget_is_compared_when_there_is_one(tmp_path):
    """The model of half the budget (step 365 + 91 annealed = 456 of 912) is the doubling test;
    it is preferred to a raw snapshot nearer the tail, and the rule says what was compared."""
    from jepax.curves import probe_settling

    run = tmp_path / "run"
    _probes(run / "eval", drift=0.10, r2=0.99)
    _probes(run / "eval" / "snapshots" / "step-000730", drift=0.10, r2=0.99)
    _snapshot_record(run, 730, 0)
    _probes(run / "eval" / "snapshots" / "step-000365", drift=0.12, r2=0.99)
    _snapshot_record(run, 365, 91)
    _probes(run / "eval" / "snapshots" / "step-000600", drift=0.10, r2=0.99)
    _snapshot_record(run, 600, 91)  # the model of 691 steps: further from 456
    p = probe_settling(run, 912)
    assert (p["snapshot_step"], p["snapshot_trained_steps"], p["snapshot_cooldown_steps"]) == (
        365,
        456,
        91,
    )
    assert p["settled"] is False and p["drift_change"] == pytest.approx(-1 / 6)
    assert "model of 50% of the budget" in p["rule"] and "91 more steps" in p["rule"]
    (run / "snapshots" / "step-000365" / "config.json").unlink()  # unrecorded: a raw snapshot
    (run / "snapshots" / "step-000600" / "config.json").unlink()
    assert probe_settling(run, 912)["snapshot_step"] == 730


def test_no_snapshot_or_no_final_probes_give_no_probe_verdict(tmp_path):
    from jepax.curves import probe_settling

    run = tmp_path / "run"
    _probes(run / "eval", drift=0.1, r2=0.9)
    assert probe_settling(run, 912)["settled"] is None
    _probes(run / "eval" / "snapshots" / "step-000730", drift=0.1, r2=0.9, group="object_pos")
    assert probe_settling(run, 912)["settled"] is None  # other targets: not comparable
    assert probe_settling(tmp_path / "missing", 912)["settled"] is None


def test_either_test_makes_a_run_converged_unless_probes_are_off():
    from jepax.curves import run_verdict

    assert run_verdict({"converged": False}, {"settled": True}) is True
    assert run_verdict({"converged": False}, {"settled": False}) is False
    assert run_verdict({"converged": True}, {"settled": None}) is True
    assert run_verdict({"converged": None}, {"settled": None}) is None
    off = ConvergenceConfig(probes=False)
    assert run_verdict({"converged": False}, {"settled": True}, off) is False


def _control(path, outcomes, planner="cem"):
    """A control.json of the given per-scenario outcomes (scenario i from episode i // 2)."""
    import json

    scenarios = [
        {"id": i, "episode": i // 2, "config": "c", "family": "f", "start_row": 0, "success": y}
        for i, y in enumerate(map(bool, outcomes))
    ]
    protocol = {"planner": planner, "run": str(path), "device": "cpu"}
    path.mkdir(parents=True, exist_ok=True)
    (path / "control.json").write_text(json.dumps({"scenarios": scenarios, "protocol": protocol}))


def test_control_that_jumps_is_not_settled_and_noise_of_n_scenarios_is(tmp_path):
    """18 of 50 -> 38 of 50 on the same scenarios (+40 points, McNemar p ~ 2e-6) fails the
    control test and overrides a passing loss test; a 6-point change passes it, and so does a
    large change that N cannot tell from noise."""
    from jepax.curves import control_settling, run_verdict

    run = tmp_path / "run"
    _snapshot_record(run, 365, 91)  # the model of half the budget
    _control(run / "eval" / "snapshots" / "step-000365", [1] * 18 + [0] * 32)
    _control(run / "eval", [1] * 38 + [0] * 12)
    jumped = control_settling(run, 912)
    assert jumped["settled"] is False and jumped["snapshot_step"] == 365
    assert jumped["success_change"] == pytest.approx(0.40) and jumped["n"] == 50
    assert (jumped["final_only"], jumped["snapshot_only"]) == (20, 0)
    assert jumped["mcnemar_p"] < 1e-5
    assert "model of 50% of the budget" in jumped["rule"]
    assert run_verdict({"converged": True}, {"settled": True}, control=jumped) is False
    off = ConvergenceConfig(control=False)
    assert run_verdict({"converged": True}, {"settled": None}, off, jumped) is True

    _control(run / "eval", [1] * 21 + [0] * 29)  # +6 points: 3 : 0 discordant
    small = control_settling(run, 912)
    assert small["settled"] is True and small["success_change"] == pytest.approx(0.06)
    assert run_verdict({"converged": True}, {"settled": None}, control=small) is True

    _control(run / "eval" / "snapshots" / "step-000365", [1, 0, 0, 0, 0])  # N = 5
    _control(run / "eval", [1, 1, 1, 0, 0])  # +40 points, 2 : 0, p = 0.5
    assert control_settling(run, 912)["settled"] is True
    strict = ConvergenceConfig(control_alpha=0.6)
    assert control_settling(run, 912, strict)["settled"] is False


def test_no_snapshot_control_or_other_scenarios_give_no_control_verdict(tmp_path):
    from jepax.curves import control_settling, run_verdict

    run = tmp_path / "run"
    _control(run / "eval", [1, 0, 1, 0])
    none = control_settling(run, 912)
    assert none["settled"] is None
    assert run_verdict({"converged": False}, {"settled": True}, control=none) is True
    _control(run / "eval" / "snapshots" / "step-000365", [1, 0, 1])  # another scenario set
    assert control_settling(run, 912)["settled"] is None
    _control(run / "eval" / "snapshots" / "step-000365", [0, 0, 0, 0], planner="random")
    assert control_settling(run, 912)["settled"] is None  # another planner: not the same test
    _control(run / "eval" / "snapshots" / "step-000365", [0, 0, 0, 0])  # same up to run, device
    assert control_settling(run, 912)["settled"] is True
    import json

    final = run / "eval" / "control.json"  # a key the older final result lacks: no difference
    record = json.loads(final.read_text())
    record["protocol"]["harness"] = "jepax"
    final.write_text(json.dumps(record))
    assert control_settling(run, 912)["settled"] is True
    # a second draw is compared with its own kind: eval/<result>/control.json
    _control(run / "eval" / "snapshots" / "step-000365" / "control-unsolved", [0, 0, 0, 0])
    _control(run / "eval" / "control-unsolved", [1, 1, 1, 1])
    assert control_settling(run, 912, result="control-unsolved")["success_change"] == 1.0


def test_snapshot_steps_fall_inside_the_budget():
    from jepax.train import snapshot_steps

    assert snapshot_steps(912, [0.8]) == [730]
    assert snapshot_steps(10, [0.5, 0.52, 0.99]) == [5, 9]
    assert snapshot_steps(1, [0.5]) == []
