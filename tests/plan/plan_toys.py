"""Toys of the planner tests: a linear world model with a unique optimum, a fixed linear action
prior, and a cost that records what the planners evaluate."""

from __future__ import annotations

import torch

from jepax.plan.config import PlannerConfig, SearchConfig
from jepax.plan.cost import TerminalLatentCost


class ToyWorldModel:
    """z_{t+1} = z_t + W_t a_t, with W_t writing step t's chunk into its own block of z.

    With D = T * A the terminal latent is z_T = z_0 + concat(a_1, ..., a_T), so the cost
    ||z_T - g||^2 is a quadratic with the unique minimizer a* = g - z_0 (unflattened).
    ``encode`` is linear in float "frames" (B, T, P). Calls are counted.

    Args:
        horizon: T.
        chunk: A.
        frame_dim: P.
    """

    def __init__(self, horizon: int, chunk: int, frame_dim: int = 6, seed: int = 0) -> None:
        g = torch.Generator().manual_seed(seed)
        self.T, self.A, self.D = horizon, chunk, horizon * chunk
        self.E = torch.randn(frame_dim, self.D, generator=g) / frame_dim**0.5
        self.encode_calls = 0
        self.rollout_calls: list[tuple[torch.Tensor, torch.Tensor]] = []

    def encode(self, pixels: torch.Tensor) -> torch.Tensor:
        self.encode_calls += 1
        return pixels.float() @ self.E

    def rollout(self, z0_hist: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        self.rollout_calls.append((z0_hist.clone(), actions.clone()))
        H0 = z0_hist.shape[-2]
        planned = actions[..., H0 - 1 :, :]  # (..., N, A)
        N = planned.shape[-2]
        lead = torch.broadcast_shapes(z0_hist.shape[:-2], actions.shape[:-2])
        z = z0_hist[..., -1, :].expand(*lead, self.D)
        out = []
        for t in range(N):
            step = torch.zeros(*lead, self.D)
            blk = t % self.T
            step[..., blk * self.A : (blk + 1) * self.A] = planned[..., t, :]
            z = z + step
            out.append(z)
        return torch.stack(out, dim=-2)


class LinearDecoder:
    """A fixed invertible linear action prior: u (L) -> (M, A) with L = M * A."""

    def __init__(self, macro_steps: int, chunk_dim: int, seed: int = 0) -> None:
        g = torch.Generator().manual_seed(seed)
        self.macro_steps, self.chunk_dim = macro_steps, chunk_dim
        self.latent_dim = macro_steps * chunk_dim
        q, _ = torch.linalg.qr(torch.randn(self.latent_dim, self.latent_dim, generator=g))
        self.W = 0.3 * q  # orthogonal, scaled: unit-variance latents decode mostly inside [-1, 1]
        self.decoded: list[torch.Tensor] = []

    def decode(self, u: torch.Tensor) -> torch.Tensor:
        self.decoded.append(u.clone())
        return (u @ self.W).unflatten(-1, (self.macro_steps, self.chunk_dim))


class RecordingCost(TerminalLatentCost):
    """The real cost, recording every (candidates, costs) pair it scores."""

    def __init__(self, model, **kw) -> None:
        super().__init__(model, **kw)
        self.calls: list[tuple[torch.Tensor, torch.Tensor]] = []

    def __call__(self, ctx, actions):
        J = super().__call__(ctx, actions)
        self.calls.append((actions.clone(), J.clone()))
        return J


def toy_problem(horizon=2, chunk=5, batch=1, seed=1):
    """A toy model, a context (latents given) and the optimal plan a* (B, T, A) in (-0.6, 0.6)."""
    model = ToyWorldModel(horizon, chunk)
    g = torch.Generator().manual_seed(seed)
    z0 = torch.randn(batch, 1, model.D, generator=g)
    a_star = torch.rand(batch, horizon, chunk, generator=g) * 1.2 - 0.6
    goal = z0[:, -1] + a_star.flatten(1)
    return model, z0, goal, a_star


def planner_cfg(
    name="cem", horizon=2, action_block=1, samples=100, iterations=20, elites=10, seed=0, **search
):
    return PlannerConfig(
        name=name,
        horizon=horizon,
        action_block=action_block,
        receding_horizon=horizon,
        seed=seed,
        search=SearchConfig(samples=samples, iterations=iterations, elites=elites, **search),
    )
