"""``build_planner``: the planner a ``PlannerConfig`` names (random, cem, zcem).

Kept apart from ``jepax.plan.planner`` (the interface and base classes), which the planners
import: the factory imports them, never the other way round.
"""

from __future__ import annotations

from collections.abc import Mapping

from jepax.plan.cem import CEMPlanner
from jepax.plan.config import PlannerConfig, check_planner_config
from jepax.plan.cost import TerminalLatentCost
from jepax.plan.planner import Planner, RandomPlanner
from jepax.plan.protocols import ActionDecoder, PlanningWorldModel
from jepax.plan.zcem import ZCEMPlanner


def build_planner(
    cfg: PlannerConfig | Mapping,
    model: PlanningWorldModel | None = None,
    prior: ActionDecoder | None = None,
    cost=None,
) -> Planner:
    """Build the planner ``cfg.name`` names.

    Args:
        cfg: the planner config: a ``PlannerConfig``, or a DictConfig / dict merged onto it
            (unknown keys and wrong types raise).
        model: the world model (cem, zcem); must be in eval mode.
        prior: the action prior (zcem); loaded from ``cfg.prior`` when None.
        cost: the planning cost, with ``TerminalLatentCost``'s interface (``context``, then
            ``cost(ctx, candidates)``); default ``TerminalLatentCost(model)``. The control
            ladder's simulator rungs pass `jepax.eval.control.sim_rollout.SimulatorCost`.

    Returns:
        A ``CEMPlanner``, ``ZCEMPlanner`` or ``RandomPlanner``.
    """
    if not isinstance(cfg, PlannerConfig):
        from omegaconf import OmegaConf

        cfg = OmegaConf.to_object(OmegaConf.merge(OmegaConf.structured(PlannerConfig), cfg))
    check_planner_config(cfg)
    if cfg.name == "random":
        return RandomPlanner(cfg)
    if cost is None:
        if model is None:
            raise ValueError(f"planner {cfg.name!r} needs a world model")
        cost = TerminalLatentCost(model, bf16=cfg.bf16)
    if cfg.name == "cem":
        return CEMPlanner(cfg, cost)
    from jepax.plan.action_vae import load_action_prior

    if prior is None:
        if cfg.prior is None:
            raise ValueError(
                "planner zcem needs an action prior: set planner.prior=<dir written by "
                "`jepax train-action-prior`>"
            )
        prior = load_action_prior(cfg.prior)
    return ZCEMPlanner(cfg, cost, prior)
