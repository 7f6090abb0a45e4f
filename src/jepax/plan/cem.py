"""The cross-entropy method, and CEM in action space (LeWM's planner, paper Section 4).

``cem_search`` is the one CEM loop; ``CEMPlanner`` searches chunks of actions directly and
``jepax.plan.zcem.ZCEMPlanner`` searches the action-VAE latent. Each iteration:

    candidates = mean + std * eps      (S candidates per scenario, eps ~ N(0, I), own generator)
    candidates[:, 0] = mean            (the current mean is always evaluated)
    J = cost(decode(project(candidates)))        one batched rollout of all B x S candidates
    mean, std = moments of the `elites` lowest-cost candidates (per scenario, per dimension)

Defaults (``SearchConfig``, ``PlannerConfig``): LeWM's 300 samples, 30 iterations, 30 elites,
horizon 5, action block 5, receding horizon 5. Two choices differ from stable-worldmodel 0.1.1's
``CEMSolver`` by default: candidates are clipped to the action bounds during the search
(``search.clip``) and the best evaluated candidate is returned (``search.select``);
``planner=cem_lewm`` (``clip=false, select=mean``) is that solver step for step on the same
seed (tests/plan/test_cem_lewm.py). Shape letters: B batch, S samples, T horizon,
A action chunk (25), I iterations.
"""

from __future__ import annotations

from abc import abstractmethod
from collections.abc import Callable, Sequence

import torch

from jepax.plan.config import PlannerConfig, SearchConfig
from jepax.plan.cost import PlanContext, TerminalLatentCost
from jepax.plan.planner import Planner, PlanResult, draw_rows

ACTION_LOW, ACTION_HIGH = -1.0, 1.0
"""Bounds of every action dimension (the corpus stores raw actions in [-1, 1])."""


