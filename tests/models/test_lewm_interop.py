"""LeWM checkpoint interop: a LeWM-layout model's weights load into jepax and agree exactly.

``_lewm`` below is an independent minimal re-implementation of LeWM's module layout (``jepa.JEPA``
with ``module.ARPredictor``, ``Embedder`` and ``MLP``), written from LeWM's source for this test
only; the encoder is the HF ``ViTModel`` that LeWM's ``vit_hf`` builds.
"""

from __future__ import annotations

import json

import pytest
import torch
import torch.nn.functional as F
from torch import nn
from transformers import ViTConfig, ViTModel

from jepax.models.lewm_interop import export_lewm, load_lewm, to_legacy_layout
from jepax.models.vit import IMAGENET_MEAN, IMAGENET_STD
from jepax.models.world_model import VisualWorldModel


class _lewm:  # namespace of the reference modules
    class MLP(nn.Module):
        def __init__(self, i, h, o):
            super().__init__()
            self.net = nn.Sequential(nn.Linear(i, h), nn.BatchNorm1d(h), nn.GELU(), nn.Linear(h, o))

        def forward(self, x):
            return self.net(x)

    class Embedder(nn.Module):
        def __init__(self, input_dim, emb_dim, smoothed_dim=10, mlp_scale=4):
            super().__init__()
            self.patch_embed = nn.Conv1d(input_dim, smoothed_dim, 1)
            self.embed = nn.Sequential(
                nn.Linear(smoothed_dim, mlp_scale * emb_dim),
                nn.SiLU(),
                nn.Linear(mlp_scale * emb_dim, emb_dim),
            )

        def forward(self, x):
            return self.embed(self.patch_embed(x.float().transpose(1, 2)).transpose(1, 2))

    class Attn(nn.Module):
        def __init__(self, dim, heads, dim_head):
            super().__init__()
            self.h = heads
            self.norm = nn.LayerNorm(dim)
            self.to_qkv = nn.Linear(dim, 3 * heads * dim_head, bias=False)
            self.to_out = nn.Sequential(nn.Linear(heads * dim_head, dim), nn.Dropout(0.0))

        def forward(self, x):
            b, t, _ = x.shape
            q, k, v = self.to_qkv(self.norm(x)).chunk(3, -1)
            q, k, v = (y.view(b, t, self.h, -1).transpose(1, 2) for y in (q, k, v))
            o = F.scaled_dot_product_attention(q, k, v, is_causal=True)
            return self.to_out(o.transpose(1, 2).reshape(b, t, -1))

    class Block(nn.Module):
        def __init__(self, dim, heads, dim_head, mlp_dim):
            super().__init__()
            self.attn = _lewm.Attn(dim, heads, dim_head)
            self.mlp = nn.Module()
            self.mlp.net = nn.Sequential(
                nn.LayerNorm(dim),
                nn.Linear(dim, mlp_dim),
                nn.GELU(),
                nn.Dropout(0.0),
                nn.Linear(mlp_dim, dim),
                nn.Dropout(0.0),
            )
            self.norm1 = nn.LayerNorm(dim, elementwise_affine=False, eps=1e-6)
            self.norm2 = nn.LayerNorm(dim, elementwise_affine=False, eps=1e-6)
            self.adaLN_modulation = nn.Sequential(nn.SiLU(), nn.Linear(dim, 6 * dim))

        def forward(self, x, c):
            s1, c1, g1, s2, c2, g2 = self.adaLN_modulation(c).chunk(6, -1)
            x = x + g1 * self.attn(self.norm1(x) * (1 + c1) + s1)
            return x + g2 * self.mlp.net(self.norm2(x) * (1 + c2) + s2)

    class ARPredictor(nn.Module):
        def __init__(self, num_frames, dim, depth, heads, dim_head, mlp_dim):
            super().__init__()
            self.pos_embedding = nn.Parameter(torch.randn(1, num_frames, dim))
            self.transformer = nn.Module()
            self.transformer.norm = nn.LayerNorm(dim)
            self.transformer.layers = nn.ModuleList(
                [_lewm.Block(dim, heads, dim_head, mlp_dim) for _ in range(depth)]
            )

        def forward(self, x, c):
            x = x + self.pos_embedding[:, : x.shape[1]]
            for blk in self.transformer.layers:
                x = blk(x, c)
            return self.transformer.norm(x)

    class JEPA(nn.Module):
        def __init__(self, vit_cfg, D, H, A, depth, heads, dim_head, mlp_dim, hidden):
            super().__init__()
            self.encoder = ViTModel(vit_cfg, add_pooling_layer=False, use_mask_token=False)
            self.predictor = _lewm.ARPredictor(H, D, depth, heads, dim_head, mlp_dim)
            self.action_encoder = _lewm.Embedder(A, D)
            self.projector = _lewm.MLP(vit_cfg.hidden_size, hidden, D)
            self.pred_proj = _lewm.MLP(D, hidden, D)

        def encode(self, images):  # images: normalized (B, T, 3, S, S)
            b, t = images.shape[:2]
            cls = self.encoder(images.flatten(0, 1), interpolate_pos_encoding=True)
            return self.projector(cls.last_hidden_state[:, 0]).view(b, t, -1)

        def predict(self, emb, act_emb):
            b, t, d = emb.shape
            return self.pred_proj(self.predictor(emb, act_emb).reshape(b * t, d)).view(b, t, d)


