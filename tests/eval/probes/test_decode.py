"""The decoding probe: pooled per-group R² and its two extremes."""

from __future__ import annotations

import numpy as np

from jepax.eval.probes.config import ProbeFitConfig, resolve_fit
from jepax.eval.probes.decode import decode_probe, r2_groups
from jepax.eval.probes.latents import episode_split


def test_r2_groups_pools_columns_about_the_held_out_mean():
    true = np.array([[0.0, 10.0], [2.0, 30.0], [4.0, 20.0]])
    pred = np.array([[1.0, 10.0], [2.0, 20.0], [3.0, 20.0]])
    r = r2_groups(pred, true, {"a": [0], "b": [1], "ab": [0, 1]})
    assert r["a"] == 1 - 2 / 8 and r["b"] == 1 - 100 / 200
    assert r["ab"] == 1 - 102 / 208  # pooled, not the mean of the columns' R²
    assert r2_groups(true, true, {"a": [0]})["a"] == 1.0
    assert np.isnan(r2_groups(pred, np.ones_like(true), {"a": [0]})["a"])


def _data(target_fn, seed=0):
    rng = np.random.default_rng(seed)
    n_ep, length, dim = 40, 30, 8
    z = rng.normal(size=(n_ep * length, dim)).astype(np.float32)
    episode = np.repeat(np.arange(n_ep), length)
    return z, target_fn(z, rng).astype(np.float32), episode


def _fit(**kw):
    return resolve_fit(ProbeFitConfig(steps=300, batch=256, **kw), "decode")


def test_linear_function_of_the_latents_decodes_near_one():
    w = np.random.default_rng(1).normal(size=(8, 4))
    z, y, ep = _data(lambda z, rng: z @ w * [1, 1, 100, 0.01])  # column scales do not matter
    split = episode_split(ep, 0.25, 0)
    r = decode_probe(z, y, {"pos": [0, 1], "other": [2, 3]}, split, _fit())
    assert r["r2"]["pos"] > 0.95 and r["r2"]["other"] > 0.95
    assert min(r["r2_per_column"]) > 0.95
    assert r["data"]["eval_frames"] == 10 * 30 and r["r2_sd"]["pos"] is None


def test_independent_noise_decodes_near_zero():
    z, y, ep = _data(lambda z, rng: rng.normal(size=(len(z), 3)))
    r = decode_probe(z, y, {"noise": [0, 1, 2]}, episode_split(ep, 0.25, 0), _fit())
    assert r["r2"]["noise"] < 0.1
