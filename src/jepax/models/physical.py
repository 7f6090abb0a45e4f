"""The physical encoder h_phi: privileged state -> physical latent z^s (Section 4, Appendix F).

Tokens per frame: K = 6 object tokens ``[G | e | R | t]`` (527-d), one effector token
``[R | t | opening]`` (13-d) and one learned table token, 8 tokens in all. Each kind of token has
its own input MLP to the transformer width; then masked self-attention blocks (unoccupied slots
are masked as keys, so no token ever reads them) and a learned-query attention pooling that is
masked the same way, followed by an output MLP to the latent width D of the visual branch.

Objects carry no slot-index embedding: they are identified by their geometry, as the paper's
interface intends, and the encoder is equivariant to the order of the object slots.

Size at the paper preset (width 192, 3 blocks of 4 heads, FFN 256, input/output MLPs of width
512): 1.565M parameters, against the paper's 1.55M. The paper does not give the input/output
layers; the MLP widths are our choice (512, the width the paper uses for its other MLP heads).
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from einops import rearrange, repeat
from torch import nn

from jepax.models.config import PhysicalConfig
from jepax.state.schema import EE_TOKEN_DIM, NUM_SLOTS, OBJ_TOKEN_DIM


def _mlp(input_dim: int, hidden_dim: int, output_dim: int) -> nn.Sequential:
    return nn.Sequential(
        nn.Linear(input_dim, hidden_dim), nn.GELU(), nn.Linear(hidden_dim, output_dim)
    )


class MaskedAttention(nn.Module):
    """Multi-head attention whose keys can be masked out (queries and keys may differ)."""

    def __init__(self, dim: int, heads: int, dropout: float) -> None:
        super().__init__()
        assert dim % heads == 0, f"width {dim} must be divisible by heads {heads}"
        self.heads = heads
        self.dropout = dropout
        self.to_q = nn.Linear(dim, dim)
        self.to_kv = nn.Linear(dim, 2 * dim)
        self.to_out = nn.Linear(dim, dim)

    def forward(self, q: torch.Tensor, kv: torch.Tensor, key_mask: torch.Tensor) -> torch.Tensor:
        """Attend.

        Args:
            q: (N, Q, W) queries.
            kv: (N, L, W) tokens.
            key_mask: bool (N, L), True where a token may be attended to; every row must hold at
                least one True (the effector and table tokens always do).

        Returns:
            (N, Q, W).
        """
        qh = rearrange(self.to_q(q), "n q (h d) -> n h q d", h=self.heads)
        k, v = (
            rearrange(t, "n l (h d) -> n h l d", h=self.heads)
            for t in self.to_kv(kv).chunk(2, dim=-1)
        )
        # A boolean mask becomes -inf logits, i.e. exactly zero weight on masked keys.
        mask = rearrange(key_mask, "n l -> n 1 1 l")
        p = self.dropout if self.training else 0.0
        out = F.scaled_dot_product_attention(qh, k, v, attn_mask=mask, dropout_p=p)
        return self.to_out(rearrange(out, "n h q d -> n q (h d)"))


def _without_empty_slots(
    obj_tokens: torch.Tensor, slot_mask: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor]:
    """Drop the object slots that no window of the batch occupies.

    An empty slot takes no part in the encoder's output: its key is masked in every attention
    (so no token reads it), its own output is never pooled, and the encoder has no slot-index
    embedding, so removing a slot column changes nothing but the work (a one-object scene such
    as Two-Room computes 3 tokens per frame instead of 8). The result equals the full
    computation up to float rounding (tests/models/test_physical.py). Only on a CPU: finding the
    empty columns reads the mask on the host, a device sync that costs a GPU more than the
    padding it saves.

    Args:
        obj_tokens: (B, T, K, F) object tokens.
        slot_mask: bool (B, K).

    Returns:
        (obj_tokens (B, T, K', F), slot_mask (B, K')) with K' <= K the occupied columns.
    """
    used = slot_mask.any(dim=0)  # boolean indexing, no Python branch on a tensor value
    return obj_tokens[:, :, used], slot_mask[:, used]


class MaskedBlock(nn.Module):
    """Pre-norm transformer block over a token set with masked keys."""

    def __init__(self, dim: int, heads: int, ffn_dim: int, dropout: float) -> None:
        super().__init__()
        self.norm1 = nn.LayerNorm(dim)
        self.attn = MaskedAttention(dim, heads, dropout)
        self.norm2 = nn.LayerNorm(dim)
        self.ffn = nn.Sequential(
            nn.Linear(dim, ffn_dim),
            nn.GELU(),
            nn.Dropout(dropout),
            nn.Linear(ffn_dim, dim),
            nn.Dropout(dropout),
        )

    def forward(self, x: torch.Tensor, key_mask: torch.Tensor) -> torch.Tensor:
        """(N, L, W) tokens, bool (N, L) mask -> (N, L, W)."""
        h = self.norm1(x)
        x = x + self.attn(h, h, key_mask)
        return x + self.ffn(self.norm2(x))


class PhysicalEncoder(nn.Module):
    """Encode privileged states frame by frame.

    Args:
        embed_dim: D, the visual latent width (the output width).
        cfg: transformer width, depth, heads, feed-forward and MLP widths.

    Weight initialization (``reset_parameters``, the one place): truncated normal (std 0.02) for
    the learned table token and pooling query, as for ViT's CLS token; PyTorch's defaults for
    every linear and LayerNorm layer.
    """

    def __init__(self, embed_dim: int, cfg: PhysicalConfig) -> None:
        super().__init__()
        w = cfg.width
        self.embed_dim = embed_dim
        self.width = w
        self.obj_embed = _mlp(OBJ_TOKEN_DIM, cfg.embed_hidden, w)
        self.ee_embed = _mlp(EE_TOKEN_DIM, cfg.embed_hidden, w)
        self.table_token = nn.Parameter(torch.empty(1, 1, w))
        self.blocks = nn.ModuleList(
            [MaskedBlock(w, cfg.heads, cfg.ffn_dim, cfg.dropout) for _ in range(cfg.depth)]
        )
        self.norm = nn.LayerNorm(w)
        self.pool_query = nn.Parameter(torch.empty(1, 1, w))
        self.pool = MaskedAttention(w, cfg.heads, 0.0)
        # BatchNorm, like LeWM's projector on the visual side: z^s is regularized by SIGReg
        # exactly as z^o is, so both latents leave their branch through the same kind of head.
        self.head = nn.Sequential(
            nn.Linear(w, cfg.head_hidden),
            nn.BatchNorm1d(cfg.head_hidden),
            nn.GELU(),
            nn.Linear(cfg.head_hidden, embed_dim),
        )
        self.drop_empty_slots = True
        """Skip slots that are empty in every window of a batch (CPU only; see
        ``_without_empty_slots``). False computes all K slots (the reference path in tests)."""
        self.reset_parameters()

    @torch.no_grad()
    def reset_parameters(self) -> None:
        """Initialize the learned tokens (see the class docstring)."""
        nn.init.trunc_normal_(self.table_token, std=0.02)
        nn.init.trunc_normal_(self.pool_query, std=0.02)

    def forward(
        self, obj_tokens: torch.Tensor, ee_token: torch.Tensor, slot_mask: torch.Tensor
    ) -> torch.Tensor:
        """Encode a window of privileged states.

        Args:
            obj_tokens: (B, T, K, 527) normalized object tokens (K = 6).
            ee_token: (B, T, 13) normalized effector tokens.
            slot_mask: bool (B, K), True where the slot holds an object.

        Returns:
            (B, T, D) physical latents z^s.
        """
        B, T, K, F_obj = obj_tokens.shape
        assert (K, F_obj) == (NUM_SLOTS, OBJ_TOKEN_DIM), (
            f"obj_tokens must be (B, T, {NUM_SLOTS}, {OBJ_TOKEN_DIM}), "
            f"got {tuple(obj_tokens.shape)}"
        )
        assert ee_token.shape == (B, T, EE_TOKEN_DIM), (
            f"ee_token must be (B, T, {EE_TOKEN_DIM}) = {(B, T, EE_TOKEN_DIM)}, "
            f"got {tuple(ee_token.shape)}"
        )
        assert slot_mask.shape == (B, K) and slot_mask.dtype == torch.bool, (
            f"slot_mask must be bool (B, K) = {(B, K)}, "
            f"got {slot_mask.dtype} {tuple(slot_mask.shape)}"
        )
        N = B * T
        if self.drop_empty_slots and slot_mask.device.type == "cpu":
            obj_tokens, slot_mask = _without_empty_slots(obj_tokens, slot_mask)
        occupied = repeat(slot_mask, "b k -> (b t) k", t=T)
        obj = self.obj_embed(rearrange(obj_tokens, "b t k f -> (b t) k f"))
        # Zero the embeddings of unoccupied slots: masking their keys already hides them from
        # every other token, and zeroing also keeps a NaN or inf in padding from leaking through
        # 0 * x products.
        obj = torch.where(occupied.unsqueeze(-1), obj, torch.zeros_like(obj))
        ee = self.ee_embed(rearrange(ee_token, "b t f -> (b t) 1 f"))
        table = self.table_token.expand(N, 1, self.width)
        x = torch.cat([obj, ee, table], dim=1)  # (N, K + 2, W)
        always = torch.ones(N, 2, dtype=torch.bool, device=x.device)
        key_mask = torch.cat([occupied, always], dim=1)  # (N, K + 2)
        for block in self.blocks:
            x = block(x, key_mask)
        x = self.norm(x)
        pooled = self.pool(self.pool_query.expand(N, 1, self.width), x, key_mask)[:, 0]
        z = self.head(pooled)
        return rearrange(z, "(b t) d -> b t d", b=B)