def _randomize(module: nn.Module) -> None:
    """Random weights everywhere (incl. the zero-initialized AdaLN and BN statistics)."""
    g = torch.Generator().manual_seed(1)
    with torch.no_grad():
        for p in module.parameters():
            p.copy_(torch.randn(p.shape, generator=g) * 0.1)
        for name, b in module.named_buffers():
            if name.endswith("running_var"):
                b.copy_(torch.rand(b.shape, generator=g) + 0.5)
            elif name.endswith("running_mean"):
                b.copy_(torch.randn(b.shape, generator=g) * 0.1)


def _reference(cfg):
    m = cfg.model
    vit_cfg = ViTConfig(
        hidden_size=m.vision.hidden_size,
        num_hidden_layers=m.vision.num_layers,
        num_attention_heads=m.vision.num_heads,
        intermediate_size=4 * m.vision.hidden_size,
        image_size=m.vision.image_size,
        patch_size=m.vision.patch_size,
    )
    p = m.predictor
    ref = _lewm.JEPA(
        vit_cfg,
        m.embed_dim,
        m.history,
        m.action_dim,
        p.depth,
        p.heads,
        p.dim_head,
        p.mlp_dim,
        m.projector_hidden,
    )
    _randomize(ref)
    return ref.eval()


def _lewm_config_json(cfg) -> dict:
    """config.json as LeWM writes it (resolved Hydra model config), for a custom ViT size."""
    m = cfg.model
    D, p = m.embed_dim, m.predictor
    mlp = {
        "_target_": "module.MLP",
        "input_dim": D,
        "output_dim": D,
        "hidden_dim": m.projector_hidden,
        "norm_fn": {"_target_": "torch.nn.BatchNorm1d", "_partial_": True},
    }
    return {
        "_target_": "jepa.JEPA",
        "embed_dim": D,
        "history_size": m.history,
        "encoder": {
            "_target_": "stable_pretraining.backbone.utils.vit_hf",
            "size": "tiny",
            "patch_size": m.vision.patch_size,
            "image_size": m.vision.image_size,
            "pretrained": False,
            "use_mask_token": False,
            "hidden_size": m.vision.hidden_size,
            "num_hidden_layers": m.vision.num_layers,
            "num_attention_heads": m.vision.num_heads,
        },
        "predictor": {
            "_target_": "module.ARPredictor",
            "num_frames": m.history,
            "input_dim": D,
            "hidden_dim": D,
            "output_dim": D,
            "depth": p.depth,
            "heads": p.heads,
            "mlp_dim": p.mlp_dim,
            "dim_head": p.dim_head,
            "dropout": 0.1,
            "emb_dropout": 0.0,
        },
        "action_encoder": {"_target_": "module.Embedder", "input_dim": m.action_dim, "emb_dim": D},
        "projector": {**mlp, "input_dim": m.vision.hidden_size},
        "pred_proj": mlp,
    }


# The released weights.pt were written with transformers 4.x; this is that ViT naming, written
# out independently of jepax.models.lewm_interop.
_LEGACY = {
    "attention.q_proj": "attention.attention.query",
    "attention.k_proj": "attention.attention.key",
    "attention.v_proj": "attention.attention.value",
    "attention.o_proj": "attention.output.dense",
    "mlp.fc1": "intermediate.dense",
    "mlp.fc2": "output.dense",
}


def _as_released(sd: dict) -> dict:
    out = {}
    for k, v in sd.items():
        if k.startswith("encoder.layers."):
            _, _, i, rest = k.split(".", 3)
            for new, old in _LEGACY.items():
                if rest.startswith(new + "."):
                    rest = old + rest[len(new) :]
            k = f"encoder.encoder.layer.{i}.{rest}"
        out[k] = v
    return out


