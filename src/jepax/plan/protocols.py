"""The seams between planners, the world model and the action prior (``typing.Protocol``).

The planners depend only on these protocols, never on a model's internals, so any model that
provides them (the deployed ``jepax.models.world_model.VisualWorldModel``, a LeWM checkpoint, a
toy linear model in the tests) can be planned with. Shape letters: B batch (parallel
scenarios), S candidate samples, T planning horizon in macro-steps, H0 observed history rows,
D latent, A action chunk of one macro-step (5 env actions x 5 dims = 25), L prior latent.
"""

from __future__ import annotations

from typing import Protocol, runtime_checkable

import torch


@runtime_checkable
class PlanningWorldModel(Protocol):
    """What a planner needs from a world model: encode frames once, roll candidates forward."""

    def encode(self, pixels: torch.Tensor) -> torch.Tensor:
        """Encode observations.

        Args:
            pixels: (B, T, ...) frames (uint8 (B, T, S_px, S_px, 3) for the visual model).

        Returns:
            (B, T, D) latents.
        """
        ...

    def rollout(self, z0_hist: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        """Roll the latent dynamics forward autoregressively.

        Args:
            z0_hist: (..., H0, D) observed latents; leading dims broadcast against ``actions``
                (the planner passes (B, 1, H0, D) against (B, S, H0 - 1 + T, A)).
            actions: (..., H0 - 1 + T, A): the H0 - 1 chunks already taken between the observed
                rows, then the T planned chunks.

        Returns:
            (..., T, D) predicted latents, one per planned chunk.
        """
        ...


@runtime_checkable
class ActionDecoder(Protocol):
    """What z-CEM needs from an action prior: decode latents to action plans."""

    latent_dim: int
    """L: width of one prior latent."""
    macro_steps: int
    """Macro-steps (model rows) one latent decodes to (Appendix G: 5)."""
    chunk_dim: int
    """A: width of one macro-step's action chunk (25)."""

    def decode(self, u: torch.Tensor) -> torch.Tensor:
        """Decode prior latents.

        Args:
            u: (..., L) latents.

        Returns:
            (..., macro_steps, A) action chunks (unclipped).
        """
        ...
