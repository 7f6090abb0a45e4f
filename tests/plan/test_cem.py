"""CEM in action space and z-CEM over a prior latent, on a toy quadratic with a known optimum."""

from __future__ import annotations

import pytest
import torch
from plan_toys import LinearDecoder, RecordingCost, planner_cfg, toy_problem

from jepax.plan.cem import CEMPlanner
from jepax.plan.planner import RandomPlanner
from jepax.plan.zcem import ZCEMPlanner


def make(name, model, seed=0, **kw):
    cost = RecordingCost(model)
    cfg = planner_cfg(name, seed=seed, **kw)
    if name == "cem":
        return CEMPlanner(cfg, cost), cost, None
    dec = LinearDecoder(cfg.horizon, 5)
    return ZCEMPlanner(cfg, cost, dec), cost, dec


def test_cem_finds_the_minimum_of_a_quadratic():
    model, z0, goal, a_star = toy_problem(batch=2)  # two scenarios, two different optima
    planner, _, _ = make("cem", model)
    r = planner.plan(z0, goal, encoded=True)
    assert r.actions.shape == (2, 2, 5)
    assert (r.actions - a_star).abs().max() < 0.02
    assert (r.cost < 1e-3 * r.mean_costs[0]).all()  # vs the initial mean (zero actions)
    assert (r.best_costs[-1] <= r.best_costs[0]).all()


def test_zcem_finds_the_minimum_of_a_quadratic():
    model, z0, _, _ = toy_problem(batch=2)
    planner, _, dec = make("zcem", model)
    u_star = torch.randn(2, 1, dec.latent_dim, generator=torch.Generator().manual_seed(3)) * 0.5
    a_star = dec.decode(u_star).reshape(2, 2, 5)  # inside [-1, 1]: clipping does not bind
    assert a_star.abs().max() < 1
    r = planner.plan(z0, z0[:, -1] + a_star.flatten(1), encoded=True)
    assert (r.actions - a_star).abs().max() < 0.02
    assert (r.mean[:, 0] - u_star[:, 0]).abs().max() < 0.1


@pytest.mark.parametrize("name", ["cem", "zcem"])
def test_mean_is_always_evaluated(name):
    """Candidate 0 of every iteration is the mean refit to the previous iteration's elites
    (zero at the first iteration), recomputed here from what the cost was actually given."""
    model, z0, goal, _ = toy_problem(batch=2)
    planner, cost, dec = make(name, model, samples=20, iterations=4, elites=5)
    r = planner.plan(z0, goal, encoded=True)
    assert len(cost.calls) == 4
    if name == "cem":
        searched = [a for a, _ in cost.calls]  # the search variable is the action itself
    else:
        searched = dec.decoded[:4]  # the latents z-CEM decoded, one batch per iteration
    expected = torch.zeros_like(searched[0][:, 0])
    for i, (x, (_, J)) in enumerate(zip(searched, cost.calls, strict=True)):
        torch.testing.assert_close(x[:, 0], expected, msg=f"iteration {i}")
        torch.testing.assert_close(r.mean_costs[i], J[:, 0])
        elite = J.argsort(dim=1)[:, :5]
        expected = torch.stack([x[b, elite[b]].mean(0) for b in range(2)])


@pytest.mark.parametrize("name", ["cem", "zcem"])
def test_evaluated_candidates_are_clipped(name):
    model, z0, goal, _ = toy_problem()
    planner, cost, _ = make(name, model, init_std=3.0)  # wide: many samples fall outside
    r = planner.plan(z0, 10 * goal, encoded=True)  # an unreachable goal pushes to the bounds
    for a, _ in cost.calls:
        assert a.abs().max() <= 1
    assert r.actions.abs().max() <= 1


@pytest.mark.parametrize("name", ["cem", "zcem", "random"])
def test_seeded_planners_are_deterministic(name):
    model, z0, goal, _ = toy_problem()

    def plans(seed):
        if name == "random":
            p = RandomPlanner(planner_cfg("random", seed=seed))
        else:
            p, _, _ = make(name, model, seed=seed, samples=30, iterations=3, elites=5)
        first = p.plan(z0, goal, encoded=True).actions
        second = p.plan(z0, goal, encoded=True).actions  # the stream continues...
        p.reset()
        again = p.plan(z0, goal, encoded=True).actions  # ...and reset() restarts it
        return first, second, again

    a1, a2, a3 = plans(0)
    b1, _, _ = plans(0)
    c1, _, _ = plans(1)
    assert torch.equal(a1, b1) and torch.equal(a1, a3)
    assert not torch.equal(a1, a2) and not torch.equal(a1, c1)


def test_random_planner_is_uniform_in_bounds():
    r = RandomPlanner(planner_cfg("random", horizon=5, action_block=5)).plan(
        torch.zeros(3, 1, 4), torch.zeros(3, 4)
    )
    assert r.actions.shape == (3, 5, 25) and r.actions.abs().max() <= 1
    assert r.actions.min() < -0.9 and r.actions.max() > 0.9 and r.evaluations == 0


def test_select_mean_and_warm_start():
    model, z0, goal, a_star = toy_problem()
    planner, cost, _ = make("cem", model, select="mean")
    r = planner.plan(z0, goal, encoded=True)
    torch.testing.assert_close(r.actions, r.mean)
    assert (r.actions - a_star).abs().max() < 0.02
    # A receding horizon of 1 macro-step: the unexecuted tail seeds the next initial mean.
    tail = r.tail(1)
    assert tail.shape == (1, 1, 5) and r.tail(2) is None
    cost.calls.clear()
    planner.plan(z0, goal, encoded=True, init_mean=tail)
    first = cost.calls[0][0][:, 0]  # candidate 0 of iteration 0 is the initial mean
    torch.testing.assert_close(first, torch.cat([tail, torch.zeros(1, 1, 5)], dim=1))
