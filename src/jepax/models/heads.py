"""Auxiliary MLP heads of the Regress and Fut-* arms (Appendix H, I); never deployed."""

from __future__ import annotations

import torch
from torch import nn


class MLPHead(nn.Module):
    """A two-layer MLP of width ``hidden`` (paper: 512), GELU in between.

    Args:
        input_dim: input width (D for Regress, D + A for Fut-*).
        hidden: hidden width.
        output_dim: output width (85, the pose target).

    Weight initialization: PyTorch's defaults for ``nn.Linear``.
    """

    def __init__(self, input_dim: int, hidden: int, output_dim: int) -> None:
        super().__init__()
        self.input_dim = input_dim
        self.net = nn.Sequential(
            nn.Linear(input_dim, hidden), nn.GELU(), nn.Linear(hidden, output_dim)
        )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """(..., input_dim) -> (..., output_dim)."""
        assert x.shape[-1] == self.input_dim, (
            f"head expects (..., {self.input_dim}), got {tuple(x.shape)}"
        )
        return self.net(x)
