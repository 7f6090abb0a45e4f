"""The visual encoder f_theta: an HF-transformers ViT read out at its CLS token.

LeWM builds its encoder with ``stable_pretraining.backbone.utils.vit_hf(size="tiny",
patch_size=14, image_size=224, pretrained=False, use_mask_token=False)``, i.e. a plain
``transformers.ViTModel`` without pooling layer or mask token, built from a ``ViTConfig`` with the
size preset's width/depth/heads, ``intermediate_size = 4 * hidden_size`` and every other field at
its HF default. We build exactly that module, so its state dict is LeWM's ``encoder.*`` block.

Pixels enter jepax models as uint8 ``(..., S, S, 3)`` frames straight from the corpus; the
conversion to float and the ImageNet normalization that LeWM applies in its data pipeline happen
here, on the model's device, so that loaders ship 4x fewer bytes and the deployed model needs no
external preprocessing.
"""

from __future__ import annotations

import torch
from einops import rearrange
from torch import nn
from transformers import ViTConfig, ViTModel

from jepax.models.config import VisionConfig

IMAGENET_MEAN = (0.485, 0.456, 0.406)
"""Per-channel mean LeWM normalizes its frames with (torchvision's ImageNet statistics)."""
IMAGENET_STD = (0.229, 0.224, 0.225)
"""Per-channel standard deviation LeWM normalizes its frames with."""

VIT_SIZES = {
    "tiny": (192, 12, 3),
    "small": (384, 12, 6),
    "base": (768, 12, 12),
    "large": (1024, 24, 16),
    "huge": (1280, 32, 16),
}
"""``vit_hf`` size presets: name -> (hidden_size, num_hidden_layers, num_attention_heads)."""


def vit_config(cfg: VisionConfig) -> ViTConfig:
    """The ``ViTConfig`` that ``vit_hf`` would build for these sizes (HF defaults elsewhere)."""
    if cfg.image_size % cfg.patch_size != 0:
        raise ValueError(
            f"vision.image_size={cfg.image_size} must be a multiple of "
            f"vision.patch_size={cfg.patch_size}"
        )
    if cfg.hidden_size % cfg.num_heads != 0:
        raise ValueError(
            f"vision.hidden_size={cfg.hidden_size} must be divisible by "
            f"vision.num_heads={cfg.num_heads}"
        )
    return ViTConfig(
        hidden_size=cfg.hidden_size,
        num_hidden_layers=cfg.num_layers,
        num_attention_heads=cfg.num_heads,
        intermediate_size=cfg.mlp_ratio * cfg.hidden_size,
        image_size=cfg.image_size,
        patch_size=cfg.patch_size,
    )


def build_vit(cfg: VisionConfig) -> ViTModel:
    """Build the ViT backbone with fresh weights (never downloads anything).

    Weight initialization is HF's ``ViTPreTrainedModel._init_weights`` (truncated normal,
    std 0.02, for linear/conv weights, CLS token and position embeddings; zero biases; unit
    LayerNorms), run by ``post_init`` inside the constructor, as in LeWM.
    """
    return ViTModel(vit_config(cfg), add_pooling_layer=False, use_mask_token=False)


class PixelNormalizer(nn.Module):
    """uint8 ``(N, S, S, 3)`` frames -> ImageNet-normalized float ``(N, 3, S, S)``.

    The statistics are non-persistent buffers: they follow the module's device but are not part
    of the state dict, so checkpoints keep LeWM's key set.
    """

    def __init__(self) -> None:
        super().__init__()
        mean = torch.tensor(IMAGENET_MEAN).view(1, 3, 1, 1)
        std = torch.tensor(IMAGENET_STD).view(1, 3, 1, 1)
        self.register_buffer("mean", mean, persistent=False)
        self.register_buffer("std", std, persistent=False)

    def forward(self, pixels: torch.Tensor) -> torch.Tensor:
        """Normalize frames.

        Args:
            pixels: uint8 (N, S, S, 3) RGB frames.

        Returns:
            float32 (N, 3, S, S) frames, (x / 255 - mean) / std.
        """
        if pixels.dtype != torch.uint8:
            raise TypeError(f"pixels must be uint8 (N, S, S, 3) RGB frames, got {pixels.dtype}")
        if pixels.ndim != 4 or pixels.shape[-1] != 3:
            raise ValueError(f"pixels must be (N, S, S, 3), got {tuple(pixels.shape)}")
        x = rearrange(pixels, "n h w c -> n c h w").float().div_(255.0)
        return (x - self.mean) / self.std


def encode_cls(vit: ViTModel, images: torch.Tensor) -> torch.Tensor:
    """Run the ViT and read out the CLS token, as LeWM does.

    Args:
        vit: the backbone from ``build_vit``.
        images: normalized float (N, 3, S, S) frames.

    Returns:
        (N, hidden_size) CLS-token features (after the final LayerNorm).
    """
    # interpolate_pos_encoding=True, as in LeWM: frames of another size than the one the
    # position table was built for are still encoded (HF returns the table untouched when the
    # sizes match, so this costs nothing at the training size).
    out = vit(pixel_values=images, interpolate_pos_encoding=True)
    return out.last_hidden_state[:, 0]
