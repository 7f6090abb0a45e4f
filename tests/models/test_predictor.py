"""The predictor: AdaLN-zero initialization, causality, and the world-model protocol."""

from __future__ import annotations

import torch

from jepax.models.world_model import VisualWorldModel


def _wm(smoke_cfg):
    torch.manual_seed(0)
    return VisualWorldModel(smoke_cfg.model).eval()


def test_adaln_gates_start_at_zero(smoke_cfg):
    for block in _wm(smoke_cfg).predictor.transformer.layers:
        lin = block.adaLN_modulation[-1]
        assert torch.count_nonzero(lin.weight) == 0 and torch.count_nonzero(lin.bias) == 0


def test_at_init_the_predictor_ignores_the_action(smoke_cfg):
    wm = _wm(smoke_cfg)
    z = torch.randn(4, 3, smoke_cfg.model.embed_dim)
    a1, a2 = torch.rand(4, 3, 25) * 2 - 1, torch.rand(4, 3, 25) * 2 - 1
    assert torch.equal(wm.predict_sequence(z, a1), wm.predict_sequence(z, a2))
    # ...and once the modulation is non-zero, actions matter (the test can fail).
    for block in wm.predictor.transformer.layers:
        torch.nn.init.normal_(block.adaLN_modulation[-1].weight, std=0.1)
    assert not torch.allclose(wm.predict_sequence(z, a1), wm.predict_sequence(z, a2))


def test_predictor_is_causal(smoke_cfg):
    wm = _wm(smoke_cfg)
    for block in wm.predictor.transformer.layers:  # open the gates so attention is used
        torch.nn.init.normal_(block.adaLN_modulation[-1].weight, std=0.1)
        torch.nn.init.normal_(block.adaLN_modulation[-1].bias, std=0.1)
    z = torch.randn(2, 3, smoke_cfg.model.embed_dim)
    a = torch.rand(2, 3, 25)
    p = wm.predict_sequence(z, a)
    z2, a2 = z.clone(), a.clone()
    z2[:, 2] += 1.0
    a2[:, 2] += 1.0
    p2 = wm.predict_sequence(z2, a2)
    torch.testing.assert_close(p2[:, :2], p[:, :2])
    assert not torch.allclose(p2[:, 2], p[:, 2])


def test_predict_and_rollout_shapes_and_consistency(smoke_cfg, batch):
    wm = _wm(smoke_cfg)
    for block in wm.predictor.transformer.layers:
        torch.nn.init.normal_(block.adaLN_modulation[-1].weight, std=0.1)
    D = smoke_cfg.model.embed_dim
    z = wm.encode(batch["pixels"])  # (B, 4, D)
    a = batch["action"]  # (B, 3, A)
    B = z.shape[0]
    assert wm.predict(z[:, :3], a).shape == (B, D)
    # Teacher forcing on the true history == the last prediction of predict_sequence.
    torch.testing.assert_close(wm.predict(z[:, :3], a), wm.predict_sequence(z[:, :3], a)[:, -1])
    # Rollout from one frame with 3 actions = 3 autoregressive predict calls.
    traj = wm.rollout(z[:, :1], a)
    assert traj.shape == (B, 3, D)
    hist = z[:, :1]
    for i in range(3):
        nxt = wm.predict(hist, a[:, : i + 1])
        torch.testing.assert_close(traj[:, i], nxt, rtol=1e-4, atol=1e-5)
        hist = torch.cat([hist, nxt[:, None]], dim=1)
    # Planner layout: (B, S) candidates sharing one observed history.
    S, N = 5, 4
    cand = torch.rand(B, S, 2 - 1 + N, 25)
    out = wm.rollout(z[:, None, :2], cand)
    assert out.shape == (B, S, N, D)
    torch.testing.assert_close(out[:, 1], wm.rollout(z[:, :2], cand[:, 1]), rtol=1e-4, atol=1e-5)