def init_distribution(
    B: int,
    shape: tuple[int, ...],
    init_std: float,
    init_mean: torch.Tensor | None = None,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Zero mean (optionally warm-started on its first rows) and constant std.

    Args:
        B: batch size.
        shape: (T, ...) shape of one search variable.
        init_std: initial standard deviation.
        init_mean: (B, T', ...) with T' <= T, the first rows of the mean.

    Returns:
        mean, std: (B, *shape) float32 on the CPU.
    """
    mean = torch.zeros(B, *shape)
    if init_mean is not None:
        if (
            init_mean.shape[0] != B
            or init_mean.shape[2:] != shape[1:]
            or (init_mean.shape[1] > shape[0])
        ):
            raise ValueError(
                f"init_mean must be (B={B}, T' <= {shape[0]}, {', '.join(map(str, shape[1:]))}), "
                f"got {tuple(init_mean.shape)}"
            )
        mean[:, : init_mean.shape[1]] = init_mean.detach().float().cpu()
    return mean, torch.full((B, *shape), float(init_std))


def cem_search(
    cost: TerminalLatentCost,
    ctx: PlanContext,
    mean: torch.Tensor,
    std: torch.Tensor,
    search: SearchConfig,
    generator: torch.Generator | Sequence[torch.Generator],
    decode: Callable[[torch.Tensor], torch.Tensor],
    project: Callable[[torch.Tensor], torch.Tensor] | None = None,
) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
    """Run CEM from (mean, std) and return the selected search variable and diagnostics.

    Sampling happens on the CPU from ``generator`` (so a seed gives the same candidates on any
    device); only the decoded candidates move to the cost's device.

    Args:
        cost: the planning cost (its context already encoded).
        ctx: the plan context.
        mean: (B, *V) initial mean of the search variable (V: its shape).
        std: (B, *V) initial standard deviation.
        search: samples, iterations, elites, select.
        generator: the planner's CPU generator, or one per scenario (``Planner.noise``).
        decode: (B, S, *V) search variables -> (B, S, T, A) clipped candidate plans.
        project: optional map onto the feasible search set, applied to samples before they are
            evaluated and refit (action-space CEM: clip to the bounds).

    Returns:
        chosen: (B, *V) the selected variable (best evaluated, or the final mean).
        diag: best (B, *V) best evaluated variable, cost (B,) its cost, best_costs / mean_costs
            / elite_costs (I, B), mean and std (B, *V) final distribution.
    """
    B, S, E = mean.shape[0], search.samples, search.elites
    V = mean.shape[1:]
    best_x = mean.clone()
    best_cost = torch.full((B,), float("inf"))
    rows: dict[str, list[torch.Tensor]] = {"best_costs": [], "mean_costs": [], "elite_costs": []}
    for _ in range(search.iterations):
        eps = draw_rows(torch.randn, B, (S, *V), generator)
        x = mean[:, None] + std[:, None] * eps
        x[:, 0] = mean  # the current mean is always one of the candidates
        if project is not None:
            x = project(x)
        J = cost(ctx, decode(x)).float().cpu()  # (B, S)
        if not torch.isfinite(J).all():
            raise FloatingPointError("the planning cost returned non-finite values")
        order = J.argsort(dim=1)  # stable tie-breaking: deterministic
        elite_idx = order[:, :E]
        elites = torch.gather(x, 1, elite_idx.view(B, E, *[1] * len(V)).expand(B, E, *V))
        mean = elites.mean(dim=1)
        std = elites.std(dim=1)
        it_best = J.gather(1, order[:, :1])[:, 0]
        better = it_best < best_cost
        best_cost = torch.where(better, it_best, best_cost)
        best_x[better] = x[better, order[better, 0]]
        rows["best_costs"].append(it_best)
        rows["mean_costs"].append(J[:, 0])
        rows["elite_costs"].append(J.gather(1, elite_idx).mean(1))
    if project is not None:
        mean = project(mean[:, None])[:, 0]
    chosen = best_x if search.select == "best" else mean
    diag = {k: torch.stack(v) for k, v in rows.items()}
    diag.update(best=best_x, cost=best_cost, mean=mean, std=std)
    return chosen, diag


def clip_actions(x: torch.Tensor) -> torch.Tensor:
    """Clip to the action bounds [-1, 1]."""
    return x.clamp(ACTION_LOW, ACTION_HIGH)


class CEMSearchPlanner(Planner):
    """A planner whose plan is one `cem_search` over a search variable of shape
    ``search_shape`` that ``decode`` maps to (T, A) action plans: CEM in action space
    (`CEMPlanner`) and in the action prior's latent (`jepax.plan.zcem.ZCEMPlanner`).

    Args:
        cfg: planner config.
        cost: the planning cost over the world model.
    """

    mean_row_steps = 1
    """Macro-steps one row of the search variable covers (`PlanResult.mean_row_steps`)."""

    def __init__(self, cfg: PlannerConfig, cost: TerminalLatentCost) -> None:
        super().__init__(cfg)
        self.cost = cost

    @property
    @abstractmethod
    def search_shape(self) -> tuple[int, ...]:
        """(T', ...) shape of one scenario's search variable."""

    @abstractmethod
    def decode(self, x: torch.Tensor) -> torch.Tensor:
        """(B, S, *search_shape) search variables -> (B, S, T, A) candidate plans."""

    @property
    def project(self) -> Callable[[torch.Tensor], torch.Tensor] | None:
        """The map onto the feasible search set (`cem_search`'s ``project``), or None."""
        return None

    def _plan(self, obs, goal, action_hist, encoded, init_mean) -> PlanResult:
        """``init_mean``: (B, T'', *search_shape[1:]) warm-start rows of the search mean."""
        ctx = self.cost.context(obs, goal, action_hist, encoded=encoded)
        s = self.cfg.search
        mean, std = init_distribution(ctx.batch_size, self.search_shape, s.init_std, init_mean)
        chosen, d = cem_search(self.cost, ctx, mean, std, s, self.noise, self.decode, self.project)
        return PlanResult(
            actions=self.decode(chosen[:, None])[:, 0].to(ctx.device),
            cost=d["cost"],
            best_costs=d["best_costs"],
            mean_costs=d["mean_costs"],
            elite_costs=d["elite_costs"],
            mean=d["mean"],
            std=d["std"],
            evaluations=s.samples * s.iterations,
            mean_row_steps=self.mean_row_steps,
        )


class CEMPlanner(CEMSearchPlanner):
    """CEM over the (T, A) action chunks directly (LeWM's released planner); candidates are
    clipped to the action bounds during the search unless ``search.clip`` is false (swm's
    CEMSolver, unclipped).

    Args:
        cfg: planner config (``name="cem"``).
        cost: the planning cost over the world model.
    """

    @property
    def search_shape(self) -> tuple[int, ...]:
        return (self.cfg.horizon, self.chunk_dim)

    def decode(self, x: torch.Tensor) -> torch.Tensor:
        return x

    @property
    def project(self) -> Callable[[torch.Tensor], torch.Tensor] | None:
        return clip_actions if self.cfg.search.clip else None  # None: swm's CEMSolver
