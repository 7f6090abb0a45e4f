"""The planning cost of Equation 4: J(a_{1:T}) = || z_hat_T(a_{1:T}) - f_theta(o_g) ||_2^2.

Usage (what every planner does once per plan)::

    cost = TerminalLatentCost(model)             # model: PlanningWorldModel, in eval mode
    ctx = cost.context(obs, goal, action_hist)   # encodes history and goal ONCE, in one call
    for _ in range(iterations):
        J = cost(ctx, candidates)                # (B, S, T, A) -> (B, S), one batched rollout

Shape letters: B batch (parallel scenarios), S candidates, T horizon in macro-steps, H0 observed
history rows, D latent, A action chunk (25).
"""

from __future__ import annotations

import contextlib
from dataclasses import dataclass

import torch
from torch import nn

from jepax.plan.protocols import PlanningWorldModel


@dataclass(frozen=True)
class PlanContext:
    """Everything a plan's cost needs, encoded once per plan.

    Attributes:
        z_hist: (B, H0, D) latents of the observed history.
        z_goal: (B, D) latent of the goal observation.
        a_hist: (B, H0 - 1, A) the chunks already taken between the observed rows (empty when
            H0 = 1).
    """

    z_hist: torch.Tensor
    z_goal: torch.Tensor
    a_hist: torch.Tensor

    @property
    def batch_size(self) -> int:
        return self.z_hist.shape[0]

    @property
    def device(self) -> torch.device:
        return self.z_hist.device


class TerminalLatentCost:
    """J = squared L2 distance between the predicted terminal latent and the goal latent.

    Args:
        model: the world model (encode + rollout). When it is an ``nn.Module`` it must be in
            eval mode: LeWM's BatchNorm projectors would otherwise normalize with the statistics
            of the candidate batch, so a candidate's cost would depend on the others.
        bf16: run encode and rollout under bf16 autocast when the latents are on CUDA (the cost
            itself is reduced in float32). Ignored on CPU.
    """

    def __init__(self, model: PlanningWorldModel, bf16: bool = True) -> None:
        if not isinstance(model, PlanningWorldModel):
            raise TypeError(
                f"the planning cost needs a world model with encode() and rollout(), got "
                f"{type(model).__name__}"
            )
        self.model = model
        self.bf16 = bf16

    def _check_eval(self) -> None:
        if isinstance(self.model, nn.Module) and self.model.training:
            raise RuntimeError(
                f"{type(self.model).__name__} is in training mode; call model.eval() before "
                "planning (BatchNorm and dropout would make costs depend on the candidate batch)"
            )

    def _autocast(self, device: torch.device):
        if self.bf16 and device.type == "cuda":
            return torch.autocast(device_type="cuda", dtype=torch.bfloat16)
        return contextlib.nullcontext()

    def context(
        self,
        obs: torch.Tensor,
        goal: torch.Tensor,
        action_hist: torch.Tensor | None = None,
        *,
        encoded: bool = False,
    ) -> PlanContext:
        """Encode the observed history and the goal, once, in a single ``encode`` call.

        Args:
            obs: (B, H0, ...) observed frames (uint8 (B, H0, S_px, S_px, 3) for the visual
                model), or (B, H0, D) latents when ``encoded``.
            goal: (B, ...) one goal frame per batch row (same frame shape as ``obs``), or (B, D)
                latents when ``encoded``.
            action_hist: (B, H0 - 1, A) chunks taken between the observed rows; required when
                H0 > 1, may be None when H0 = 1.
            encoded: whether ``obs`` and ``goal`` are already latents.

        Returns:
            The plan context (latents detached, on the model's device).
        """
        self._check_eval()
        if obs.ndim < 3 or goal.shape[0] != obs.shape[0] or goal.shape[1:] != obs.shape[2:]:
            raise ValueError(
                "obs must be (B, H0, ...) and goal (B, ...) with the same frame (or latent) "
                f"shape; got obs {tuple(obs.shape)} and goal {tuple(goal.shape)}"
            )
        B, H0 = obs.shape[:2]
        with torch.inference_mode(), self._autocast(obs.device):
            if encoded:
                z_hist, z_goal = obs, goal
            else:
                z = self.model.encode(torch.cat([obs, goal[:, None]], dim=1))
                if z.ndim != 3 or z.shape[:2] != (B, H0 + 1):
                    raise ValueError(
                        f"encode returned {tuple(z.shape)}, expected (B={B}, T={H0 + 1}, D)"
                    )
                z_hist, z_goal = z[:, :H0], z[:, H0]
        z_hist, z_goal = z_hist.float(), z_goal.float()
        if z_hist.ndim != 3:
            raise ValueError(f"latent history must be (B, H0, D), got {tuple(z_hist.shape)}")
        if action_hist is None:
            if H0 > 1:
                raise ValueError(
                    f"a history of H0={H0} observations needs action_hist (B, {H0 - 1}, A): the "
                    "chunks taken between them"
                )
            action_hist = z_hist.new_zeros(B, 0, 0)
        elif action_hist.ndim != 3 or action_hist.shape[:2] != (B, H0 - 1):
            raise ValueError(
                f"action_hist must be (B={B}, H0 - 1={H0 - 1}, A), got {tuple(action_hist.shape)}"
            )
        return PlanContext(z_hist=z_hist, z_goal=z_goal, a_hist=action_hist.to(z_hist).float())

    def __call__(self, ctx: PlanContext, actions: torch.Tensor) -> torch.Tensor:
        """Score candidate plans with one batched rollout.

        Args:
            ctx: the plan context from ``context``.
            actions: (B, S, T, A) candidate chunks, already clipped to the action bounds.

        Returns:
            (B, S) float32 costs J.
        """
        self._check_eval()
        B, H0, D = ctx.z_hist.shape
        if actions.ndim != 4 or actions.shape[0] != B:
            raise ValueError(f"candidates must be (B={B}, S, T, A), got {tuple(actions.shape)}")
        _, S, T, A = actions.shape
        actions = actions.to(ctx.device, torch.float32)
        a_hist = ctx.a_hist
        if H0 == 1:
            a = actions
        else:
            if a_hist.shape[-1] != A:
                raise ValueError(
                    f"action_hist has chunks of width {a_hist.shape[-1]}, candidates {A}"
                )
            a = torch.cat([a_hist[:, None].expand(B, S, H0 - 1, A), actions], dim=2)
        with torch.inference_mode(), self._autocast(ctx.device):
            z = self.model.rollout(ctx.z_hist[:, None], a)
        if z.shape != (B, S, T, D):
            raise ValueError(f"rollout returned {tuple(z.shape)}, expected {(B, S, T, D)}")
        return (z[:, :, -1].float() - ctx.z_goal[:, None]).square().sum(-1)
