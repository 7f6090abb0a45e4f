"""z-CEM: CEM over the latent of the action prior (paper Section 4, Appendix G).

The search variable is K = T / M prior latents per plan (T horizon in macro-steps, M the
prior's macro-steps per latent; the paper's T = M = 5 gives K = 1 latent of L = 32). The
distribution starts at zero mean and unit standard deviation (the prior), is refit (mean and
std) to the elites each iteration, and always evaluates its current mean as one candidate;
every candidate is decoded to a (T, A) plan and clipped to [-1, 1] before it is scored.

Shape letters: B batch, S samples, K latents per plan, L prior latent, T horizon, A chunk (25).
"""

from __future__ import annotations

import torch
from torch import nn

from jepax.plan.cem import CEMSearchPlanner, clip_actions
from jepax.plan.config import PlannerConfig
from jepax.plan.cost import TerminalLatentCost
from jepax.plan.protocols import ActionDecoder


class ZCEMPlanner(CEMSearchPlanner):
    """CEM in the action-prior latent space.

    Args:
        cfg: planner config (``name="zcem"``); ``horizon`` must be a multiple of the prior's
            ``macro_steps``.
        cost: the planning cost over the world model.
        prior: the action decoder (``ActionVAE``), in eval mode.
    """

    def __init__(self, cfg: PlannerConfig, cost: TerminalLatentCost, prior: ActionDecoder) -> None:
        super().__init__(cfg, cost)
        if not isinstance(prior, ActionDecoder):
            raise TypeError(
                f"z-CEM needs an action decoder (latent_dim, macro_steps, chunk_dim, decode), got "
                f"{type(prior).__name__}"
            )
        if cfg.horizon % prior.macro_steps:
            raise ValueError(
                f"planner.horizon={cfg.horizon} must be a multiple of the prior's "
                f"macro_steps={prior.macro_steps}"
            )
        if prior.chunk_dim != self.chunk_dim:
            raise ValueError(
                f"the prior decodes chunks of width {prior.chunk_dim}, the planner plans "
                f"{self.chunk_dim} (action_block={cfg.action_block})"
            )
        if isinstance(prior, nn.Module) and prior.training:
            raise RuntimeError("the action prior is in training mode; call prior.eval()")
        self.prior = prior
        self.latents = cfg.horizon // prior.macro_steps
        self.mean_row_steps = prior.macro_steps

    @property
    def search_shape(self) -> tuple[int, ...]:
        """(K, L): K = T / M prior latents per plan."""
        return (self.latents, self.prior.latent_dim)

    def decode(self, u: torch.Tensor) -> torch.Tensor:
        """(B, S, K, L) latents -> (B, S, T, A) clipped plans (on the prior's device)."""
        B, S, K, _ = u.shape
        dev = (
            next(iter(self.prior.parameters())).device
            if isinstance(self.prior, nn.Module)
            else None
        )
        with torch.inference_mode():
            a = self.prior.decode(u if dev is None else u.to(dev))  # (B, S, K, M, A)
        return clip_actions(a.float().reshape(B, S, self.cfg.horizon, self.chunk_dim))
