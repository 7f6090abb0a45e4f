"""The physical encoder: size, shapes, masking of unoccupied slots, slot-order invariance."""

from __future__ import annotations

import torch

from jepax.models.config import PhysicalConfig
from jepax.models.physical import PhysicalEncoder


def test_paper_size_is_1_55m_within_10_percent():
    n = sum(p.numel() for p in PhysicalEncoder(192, PhysicalConfig()).parameters())
    assert abs(n - 1.55e6) / 1.55e6 < 0.10, n


def _enc(smoke_cfg):
    torch.manual_seed(0)
    return PhysicalEncoder(smoke_cfg.model.embed_dim, smoke_cfg.model.physical).eval()


def test_output_shape(smoke_cfg, batch):
    z = _enc(smoke_cfg)(batch["obj_tokens"], batch["ee_token"], batch["slot_mask"])
    B, T = batch["ee_token"].shape[:2]
    assert z.shape == (B, T, smoke_cfg.model.embed_dim)


def test_unoccupied_slot_content_changes_nothing(smoke_cfg, batch):
    enc = _enc(smoke_cfg)
    mask = batch["slot_mask"]
    assert (~mask).any(), "fixture must have unoccupied slots"
    ref = enc(batch["obj_tokens"], batch["ee_token"], mask)
    junk = batch["obj_tokens"].clone()
    free = ~mask[:, None, :, None].expand_as(junk)
    junk[free] = torch.randn(int(free.sum())) * 1e3
    assert torch.equal(enc(junk, batch["ee_token"], mask), ref)
    junk[free] = float("nan")  # even NaN padding must not leak
    assert torch.equal(enc(junk, batch["ee_token"], mask), ref)


def test_occupied_slot_content_matters(smoke_cfg, batch):
    enc = _enc(smoke_cfg)
    ref = enc(batch["obj_tokens"], batch["ee_token"], batch["slot_mask"])
    moved = batch["obj_tokens"].clone()
    moved[:, :, 0, -3:] += 1.0  # slot 0 is always occupied in the fixture
    assert not torch.allclose(enc(moved, batch["ee_token"], batch["slot_mask"]), ref)


def test_object_slot_order_does_not_matter(smoke_cfg, batch):
    enc = _enc(smoke_cfg)
    ref = enc(batch["obj_tokens"], batch["ee_token"], batch["slot_mask"])
    perm = torch.tensor([3, 1, 5, 0, 2, 4])
    out = enc(batch["obj_tokens"][:, :, perm], batch["ee_token"], batch["slot_mask"][:, perm])
    torch.testing.assert_close(out, ref, rtol=1e-4, atol=1e-5)


def test_skipping_slots_empty_in_the_whole_batch_changes_nothing(smoke_cfg, batch):
    enc = _enc(smoke_cfg).train()
    mask = batch["slot_mask"].clone()
    mask[:, 3:] = False  # columns 3-5 empty everywhere: skipped
    mask[0, 1] = False  # column 1 partly occupied: kept, masked where empty
    assert mask[:, 1].any() and not mask[:, 3:].any()

    def run(drop: bool):
        enc.zero_grad()
        enc.drop_empty_slots = drop
        tokens = batch["obj_tokens"].clone().requires_grad_(True)
        z = enc(tokens, batch["ee_token"], mask)
        (z * torch.linspace(-1, 1, z.shape[-1])).sum().backward()
        return z, tokens.grad, [p.grad.clone() for p in enc.parameters()]

    (z_fast, g_fast, p_fast), (z_full, g_full, p_full) = run(True), run(False)
    torch.testing.assert_close(z_fast, z_full, rtol=1e-5, atol=1e-6)
    # Tolerances on the scale of the whole gradient: the paths sum attention over different
    # token sets (float32 rounding of ~1e-7 on entries near zero, measured in CI), and some
    # entries are zero in exact arithmetic (attention's key biases: softmax ignores a shift).
    g_scale = float(g_full.abs().max())
    torch.testing.assert_close(g_fast, g_full, rtol=1e-4, atol=1e-5 * g_scale)
    scale = max(float(g.abs().max()) for g in p_full)
    for a, b in zip(p_fast, p_full, strict=True):
        torch.testing.assert_close(a, b, rtol=1e-4, atol=1e-5 * scale)
    assert g_full[:, :, 3:].abs().max() == 0  # empty slots never had a gradient
