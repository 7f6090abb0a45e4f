"""LeWM's action embedder over action chunks.

One model row carries a chunk of 5 environment actions (5-D each) flattened time-major into
A = 25 numbers (see ``jepax.data.batch``). LeWM's ``Embedder`` first mixes the chunk with a 1x1
``Conv1d`` (a per-row linear map to ``smoothed_dim`` channels), then applies a 2-layer SiLU MLP to
the latent width D. Parameter names follow LeWM (``patch_embed``, ``embed.0``, ``embed.2``).
"""

from __future__ import annotations

import torch
from einops import rearrange
from torch import nn


class ActionEncoder(nn.Module):
    """Embed action chunks, one embedding per model row.

    Args:
        action_dim: A, width of one chunk (25).
        embed_dim: D, the latent width the predictor is conditioned with.
        smoothed_dim: channels of the 1x1 Conv1d (LeWM: 10).
        mlp_scale: MLP hidden width as a multiple of D (LeWM: 4).

    Weight initialization: PyTorch's defaults for ``Conv1d`` and ``Linear``, as in LeWM.
    """

    def __init__(
        self, action_dim: int, embed_dim: int, smoothed_dim: int = 10, mlp_scale: int = 4
    ) -> None:
        super().__init__()
        self.action_dim = action_dim
        self.embed_dim = embed_dim
        self.patch_embed = nn.Conv1d(action_dim, smoothed_dim, kernel_size=1, stride=1)
        self.embed = nn.Sequential(
            nn.Linear(smoothed_dim, mlp_scale * embed_dim),
            nn.SiLU(),
            nn.Linear(mlp_scale * embed_dim, embed_dim),
        )

    def forward(self, action: torch.Tensor) -> torch.Tensor:
        """Embed a sequence of action chunks.

        Args:
            action: (B, T, A) action chunks (raw values in [-1, 1]).

        Returns:
            (B, T, D) action embeddings.
        """
        assert action.ndim == 3 and action.shape[-1] == self.action_dim, (
            f"action encoder expects (B, T, {self.action_dim}), got {tuple(action.shape)}"
        )
        # Conv1d wants channels first; a kernel of 1 makes it a per-row linear map.
        x = self.patch_embed(rearrange(action.float(), "b t a -> b a t"))
        return self.embed(rearrange(x, "b c t -> b t c"))
