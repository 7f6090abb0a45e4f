"""LeWM's MLP projector: Linear -> BatchNorm1d -> GELU -> Linear.

LeWM uses this module twice: as the ``projector`` after the ViT's CLS token and as the
``pred_proj`` after the predictor. Parameter names (``net.0``, ``net.1``, ``net.3``) follow LeWM's
``module.MLP`` so that its ``weights.pt`` loads unchanged.
"""

from __future__ import annotations

import torch
from torch import nn


class MLPProjector(nn.Module):
    """A 2-layer MLP with BatchNorm over the hidden layer (LeWM's ``MLP(norm_fn=BatchNorm1d)``).

    Args:
        input_dim: width of the input features.
        hidden_dim: hidden width (LeWM: 2048).
        output_dim: width of the output (LeWM: the latent width D).

    Weight initialization: PyTorch's defaults for ``nn.Linear`` and ``nn.BatchNorm1d`` (unit
    scale, zero shift), which is what LeWM trains from.
    """

    def __init__(self, input_dim: int, hidden_dim: int, output_dim: int) -> None:
        super().__init__()
        self.input_dim = input_dim
        self.output_dim = output_dim
        self.net = nn.Sequential(
            nn.Linear(input_dim, hidden_dim),
            nn.BatchNorm1d(hidden_dim),
            nn.GELU(),
            nn.Linear(hidden_dim, output_dim),
        )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """Project a flat batch of features.

        Args:
            x: (N, input_dim) features; N mixes batch and time (BatchNorm statistics are taken
                over all N rows, as in LeWM).

        Returns:
            (N, output_dim) projected features.
        """
        assert x.ndim == 2 and x.shape[1] == self.input_dim, (
            f"projector expects (N, {self.input_dim}), got {tuple(x.shape)}"
        )
        return self.net(x)
