"""The fresh-predictor forecast probe: alignment, the drift formula, and its two extremes."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from jepax.eval.probes.config import ProbeFitConfig, resolve_fit
from jepax.eval.probes.forecast import drift_metrics, forecast_probe, rollout, start_rows
from jepax.eval.probes.latents import episode_split

FAST = {"steps": 300, "batch": 256}


def _probe(d: dict, **kw) -> dict:
    split = episode_split(d["episode"], 0.25, seed=0)
    fit = resolve_fit(ProbeFitConfig(**{**FAST, **kw}))
    return forecast_probe(d["z"], d["action"], d["episode"], split, fit)


def test_rollout_alignment_with_the_true_dynamics(linear):
    """The true transition z_{t+1} = M z_t + B a_t rolled out by `rollout` reproduces the
    recorded future exactly: the probe's action a_t is the chunk leading from row t to t+1."""
    m = torch.tensor(linear["M"], dtype=torch.float64)
    b = torch.tensor(linear["B"], dtype=torch.float64)
    z = torch.tensor(linear["z"], dtype=torch.float64)
    a = torch.tensor(linear["action"], dtype=torch.float64)
    starts, info = start_rows(linear["episode"], np.ones(len(z), bool), history=3, horizon=20)
    assert info["starts"] == 40 * (40 - 2 - 20)
    pred = rollout(
        lambda zh, ah: zh[:, -1] @ m.T + ah[:, -1] @ b.T,
        z,
        a,
        torch.from_numpy(starts),
        history=3,
        horizon=20,
        eval_batch=100,
    )
    true = z[torch.from_numpy(starts)[:, None] + torch.arange(1, 21)]
    torch.testing.assert_close(pred, true, rtol=1e-4, atol=1e-4)


def test_copy_predictor_has_drift_exactly_one(walk):
    """The constant-latent baseline is the denominator, so copying z_t gives drift 1 exactly."""
    z, a = torch.from_numpy(walk["z"]), torch.from_numpy(walk["action"])
    starts = torch.from_numpy(start_rows(walk["episode"], np.ones(len(z), bool), 3, 20)[0])
    pred = rollout(lambda zh, ah: zh[:, -1], z, a, starts, history=3, horizon=20)
    true = z[starts[:, None] + torch.arange(1, 21)]
    m = drift_metrics(pred.numpy(), true.numpy(), z[starts].numpy())
    assert m["drift_per_h"] == [1.0] * 20 and m["drift_mean"] == 1.0
    assert m["raw_mean"] == m["copy_mean"] > 0


def test_drift_metrics_formula():
    """drift(h) is a ratio of expectations; drift_mean averages the ratios, not raw / copy."""
    z0 = np.zeros((2, 1))
    true = np.array([[[1.0], [2.0]], [[3.0], [2.0]]])  # copy error: h1 mean 2, h2 mean 2
    pred = np.array([[[1.0], [2.0]], [[2.0], [0.0]]])  # raw error: h1 mean 0.5, h2 mean 1
    m = drift_metrics(pred, true, z0)
    assert m["drift_per_h"] == [0.25, 0.5] and m["drift_mean"] == 0.375
    assert m["raw_mean"] == 0.75 and m["copy_mean"] == 2.0
    with pytest.raises(ValueError, match="copy baseline has zero error"):
        drift_metrics(pred, np.zeros_like(true), z0)


@pytest.mark.parametrize("head", ["residual", "direct"])
def test_predictable_linear_dynamics_give_drift_near_zero(linear, head):
    r = _probe(linear, head=head)
    assert r["drift_mean"] < 0.1, r["drift_per_h"]
    assert len(r["drift_per_h"]) == 20 and r["data"]["eval_starts"] == 10 * 18


def test_action_independent_random_walk_is_not_forecastable(walk):
    """Nothing leaks from the future: on a random walk the best predictor is the copy."""
    r = _probe(walk, head="residual")
    assert r["drift_mean"] > 0.9, r["drift_per_h"]


def test_seeded_and_deterministic(linear):
    def per_seed(r):
        return [{k: v for k, v in s.items() if k != "train_s"} for s in r["per_seed"]]

    a = _probe(linear, steps=30, seeds=[0, 1])
    b = _probe(linear, steps=30, seeds=[0, 1])
    assert per_seed(a) == per_seed(b)  # bit-identical on CPU
    assert a["per_seed"][0]["drift_mean"] != a["per_seed"][1]["drift_mean"]
    assert a["drift_sd"] > 0
    assert np.isclose(a["drift_mean"], np.mean([s["drift_mean"] for s in a["per_seed"]]))


def test_short_episodes_are_reported_or_rejected():
    rng = np.random.default_rng(0)
    lengths = np.r_[np.full(8, 30), np.full(8, 10)]
    episode = np.repeat(np.arange(16), lengths)
    n = len(episode)
    z = rng.normal(size=(n, 3)).astype(np.float32)
    a = rng.normal(size=(n, 1)).astype(np.float32)
    split = np.isin(episode, [0, 1, 8, 9]).astype(np.int8)
    fit = resolve_fit(ProbeFitConfig(steps=5, batch=8))
    r = forecast_probe(z, a, episode, split, fit)
    assert r["data"]["eval_episodes_used"] == 2 and r["data"]["eval_episodes_too_short"] == 2
    assert r["data"]["eval_starts"] == 2 * (30 - 22)
    split = np.isin(episode, [8, 9]).astype(np.int8)
    with pytest.raises(ValueError, match=r"shorter than history \+ horizon = 23 rows"):
        forecast_probe(z, a, episode, split, fit)


def test_protocol_defaults():
    mt = resolve_fit(ProbeFitConfig())
    assert (mt.head, mt.steps, mt.batch, mt.cosine) == ("direct", 20_000, 512, True)
    st = resolve_fit(ProbeFitConfig(protocol="singletask"))
    assert (st.head, st.steps, st.batch, st.cosine) == ("residual", 30_000, 256, False)
    assert resolve_fit(ProbeFitConfig(protocol="singletask", head="direct", steps=7)).steps == 7
    dec = resolve_fit(ProbeFitConfig(), "decode")
    assert (dec.steps, dec.batch) == (6_000, 1024)
    with pytest.raises(ValueError, match="probe.head must be residual or direct"):
        resolve_fit(ProbeFitConfig(head="mlp"))
