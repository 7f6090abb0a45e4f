"""The action prior: its training chunks, what it learns, determinism, save / load."""

from __future__ import annotations

import dataclasses

import h5py
import torch

from jepax.data.corpus import read_manifest
from jepax.plan.action_vae import (
    ActionVAE,
    evaluate_prior,
    fit_action_vae,
    load_action_chunks,
    load_action_prior,
)
from jepax.plan.config import ActionPriorConfig


def test_chunks_stay_inside_training_episodes(smoke_corpus):
    """Every 5-row window of each training episode, none crossing its end or touching its
    zero-padded last row; nothing from other splits."""
    chunks = load_action_chunks(smoke_corpus, "train", 5)
    m = read_manifest(smoke_corpus)
    expected = []
    for i in m["splits"]["train"]:
        ep = m["episodes"][i]
        with h5py.File(smoke_corpus / m["shards"][ep["shard"]]["file"]) as f:
            rows = torch.from_numpy(f["action"][ep["offset"] : ep["offset"] + ep["length"]])
        assert rows[-1].abs().max() == 0  # the padded last row
        expected += [rows[s : s + 5] for s in range(ep["length"] - 5)]
    assert chunks.shape == (len(expected), 5, 25)
    assert sorted(map(tuple, chunks.flatten(1).tolist())) == sorted(
        map(tuple, torch.stack(expected).flatten(1).tolist())
    )


def test_reconstructs_training_chunks_better_than_its_prior_mean(smoke_prior):
    vae, chunks = smoke_prior
    m = evaluate_prior(vae, chunks)
    assert m["recon_mse"] < 0.5 * m["prior_mean_mse"], m
    assert m["recon_mse"] < m["data_mean_mse"], m


def test_fit_is_deterministic(smoke_corpus):
    chunks = load_action_chunks(smoke_corpus, "train")
    cfg = ActionPriorConfig(steps=5, batch_size=16, latent_dim=4, hidden=32)
    a, b = fit_action_vae(chunks, cfg, seed=7), fit_action_vae(chunks, cfg, seed=7)
    c = fit_action_vae(chunks, cfg, seed=8)
    sa, sb, sc = a.state_dict(), b.state_dict(), c.state_dict()
    assert all(torch.equal(sa[k], sb[k]) for k in sa)
    assert not all(torch.equal(sa[k], sc[k]) for k in sa)


def test_paper_architecture():
    vae = ActionVAE()
    shapes = [tuple(p.shape) for p in vae.parameters() if p.ndim == 2]
    assert shapes == [(512, 125), (512, 512), (64, 512), (512, 32), (512, 512), (125, 512)]
    assert vae.decode(torch.zeros(3, 2, 32)).shape == (3, 2, 5, 25)
    assert dataclasses.asdict(ActionPriorConfig())["beta"] == 0.1


def test_save_load_roundtrip(tmp_path, smoke_prior):
    import json

    vae, _ = smoke_prior
    d = tmp_path / "action_prior"
    d.mkdir()
    torch.save(vae.state_dict(), d / "weights.pt")
    (d / "config.json").write_text(json.dumps({"model": vae.arch()}))
    loaded = load_action_prior(tmp_path)  # the parent directory is accepted too
    u = torch.randn(4, 32)
    torch.testing.assert_close(loaded.decode(u), vae.decode(u))
    assert not loaded.training
