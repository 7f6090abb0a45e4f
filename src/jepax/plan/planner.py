"""The planner interface that the MPC loop calls, its result, the random reference planner
(the factory, ``build_planner``, is ``jepax.plan.factory``).

One MPC replan step::

    planner = build_planner(cfg, model)    # jepax.plan.factory; cfg: PlannerConfig
    planner.reset()                                           # at the start of each scenario
    result = planner.plan(obs, goal, action_hist)             # obs (B, H0, S_px, S_px, 3) uint8
    env_actions = result.env_actions()                        # (B, T * 5, 5): execute
    # ... execute cfg.receding_horizon macro-steps, observe, replan; with a receding horizon
    # shorter than the plan, pass init_mean=result.tail(cfg.receding_horizon) to warm-start.

``obs``/``goal`` may also be latents (``encoded=True``): (B, H0, D) and (B, D). Planners are
batched over B independent scenarios; the elites are selected per scenario.

Shape letters: B batch, S samples, T horizon (macro-steps), A action chunk (25), I iterations.
"""

from __future__ import annotations

import time
from abc import ABC, abstractmethod
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import torch

from jepax.data.batch import ACTION_DIM
from jepax.plan.config import PlannerConfig, check_planner_config


@dataclass
class PlanResult:
    """A plan and its diagnostics.

    Attributes:
        actions: (B, T, A) the selected plan, in [-1, 1] unless ``search.clip`` is false (swm's
            unclipped mean; the control loop clips what it executes); row t is the chunk of
            action_block env actions (time-major, ACTION_DIM each) for macro-step t.
        cost: (B,) cost J of the best evaluated candidate (the returned plan when
            ``search.select == "best"``); NaN for the random planner, which evaluates nothing.
        best_costs: (I, B) lowest candidate cost in each iteration.
        mean_costs: (I, B) cost of the current mean (always candidate 0) in each iteration.
        elite_costs: (I, B) average cost of each iteration's elites.
        mean: (B, ...) final search mean, in the search space (actions for CEM, prior latents
            for z-CEM); None for the random planner.
        std: (B, ...) final search standard deviation, same space; None for random.
        evaluations: candidates scored per scenario (S x I).
        wall_s: seconds spent in ``plan``, encoding included.
        mean_row_steps: macro-steps covered by one row of ``mean`` (1 for CEM; the prior's
            macro_steps for z-CEM).
    """

    actions: torch.Tensor
    cost: torch.Tensor
    best_costs: torch.Tensor
    mean_costs: torch.Tensor
    elite_costs: torch.Tensor
    mean: torch.Tensor | None
    std: torch.Tensor | None
    evaluations: int
    wall_s: float = 0.0
    mean_row_steps: int = 1

    def env_actions(self, action_dim: int = ACTION_DIM) -> torch.Tensor:
        """(B, T * action_block, action_dim): the plan as the env actions to execute, in order
        (`action_dim`: the planner config's, 5 on the tabletop suite)."""
        B, T, A = self.actions.shape
        return self.actions.reshape(B, T * (A // action_dim), action_dim)

    def tail(self, executed: int) -> torch.Tensor | None:
        """The search mean's unexecuted rows after ``executed`` macro-steps (a warm start for
        ``init_mean``), or None when nothing remains."""
        if executed % self.mean_row_steps:
            raise ValueError(
                f"executed={executed} macro-steps is not a multiple of the {self.mean_row_steps} "
                "macro-steps one search row covers"
            )
        rows = executed // self.mean_row_steps
        if self.mean is None or rows >= self.mean.shape[1]:
            return None
        return self.mean[:, rows:]


def draw_rows(
    fn: Callable[..., torch.Tensor],
    B: int,
    shape: tuple[int, ...],
    generator: torch.Generator | Sequence[torch.Generator],
) -> torch.Tensor:
    """(B, *shape) from ``fn`` (``torch.randn`` / ``torch.rand``): one draw from one generator,
    or row b from ``generator[b]`` (the same numbers a B = 1 draw from that generator gives).
    """
    if isinstance(generator, torch.Generator):
        return fn(B, *shape, generator=generator)
    if len(generator) != B:
        raise ValueError(f"{len(generator)} row generators for a batch of {B} scenarios")
    return torch.stack([fn(1, *shape, generator=g)[0] for g in generator])


class Planner(ABC):
    """A seeded planner. Subclasses implement ``_plan`` (``plan`` times it).

    Args:
        cfg: the planner config (checked here).
    """

    def __init__(self, cfg: PlannerConfig) -> None:
        check_planner_config(cfg)
        self.cfg = cfg
        self.generator = torch.Generator().manual_seed(cfg.seed)
        self.row_generators: list[torch.Generator] | None = None

    @property
    def chunk_dim(self) -> int:
        """A: width of one macro-step's chunk (action_block x action_dim)."""
        return self.cfg.action_block * self.cfg.action_dim

    def reset(self, seed: int | Sequence[int] | None = None) -> None:
        """Reseed (``cfg.seed`` by default), e.g. at the start of a scenario.

        A sequence of B seeds gives every row of the following B-scenario plans its own
        generator: row b then draws exactly what a one-scenario plan reset with ``seed[b]``
        draws, so a batched evaluation samples the sequential one's candidates.
        """
        if seed is not None and not isinstance(seed, int):
            self.row_generators = [torch.Generator().manual_seed(int(s)) for s in seed]
            return
        self.row_generators = None
        self.generator.manual_seed(self.cfg.seed if seed is None else seed)

    @property
    def noise(self) -> torch.Generator | list[torch.Generator]:
        """The generator(s) a plan draws from: one, or one per batch row (``reset``)."""
        return self.generator if self.row_generators is None else self.row_generators

    def plan(
        self,
        obs: torch.Tensor,
        goal: torch.Tensor,
        action_hist: torch.Tensor | None = None,
        *,
        encoded: bool = False,
        init_mean: torch.Tensor | None = None,
    ) -> PlanResult:
        """Plan T macro-steps from the observed history towards the goal.

        Args:
            obs: (B, H0, ...) observed frames, or (B, H0, D) latents when ``encoded``.
            goal: (B, ...) goal frames, or (B, D) latents when ``encoded``.
            action_hist: (B, H0 - 1, A) the chunks taken between the observed rows (None when
                H0 = 1).
            encoded: whether ``obs`` and ``goal`` are latents already.
            init_mean: (B, T', ...) with T' <= T: the first rows of the initial search mean (a
                warm start, e.g. ``previous.tail(receding_horizon)``); the rest start at zero.

        Returns:
            The plan and its diagnostics (``wall_s``: this call, encoding included).
        """
        t0 = time.perf_counter()
        result = self._plan(obs, goal, action_hist, encoded, init_mean)
        result.wall_s = time.perf_counter() - t0
        return result

    @abstractmethod
    def _plan(
        self,
        obs: torch.Tensor,
        goal: torch.Tensor,
        action_hist: torch.Tensor | None,
        encoded: bool,
        init_mean: torch.Tensor | None,
    ) -> PlanResult:
        """`plan` without its timing: what a planner implements (arguments as `plan`'s)."""


class RandomPlanner(Planner):
    """The chance reference row: uniform random chunks in [-1, 1], drawn from its generator.

    It never evaluates the world model (``model`` is not needed); ``obs`` only fixes B.
    """

    def _plan(self, obs, goal, action_hist, encoded, init_mean) -> PlanResult:
        B = obs.shape[0]
        u = draw_rows(torch.rand, B, (self.cfg.horizon, self.chunk_dim), self.noise)
        empty = torch.zeros(0, B)
        return PlanResult(
            actions=(u * 2 - 1).to(obs.device),
            cost=torch.full((B,), float("nan")),
            best_costs=empty,
            mean_costs=empty,
            elite_costs=empty,
            mean=None,
            std=None,
            evaluations=0,
        )
