"""The planning cost (Equation 4) and the encode-once / one-rollout-per-iteration contract."""

from __future__ import annotations

import pytest
import torch
from plan_toys import LinearDecoder, ToyWorldModel, planner_cfg

from jepax.models.world_model import VisualWorldModel
from jepax.plan.config import SearchConfig
from jepax.plan.cost import TerminalLatentCost
from jepax.plan.factory import build_planner
from jepax.train import compose_config


class CountingModel:
    """Wraps a world model and counts its protocol calls (and the candidates rolled out)."""

    def __init__(self, model) -> None:
        self.model = model
        self.encode_calls = 0
        self.rollout_batches: list[tuple[int, ...]] = []

    def encode(self, pixels):
        self.encode_calls += 1
        return self.model.encode(pixels)

    def rollout(self, z0_hist, actions):
        self.rollout_batches.append(tuple(actions.shape[:-2]))
        return self.model.rollout(z0_hist, actions)


@pytest.fixture(scope="module")
def smoke_model():
    """The real deployed world model at the smoke size (random weights), in eval mode."""
    torch.manual_seed(0)
    return VisualWorldModel(compose_config("smoke").model).eval()


def test_cost_is_squared_distance_of_terminal_latent():
    model = ToyWorldModel(horizon=3, chunk=5)
    cost = TerminalLatentCost(model)
    g = torch.Generator().manual_seed(0)
    z0, goal = torch.randn(2, 1, model.D, generator=g), torch.randn(2, model.D, generator=g)
    a = torch.rand(2, 7, 3, 5, generator=g) * 2 - 1
    J = cost(cost.context(z0, goal, encoded=True), a)
    z_T = z0[:, None, 0] + a.flatten(2)  # the toy model's closed form
    assert J.shape == (2, 7)
    torch.testing.assert_close(J, (z_T - goal[:, None]).square().sum(-1))


def test_history_actions_precede_candidates_in_the_rollout():
    model = ToyWorldModel(horizon=2, chunk=5)
    cost = TerminalLatentCost(model)
    obs = torch.randn(1, 3, 6)  # H0 = 3 toy "frames"
    a_hist = torch.rand(1, 2, 5)
    ctx = cost.context(obs, torch.randn(1, 6), a_hist)
    cand = torch.rand(1, 4, 2, 5)
    cost(ctx, cand)
    z0, acts = model.rollout_calls[-1]
    assert z0.shape == (1, 1, 3, model.D) and acts.shape == (1, 4, 4, 5)
    torch.testing.assert_close(acts[:, :, :2], a_hist[:, None].expand(1, 4, 2, 5))
    torch.testing.assert_close(acts[:, :, 2:], cand)
    with pytest.raises(ValueError, match="action_hist"):
        cost.context(obs, torch.randn(1, 6))  # H0 > 1 needs the actions between the frames


def test_training_mode_model_is_refused(smoke_model):
    smoke_model.train()
    try:
        with pytest.raises(RuntimeError, match="eval"):
            TerminalLatentCost(smoke_model).context(
                torch.zeros(1, 1, 32, 32, 3, dtype=torch.uint8),
                torch.zeros(1, 32, 32, 3, dtype=torch.uint8),
            )
    finally:
        smoke_model.eval()


@pytest.mark.parametrize("name", ["cem", "zcem"])
def test_encodes_once_per_plan_and_rolls_out_once_per_iteration(smoke_model, name):
    """History and goal are encoded in one call per plan, never per candidate or iteration;
    each iteration scores all B x S candidates in one batched rollout."""
    wrapped = CountingModel(smoke_model)
    cfg = planner_cfg(name, horizon=5, action_block=5, samples=16, iterations=3, elites=4)
    prior = LinearDecoder(5, 25) if name == "zcem" else None
    planner = build_planner(cfg, wrapped, prior)
    g = torch.Generator().manual_seed(0)
    B, H0 = 2, 3
    obs = torch.randint(0, 256, (B, H0, 32, 32, 3), generator=g, dtype=torch.uint8)
    goal = torch.randint(0, 256, (B, 32, 32, 3), generator=g, dtype=torch.uint8)
    a_hist = torch.rand(B, H0 - 1, 25, generator=g) * 2 - 1
    for n in (1, 2):
        result = planner.plan(obs, goal, a_hist)
        assert wrapped.encode_calls == n
        assert wrapped.rollout_batches == [(B, 16)] * (3 * n)
    assert result.actions.shape == (B, 5, 25)
    assert result.env_actions().shape == (B, 25, 5)
    assert result.best_costs.shape == (3, B) and torch.isfinite(result.cost).all()


def test_planner_config_validation():
    with pytest.raises(ValueError, match="elites"):
        build_planner(planner_cfg(samples=8, elites=9), ToyWorldModel(2, 5))
    bad = planner_cfg()
    bad.search = SearchConfig(select="median")
    with pytest.raises(ValueError, match="select"):
        build_planner(bad, ToyWorldModel(2, 5))
    with pytest.raises(ValueError, match="prior"):
        build_planner(planner_cfg("zcem"), ToyWorldModel(2, 5))