def _compare(ref, wm: VisualWorldModel, batch) -> None:
    px = batch["pixels"]
    mean = torch.tensor(IMAGENET_MEAN).view(1, 1, 3, 1, 1)
    std = torch.tensor(IMAGENET_STD).view(1, 1, 3, 1, 1)
    images = (px.permute(0, 1, 4, 2, 3).float() / 255 - mean) / std
    with torch.no_grad():
        z_ref = ref.encode(images)
        z = wm.encode(px)
        torch.testing.assert_close(z, z_ref, rtol=1e-5, atol=1e-5)
        a = batch["action"]
        p_ref = ref.predict(z_ref[:, :3], ref.action_encoder(a))
        torch.testing.assert_close(wm.predict_sequence(z[:, :3], a), p_ref, rtol=1e-5, atol=1e-5)


def test_lewm_checkpoint_loads_and_matches(tmp_path, smoke_cfg, batch):
    ref = _reference(smoke_cfg)
    torch.save(_as_released(ref.state_dict()), tmp_path / "weights.pt")
    (tmp_path / "config.json").write_text(json.dumps(_lewm_config_json(smoke_cfg)))
    wm = load_lewm(tmp_path)
    assert wm.cfg.vision.hidden_size == smoke_cfg.model.vision.hidden_size
    _compare(ref, wm, batch)


def test_installed_transformers_naming_also_loads(tmp_path, smoke_cfg, batch):
    ref = _reference(smoke_cfg)
    torch.save(
        {"state_dict": {f"model.{k}": v for k, v in ref.state_dict().items()}},
        tmp_path / "weights.pt",
    )
    (tmp_path / "config.json").write_text(json.dumps(_lewm_config_json(smoke_cfg)))
    _compare(ref, load_lewm(tmp_path), batch)


@pytest.mark.parametrize("layout", ["lewm-repo", "swm"])
def test_export_round_trips_in_both_layouts(tmp_path, smoke_cfg, batch, layout):
    """lewm-repo: the released checkpoints' transformers-4.x keys; swm: the installed names."""
    ref = _reference(smoke_cfg)
    wm = VisualWorldModel(smoke_cfg.model)
    wm.load_state_dict(ref.state_dict())
    wm.eval()
    export_lewm(wm, tmp_path / "deploy", extra={"arm": "visual"}, layout=layout)
    sd = torch.load(tmp_path / "deploy" / "weights.pt", weights_only=True)
    want = _as_released(ref.state_dict()) if layout == "lewm-repo" else wm.state_dict()
    assert sd.keys() == want.keys()
    cfg = json.loads((tmp_path / "deploy" / "config.json").read_text())
    for key in ("encoder", "predictor", "action_encoder", "projector", "pred_proj"):
        assert key in cfg
    assert cfg["predictor"]["num_frames"] == smoke_cfg.model.history
    assert cfg["jepax"]["arm"] == "visual"
    _compare(ref, load_lewm(tmp_path / "deploy"), batch)
    assert not list((tmp_path / "deploy").glob("*.tmp"))


def test_legacy_names_round_trip():
    wm = VisualWorldModel(_tiny_model())
    sd = wm.state_dict()
    legacy = to_legacy_layout(sd)
    assert any(k.startswith("encoder.encoder.layer.0.attention.attention.query") for k in legacy)
    assert legacy.keys() == _as_released(sd).keys()


def _tiny_model():
    from jepax.models.config import ModelConfig, VisionConfig

    return ModelConfig(embed_dim=32, vision=VisionConfig(32, 8, 32, 1, 2))


def test_the_weights_file_given_is_the_one_loaded(tmp_path, smoke_cfg, batch, capsys):
    """swm 0.1.1's training script writes weights_epoch_{N}.pt and the whole training config
    (the model under "model"); a file means that file, a folder its newest epoch."""
    refs = {n: _reference(smoke_cfg) for n in (3, 10)}
    with torch.no_grad():  # epoch 10 trained on: other weights than epoch 3's
        for p in refs[10].parameters():
            p.add_(0.05 * torch.randn_like(p))
    for n, ref in refs.items():
        torch.save(ref.state_dict(), tmp_path / f"weights_epoch_{n}.pt")
    training_config = {"trainer": {"max_epochs": 10}, "model": _lewm_config_json(smoke_cfg)}
    (tmp_path / "config.json").write_text(json.dumps(training_config))
    _compare(refs[3], load_lewm(tmp_path / "weights_epoch_3.pt"), batch)
    _compare(refs[10], load_lewm(tmp_path), batch)
    assert "loading weights_epoch_10.pt" in capsys.readouterr().err
    with pytest.raises(FileNotFoundError, match="weights_epoch_7.pt: no such weights file"):
        load_lewm(tmp_path / "weights_epoch_7.pt")
