"""Planning with a latent world model: the cost of Equation 4, CEM, z-CEM, the action prior.

    from jepax.plan import PlannerConfig, build_planner
    planner = build_planner(PlannerConfig(name="cem"), model.eval())
    # obs (B, H0, S_px, S_px, 3) uint8, goal (B, S_px, S_px, 3), action_hist (B, H0 - 1, 25)
    result = planner.plan(obs, goal, action_hist)
    result.actions          # (B, 5, 25); result.env_actions(): (B, 25, 5), executed in order

See ``jepax.plan.planner`` for the interface an MPC loop calls.
"""

from jepax.plan.action_vae import ActionVAE, load_action_prior, train_action_prior
from jepax.plan.cem import CEMPlanner, cem_search
from jepax.plan.config import ActionPriorConfig, ActionPriorRunConfig, PlannerConfig, SearchConfig
from jepax.plan.cost import PlanContext, TerminalLatentCost
from jepax.plan.factory import build_planner
from jepax.plan.planner import Planner, PlanResult, RandomPlanner
from jepax.plan.protocols import ActionDecoder, PlanningWorldModel
from jepax.plan.zcem import ZCEMPlanner

__all__ = [
    "ActionDecoder",
    "ActionPriorConfig",
    "ActionPriorRunConfig",
    "ActionVAE",
    "CEMPlanner",
    "PlanContext",
    "PlanResult",
    "Planner",
    "PlannerConfig",
    "PlanningWorldModel",
    "RandomPlanner",
    "SearchConfig",
    "TerminalLatentCost",
    "ZCEMPlanner",
    "build_planner",
    "cem_search",
    "load_action_prior",
    "train_action_prior",
]
