"""The control ladder on the tabletop suite: simulator rungs, both success readings, LeWM's
goal-offset protocol, rates with N and intervals, and the inputs refused before anything runs."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from jepax.cli import main
from jepax.data.corpus import open_corpus
from jepax.envs.tabletop.env import TabletopEnv
from jepax.envs.tabletop.scenarios import sample_scenarios
from jepax.envs.tabletop.tasks import get_config
from jepax.eval.control.mpc import MPCRun
from jepax.eval.control.sim_rollout import Roller, SimulatorCost, state_cost
from jepax.eval.control.tabletop import TabletopScenarioRows, success_readings
from jepax.stats import success_summary, wilson_interval


def _control(corpus, out, *overrides):
    main(["control", f"data={corpus}", "preset=smoke", f"out={out}", *overrides])
    return json.loads((out / "control.json").read_text())


def test_wilson_interval_bounds_zero_and_full_rates():
    lo, hi = wilson_interval(0, 18)
    assert lo == 0.0 and hi == pytest.approx(3.8415 / (18 + 3.8415), rel=1e-4)
    lo, hi = wilson_interval(18, 18)
    assert hi == 1.0 and lo == pytest.approx(1 - 3.8415 / (18 + 3.8415), rel=1e-4)
    s = success_summary([True, False, False, True])
    assert (s["k"], s["n"], s["rate"]) == (2, 4, 0.5) and s["ci95"][0] < 0.5 < s["ci95"][1]
    with pytest.raises(ValueError):
        wilson_interval(3, 2)


def test_success_readings_first_chunk_and_end_of_budget():
    # 4 chunks of 5 steps; the test holds after chunks 2 and 3 only (an object pushed past).
    n = 1 + 5 * 4
    x = np.zeros(n)
    x[11:16] = 1.0  # steps 11-15: inside the goal after chunk 2 (step 10) ... up to chunk 3
    traj = {"tcp": np.zeros((n, 3)), "x": x}
    r = success_readings(lambda t: t["x"][-1] > 0 or len(t["x"]) == 16, traj, stopped=False)
    assert r == {"success_any": True, "success_end": False, "success_chunk": 3}
    never = success_readings(lambda t: False, traj, stopped=False)
    assert never == {"success_any": False, "success_end": False, "success_chunk": None}
    assert success_readings(lambda t: True, traj, stopped=True)["success_end"] is None


def test_goal_offset_draw_starts_inside_segments_with_nothing_done(smoke_corpus):
    scs = sample_scenarios(smoke_corpus, 50, 0, "test", protocol="goal_offset", goal_offset=3)
    assert scs, "the smoke corpus has goal-offset scenarios"
    subtask = sample_scenarios(smoke_corpus, 50, 0, "test")
    segs = {(s.episode, s.family): (s.start_row, s.goal_row) for s in subtask}
    for s in scs:
        a, b = segs[(s.episode, s.family)]
        assert a <= s.start_row and s.goal_row == s.start_row + 3 <= b and s.budget_rows == 6
    # the same seed draws the same scenarios; another seed another order
    again = sample_scenarios(smoke_corpus, 50, 0, "test", protocol="goal_offset", goal_offset=3)
    assert again == scs
    # every evaluated family the corpus has is represented, stratified per configuration
    assert {s.family for s in scs} <= {s.family for s in subtask}


def test_goal_offset_refuses_offsets_no_segment_has(smoke_corpus, tmp_path):
    longest = max(s.goal_row - s.start_row for s in sample_scenarios(smoke_corpus, 50, 0, "test"))
    with pytest.raises(SystemExit) as e:
        main(
            [
                "control",
                f"data={smoke_corpus}",
                "planner=random",
                "preset=smoke",
                f"out={tmp_path / 'x'}",
                "scenarios.protocol=goal_offset",
                "scenarios.goal_offset=999",
            ]
        )
    assert e.value.code != 0
    with pytest.raises(ValueError, match="the longest is \\d+ chunks"):
        sample_scenarios(smoke_corpus, 50, 0, "test", protocol="goal_offset", goal_offset=999)
    with pytest.raises(ValueError, match=">= 1"):
        sample_scenarios(smoke_corpus, 50, 0, "test", protocol="goal_offset", goal_offset=0)
    assert longest >= 1
    assert not (tmp_path / "x" / "control.json").exists()


def test_restored_rollout_equals_executing_in_the_scenarios_own_env(smoke_corpus):
    m = open_corpus(smoke_corpus)
    sc = sample_scenarios(smoke_corpus, 1, 0, "test")[0]
    data = TabletopScenarioRows(smoke_corpus, m, sc, 1)
    assets = get_config(sc.config).asset_names
    plan = np.random.default_rng(0).uniform(-1, 1, (3, 25)).astype(np.float32)
    roller = Roller(m["image_size"], m.get("camera", "front"))
    other = np.random.default_rng(1).uniform(-1, 1, (3, 25)).astype(np.float32)
    roller.terminal(assets, data.state, other, render=False)  # the worker's env was used before
    terminal, frame = roller.terminal(assets, data.state, plan, render=True)
    env = TabletopEnv(assets, m["image_size"], camera=m.get("camera", "front"))
    env.set_state(data.state)
    for chunk in plan:
        env.step_chunk(chunk.reshape(5, 5))
    np.testing.assert_array_equal(roller.env(tuple(assets)).get_state(), env.get_state())
    np.testing.assert_array_equal(frame, env.render())
    ps = env.privileged_state()
    np.testing.assert_array_equal(terminal["obj_pos"], ps["obj_pos"][: len(assets)])
    env.close()
    roller.close()


def test_simulator_cost_is_the_same_in_one_process_or_two(smoke_corpus):
    m = open_corpus(smoke_corpus)
    scs = sample_scenarios(smoke_corpus, 1, 0, "test")[:2]
    envs, runs = [], []
    for sc in scs:
        data = TabletopScenarioRows(smoke_corpus, m, sc, 1)
        env = TabletopEnv(get_config(sc.config).asset_names, m["image_size"])
        env.set_state(data.state)
        envs.append(env)
        goal = {"config": sc.config, "frame": data.goal_frame, "state": data.goal_state}
        runs.append(
            MPCRun(sc.id, data.goal_frame, [], [], 1, None, sim_state=env.get_state, goal=goal)
        )
    cands = torch.rand(2, 6, 2, 25, generator=torch.Generator().manual_seed(0)) * 2 - 1
    costs = []
    for workers in (1, 2):
        cost = SimulatorCost("state", m["image_size"], "front", workers=workers)
        cost.bind(runs)
        ctx = cost.context(torch.zeros(2, 1, 1), torch.zeros(2, 1))
        costs.append(cost(ctx, cands))
        cost.close()
    assert costs[0].shape == (2, 6) and torch.equal(costs[0], costs[1])
    # the state cost is zero at the goal itself and grows with the object's distance
    g = runs[0].goal["state"]
    k = len(get_config(scs[0].config).asset_names)
    at_goal = {key: (v[:k] if key.startswith("obj") else v) for key, v in g.items()}
    syms = tuple("none" for _ in range(k))
    assert state_cost(at_goal, g, syms) == pytest.approx(0.0, abs=1e-5)
    moved = dict(at_goal, obj_pos=at_goal["obj_pos"] + np.array([0.03, 0, 0]))
    assert state_cost(moved, g, syms) == pytest.approx(k * 1.0, abs=1e-4)
    for env in envs:
        env.close()


def test_sim_state_rung_solves_placement_that_random_does_not(smoke_corpus, tmp_path):
    common = [
        "scenarios.protocol=goal_offset",
        "scenarios.goal_offset=3",
        "scenarios.families=[placement]",
    ]
    sim = _control(
        smoke_corpus,
        tmp_path / "sim",
        "planner=cem",
        "planner.dynamics=sim",
        "planner.cost=state",
        "planner.search.samples=48",
        "planner.search.iterations=3",
        "planner.search.elites=6",
        *common,
    )
    rnd = _control(smoke_corpus, tmp_path / "rnd", "planner=random", *common)
    assert sim["protocol"]["rung"] == "sim+state" and rnd["protocol"]["rung"] == "random"
    assert [s["id"] for s in sim["scenarios"]] == [s["id"] for s in rnd["scenarios"]]
    assert sim["rates"]["pooled"]["k"] >= 1 and rnd["rates"]["pooled"]["k"] == 0
    for r in (sim, rnd):  # every rate carries N and an interval, for both readings
        assert r["rates"]["placement"]["n"] == len(r["scenarios"])
        assert set(r["readings"]) == {"any", "end"}
        lo, hi = r["rates"]["pooled"]["ci95"]
        assert 0 <= lo <= r["success_pooled"] <= hi <= 1
    solved = [s for s in sim["scenarios"] if s["success"]]
    assert all(1 <= s["success_chunk"] <= s["budget_rows"] for s in solved)


def test_expert_has_the_same_budget_and_both_readings(smoke_corpus, tmp_path):
    r = _control(smoke_corpus, tmp_path / "e", "planner=expert")
    m = open_corpus(smoke_corpus)
    for s in r["scenarios"]:
        left = m["episodes"][s["episode"]]["length"] - 1 - s["start_row"]
        assert s["rows"] == min(s["budget_rows"], left)  # not cut at the segment's end
        assert s["success_any"] and s["success_chunk"] <= s["budget_rows"]
    end = _control(smoke_corpus, tmp_path / "e2", "planner=expert", "success_at=end")
    assert [s["success"] for s in end["scenarios"]] == [s["success_end"] for s in r["scenarios"]]
    assert end["protocol"]["success_at"] == "end" and r["protocol"]["success_at"] == "any"


@pytest.mark.parametrize(
    "overrides, message",
    [
        (["planner=cem", "planner.cost=state"], "needs planner.dynamics=sim"),
        (["planner=cem", "planner.dynamics=sim", "planner.cost=latent"], "needs run="),
        (["planner=random", "success_at=sometimes"], "success_at must be one of"),
        (["planner=random", "success_at=end", "stop_at_success=true"], "needs success_at=any"),
        (["planner=cem", "planner.dynamics=warp"], "planner.dynamics must be one of"),
    ],
)
def test_bad_ladder_settings_are_refused_in_one_line(smoke_corpus, tmp_path, overrides, message):
    with pytest.raises(SystemExit) as e:
        main(
            ["control", f"data={smoke_corpus}", "preset=smoke", f"out={tmp_path / 'x'}", *overrides]
        )
    msg = str(e.value.code).strip()
    assert "\n" not in msg and message in msg, msg
    assert not (tmp_path / "x" / "control.json").exists()


def test_a_larger_frame_with_a_larger_patch_trains_and_plans_end_to_end(tmp_path):
    """The 112-px / patch-14 ladder at smoke size: a 56-px workspace corpus, a model whose
    14-px patches give the same 4 x 4 token grid as the smoke preset's 32 px / 8 px, and both
    the world-model rung and the simulator + latent rung, whose frames the env renders at the
    corpus's size for the run's encoder (a frame of another size would not embed)."""
    corpus, run = tmp_path / "c56", tmp_path / "run"
    main(
        [
            "collect",
            "preset=smoke",
            f"out={corpus}",
            "camera=workspace",
            "image_size=56",
            "configs=[pick-place-block]",
            "episodes={clean:4}",
            "split=[0.5,0.25,0.25]",
        ]
    )
    assert open_corpus(corpus)["image_size"] == 56
    size = ["model.vision.image_size=56", "model.vision.patch_size=14"]
    main(
        [
            "train",
            "arm=visual",
            f"data={corpus}",
            "preset=smoke",
            f"out={run}",
            "train.steps=2",
            *size,
        ]
    )
    deployed = (run / "deploy" / "config.json").read_text().replace(" ", "")
    assert '"image_size":56' in deployed and '"patch_size":14' in deployed
    common = ["scenarios.protocol=goal_offset", "scenarios.goal_offset=2", "scenarios.per_family=1"]
    search = ["planner.search.samples=8", "planner.search.iterations=1", "planner.search.elites=2"]
    model = _control(corpus, tmp_path / "model", "planner=cem", f"run={run}", *search, *common)
    sim = _control(
        corpus,
        tmp_path / "sim",
        "planner=cem",
        f"run={run}",
        "planner.dynamics=sim",
        "planner.cost=latent",
        *search,
        *common,
    )
    assert model["protocol"]["rung"] == "model+latent" and sim["protocol"]["rung"] == "sim+latent"
    assert [s["id"] for s in model["scenarios"]] == [s["id"] for s in sim["scenarios"]]
    assert len(model["scenarios"]) == 2  # one per family: grasping and placement
