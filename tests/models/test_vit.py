"""The visual encoder: LeWM's ViT layout, size, CLS read-out and on-device normalization."""

from __future__ import annotations

import pytest
import torch

from jepax.models.config import ModelConfig, VisionConfig
from jepax.models.vit import IMAGENET_MEAN, IMAGENET_STD, PixelNormalizer, build_vit
from jepax.models.world_model import VisualWorldModel


def test_paper_encoder_has_5_50m_parameters():
    vit = build_vit(VisionConfig())  # ViT-Tiny/14 at 224 px
    n = sum(p.numel() for p in vit.parameters())
    assert round(n / 1e6, 2) == 5.50, n


def test_vit_has_no_pooler_and_no_mask_token():
    keys = build_vit(VisionConfig()).state_dict().keys()
    assert not any(k.startswith("pooler") for k in keys)
    assert "embeddings.mask_token" not in keys
    assert "embeddings.cls_token" in keys


def test_normalizer_matches_imagenet_formula():
    px = torch.randint(0, 256, (2, 8, 8, 3), dtype=torch.uint8)
    out = PixelNormalizer()(px)
    mean = torch.tensor(IMAGENET_MEAN).view(1, 3, 1, 1)
    std = torch.tensor(IMAGENET_STD).view(1, 3, 1, 1)
    ref = (px.permute(0, 3, 1, 2).float() / 255 - mean) / std
    torch.testing.assert_close(out, ref)


def test_float_pixels_are_rejected_with_a_clear_error():
    with pytest.raises(TypeError, match="uint8"):
        PixelNormalizer()(torch.rand(1, 8, 8, 3))


def test_encode_shapes(smoke_cfg, batch):
    wm = VisualWorldModel(smoke_cfg.model).eval()
    z = wm.encode(batch["pixels"])
    B, T = batch["pixels"].shape[:2]
    assert z.shape == (B, T, smoke_cfg.model.embed_dim)
    # Frames are encoded independently: one frame's latent does not depend on the others.
    z0 = wm.encode(batch["pixels"][:1, :1])
    torch.testing.assert_close(z0[0, 0], z[0, 0], rtol=1e-4, atol=1e-5)


def test_normalization_buffers_are_not_in_the_state_dict():
    wm = VisualWorldModel(ModelConfig(vision=VisionConfig(32, 8, 32, 1, 2), embed_dim=32))
    assert not any(k.startswith("normalize") for k in wm.state_dict())
