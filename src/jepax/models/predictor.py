"""The action-conditioned predictor g_psi: LeWM's causal transformer with AdaLN-zero conditioning.

Each latent frame is one token; the action embedding of the same row modulates every block
through AdaLN (shift, scale and gate for attention and feed-forward, DiT-style), and the gates
start at zero so that at initialization every block is the identity and the predictor ignores the
action (Peebles & Xie 2023; LeWM). Attention is causal, so output row i only sees rows <= i and
is trained to predict latent i + 1 (teacher forcing over the whole history at once).

Module and parameter names mirror LeWM's ``module.ARPredictor`` (``pos_embedding``,
``transformer.layers.<i>.{attn,mlp,adaLN_modulation}``, ``transformer.norm``) so that LeWM's
``predictor.*`` weights load unchanged. LeWM's blocks normalize twice before attention and
feed-forward (an affine-free AdaLN LayerNorm, then a learned LayerNorm inside ``Attention`` and
``FeedForward``); we keep that, since it is part of the function the released weights compute.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from einops import rearrange
from torch import nn

from jepax.models.config import PredictorConfig


def modulate(x: torch.Tensor, shift: torch.Tensor, scale: torch.Tensor) -> torch.Tensor:
    """AdaLN modulation x * (1 + scale) + shift (scale = 0 is the identity)."""
    return x * (1 + scale) + shift


class FeedForward(nn.Module):
    """Pre-norm GELU feed-forward (LeWM's ``FeedForward``; names ``net.0/1/4``)."""

    def __init__(self, dim: int, hidden_dim: int, dropout: float) -> None:
        super().__init__()
        self.net = nn.Sequential(
            nn.LayerNorm(dim),
            nn.Linear(dim, hidden_dim),
            nn.GELU(),
            nn.Dropout(dropout),
            nn.Linear(hidden_dim, dim),
            nn.Dropout(dropout),
        )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """(B, T, D) -> (B, T, D)."""
        return self.net(x)


class CausalAttention(nn.Module):
    """Pre-norm multi-head causal self-attention (LeWM's ``Attention``).

    ``to_qkv`` has no bias and ``to_out`` is ``Sequential(Linear, Dropout)`` as in LeWM; when a
    single head already spans the width LeWM drops the output projection, and so do we.
    """

    def __init__(self, dim: int, heads: int, dim_head: int, dropout: float) -> None:
        super().__init__()
        inner = heads * dim_head
        self.heads = heads
        self.dropout = dropout
        self.norm = nn.LayerNorm(dim)
        self.to_qkv = nn.Linear(dim, 3 * inner, bias=False)
        project_out = not (heads == 1 and dim_head == dim)
        self.to_out = (
            nn.Sequential(nn.Linear(inner, dim), nn.Dropout(dropout))
            if project_out
            else nn.Identity()
        )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """(B, T, D) -> (B, T, D), row i attending to rows <= i."""
        x = self.norm(x)
        q, k, v = (
            rearrange(t, "b t (h d) -> b h t d", h=self.heads)
            for t in self.to_qkv(x).chunk(3, dim=-1)
        )
        p = self.dropout if self.training else 0.0
        out = F.scaled_dot_product_attention(q, k, v, dropout_p=p, is_causal=True)
        return self.to_out(rearrange(out, "b h t d -> b t (h d)"))


class ConditionalBlock(nn.Module):
    """Transformer block with AdaLN-zero conditioning (LeWM's ``ConditionalBlock``)."""

    def __init__(self, dim: int, heads: int, dim_head: int, mlp_dim: int, dropout: float) -> None:
        super().__init__()
        self.attn = CausalAttention(dim, heads, dim_head, dropout)
        self.mlp = FeedForward(dim, mlp_dim, dropout)
        self.norm1 = nn.LayerNorm(dim, elementwise_affine=False, eps=1e-6)
        self.norm2 = nn.LayerNorm(dim, elementwise_affine=False, eps=1e-6)
        self.adaLN_modulation = nn.Sequential(nn.SiLU(), nn.Linear(dim, 6 * dim))

    def forward(self, x: torch.Tensor, c: torch.Tensor) -> torch.Tensor:
        """Advance tokens x (B, T, D) under per-row conditioning c (B, T, D)."""
        shift_a, scale_a, gate_a, shift_m, scale_m, gate_m = self.adaLN_modulation(c).chunk(
            6, dim=-1
        )
        x = x + gate_a * self.attn(modulate(self.norm1(x), shift_a, scale_a))
        x = x + gate_m * self.mlp(modulate(self.norm2(x), shift_m, scale_m))
        return x


class ConditionalTransformer(nn.Module):
    """LeWM's ``Transformer`` with ``ConditionalBlock`` layers and optional width adapters."""

    def __init__(
        self,
        input_dim: int,
        hidden_dim: int,
        output_dim: int,
        depth: int,
        heads: int,
        dim_head: int,
        mlp_dim: int,
        dropout: float,
    ) -> None:
        super().__init__()
        self.norm = nn.LayerNorm(hidden_dim)
        self.layers = nn.ModuleList(
            [ConditionalBlock(hidden_dim, heads, dim_head, mlp_dim, dropout) for _ in range(depth)]
        )
        # Identity when widths agree (the LeWM configuration), so these add no parameters then.
        self.input_proj = (
            nn.Linear(input_dim, hidden_dim) if input_dim != hidden_dim else nn.Identity()
        )
        self.cond_proj = (
            nn.Linear(input_dim, hidden_dim) if input_dim != hidden_dim else nn.Identity()
        )
        self.output_proj = (
            nn.Linear(hidden_dim, output_dim) if hidden_dim != output_dim else nn.Identity()
        )

    def forward(self, x: torch.Tensor, c: torch.Tensor) -> torch.Tensor:
        """(B, T, input_dim) tokens, (B, T, input_dim) conditioning -> (B, T, output_dim)."""
        x = self.input_proj(x)
        c = self.cond_proj(c)
        for block in self.layers:
            x = block(x, c)
        return self.output_proj(self.norm(x))


class ARPredictor(nn.Module):
    """Autoregressive latent predictor (LeWM's ``ARPredictor``).

    Args:
        num_frames: H, the longest history (size of the learned positional table).
        dim: D, width of latents, action embeddings and predictions.
        cfg: depth, heads, head width, feed-forward width and dropouts.

    Weight initialization (``reset_parameters``, the one place): LeWM's. The positional table is
    standard normal, linear and LayerNorm layers keep PyTorch's defaults, and the last linear
    layer of every ``adaLN_modulation`` is zero so that all gates start closed.
    """

    def __init__(self, num_frames: int, dim: int, cfg: PredictorConfig) -> None:
        super().__init__()
        self.num_frames = num_frames
        self.dim = dim
        self.pos_embedding = nn.Parameter(torch.empty(1, num_frames, dim))
        self.dropout = nn.Dropout(cfg.emb_dropout)
        self.transformer = ConditionalTransformer(
            dim, dim, dim, cfg.depth, cfg.heads, cfg.dim_head, cfg.mlp_dim, cfg.dropout
        )
        self.reset_parameters()

    @torch.no_grad()
    def reset_parameters(self) -> None:
        """Initialize as LeWM does (see the class docstring)."""
        nn.init.normal_(self.pos_embedding)
        for block in self.transformer.layers:
            nn.init.zeros_(block.adaLN_modulation[-1].weight)
            nn.init.zeros_(block.adaLN_modulation[-1].bias)

    def forward(self, z: torch.Tensor, act_emb: torch.Tensor) -> torch.Tensor:
        """Teacher-forced prediction over a history.

        Args:
            z: (B, T, D) latent history, T <= H.
            act_emb: (B, T, D) embeddings of the actions applied at each history row.

        Returns:
            (B, T, D) predictor features; row i is the prediction of latent i + 1 (before the
            output projection ``pred_proj`` of the world model).
        """
        B, T, D = z.shape
        assert T <= self.num_frames and D == self.dim, (
            f"predictor expects (B, T<={self.num_frames}, {self.dim}), got {tuple(z.shape)}"
        )
        assert act_emb.shape == z.shape, (
            f"action embedding {tuple(act_emb.shape)} must match latents {tuple(z.shape)}"
        )
        x = self.dropout(z + self.pos_embedding[:, :T])
        return self.transformer(x, act_emb)
