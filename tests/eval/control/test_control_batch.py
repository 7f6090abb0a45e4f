"""Batched control evaluation (`jepax control batch=B`): B scenarios planned in one CEM solve,
each stepping its own simulator, give what the one-by-one loop gives.

Exact where the cost is batch-invariant: a toy cost through `cem_search` (each scenario's
candidates come from its own generator), and the random planner through the whole harness
(simulators, lockstep rounds, bookkeeping). With a world model the batched matrix products
round differently in the last bits, so the CEM run is checked for what must hold regardless.
"""

from __future__ import annotations

import json

import pytest
import torch

from jepax.cli import main
from jepax.plan.cem import cem_search, clip_actions, init_distribution
from jepax.plan.config import SearchConfig
from jepax.plan.planner import RandomPlanner, draw_rows


def _toy(target):
    return lambda ctx, x: ((x - target[:, None]) ** 2).sum((-1, -2))  # (B, S)


@pytest.mark.parametrize("clip", [True, False])
def test_batched_cem_equals_one_scenario_at_a_time(clip):
    B, T, A, seeds = 3, 4, 5, [11, 12, 13]
    target = 1.5 * torch.randn(B, T, A, generator=torch.Generator().manual_seed(0))
    search = SearchConfig(samples=32, iterations=5, elites=6, clip=clip)
    project = clip_actions if clip else None
    mean, std = init_distribution(B, (T, A), 1.0)
    gens = [torch.Generator().manual_seed(s) for s in seeds]
    batched, d = cem_search(_toy(target), None, mean, std, search, gens, lambda x: x, project)
    for b, s in enumerate(seeds):
        m1, s1 = init_distribution(1, (T, A), 1.0)
        g = torch.Generator().manual_seed(s)
        one, d1 = cem_search(_toy(target[b : b + 1]), None, m1, s1, search, g, lambda x: x, project)
        assert torch.equal(batched[b], one[0])
        assert torch.equal(d["best_costs"][:, b], d1["best_costs"][:, 0])


def test_row_generators_draw_what_single_scenarios_draw():
    g = [torch.Generator().manual_seed(s) for s in (3, 4)]
    rows = draw_rows(torch.randn, 2, (5, 2), g)
    for b, s in enumerate((3, 4)):
        assert torch.equal(
            rows[b], torch.randn(1, 5, 2, generator=torch.Generator().manual_seed(s))[0]
        )
    with pytest.raises(ValueError, match="3 row generators for a batch of 2"):
        draw_rows(torch.randn, 2, (5,), g + [g[0]])


def test_planner_reset_with_seeds_gives_each_row_its_stream():
    from jepax.plan.config import PlannerConfig

    p = RandomPlanner(PlannerConfig(name="random", horizon=2, receding_horizon=2))
    obs = torch.zeros(2, 1, 8, 8, 3, dtype=torch.uint8)
    p.reset(seed=[5, 9])
    both = p.plan(obs, obs[:, 0]).actions
    for b, s in enumerate((5, 9)):
        p.reset(seed=s)
        assert torch.equal(both[b], p.plan(obs[:1], obs[:1, 0]).actions[0])


def _control(tmp_path, name, *extra):
    out = tmp_path / name
    main(["control", *extra, "preset=smoke", "scenarios.split=train", f"out={out}"])
    return json.loads((out / "control.json").read_text())


def _strip(result):
    return [{k: v for k, v in s.items() if k != "plan_s"} for s in result["scenarios"]]


def test_batched_harness_equals_sequential_on_the_tabletop(smoke_corpus, tmp_path):
    one = _control(tmp_path, "b1", f"data={smoke_corpus}", "planner=random")
    three = _control(tmp_path, "b3", f"data={smoke_corpus}", "planner=random", "batch=3")
    assert three["protocol"]["plan_batch"] == 3 and one["protocol"]["plan_batch"] == 1
    assert one["n_scenarios"] > 3, "the batches must span several rounds and a partial batch"
    assert _strip(three) == _strip(one)
    assert three["success"] == one["success"]


def test_batched_cem_control_runs_every_scenario(smoke_corpus, smoke_run, tmp_path):
    args = (f"run={smoke_run}", f"data={smoke_corpus}", "planner=cem")
    one = _control(tmp_path, "c1", *args)
    four = _control(tmp_path, "c4", *args, "batch=4")
    a, b = _strip(one), _strip(four)
    key = ("id", "episode", "start_row", "goal_row")
    assert [tuple(s[k] for k in key) for s in a] == [tuple(s[k] for k in key) for s in b]
    assert [s["rows"] for s in a] == [s["rows"] for s in b], "every scenario spends its budget"
    assert all(s["plans"] >= 1 for s in b) and four["median_plan_s"] > 0


@pytest.mark.parametrize("suite", ["tworoom", "pusht"])
def test_batched_harness_equals_sequential_on_a_lewm_env(tmp_path, suite):
    """Batch 1 runs every scenario in one env, one after another; batch 2 in fresh envs side by
    side. They agree because each scenario starts from a seeded reset before its restore
    (Push-T's restore takes a physics step that depends on where the bodies were)."""
    from jepax.envs.lewm.swm import swm_available

    ok, why = swm_available()
    if not ok:
        pytest.skip(why)
    corpus = tmp_path / suite
    main(["collect", f"suite={suite}", "preset=smoke", f"out={corpus}", "episodes=6"])
    args = (f"data={corpus}", "planner=random", "scenarios.n=5")
    one = _control(tmp_path, "l1", *args)
    two = _control(tmp_path, "l2", *args, "batch=2")
    assert _strip(two) == _strip(one) and two["success"] == one["success"]
    assert len({str(s["final_state"]) for s in _strip(one)}) > 1  # the scenarios did move
