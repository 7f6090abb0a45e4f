"""Effective rank (participation ratio) and the rank-controlled forecast probe."""

from __future__ import annotations

import numpy as np
import pytest

from jepax.eval.probes.config import ProbeFitConfig, resolve_fit
from jepax.eval.probes.latents import episode_split
from jepax.eval.probes.rank import effective_rank, participation_ratio, pca, rank_probe


@pytest.mark.parametrize("k", [1, 4, 16])
def test_participation_ratio_of_isotropic_gaussian_is_k(k):
    rng = np.random.default_rng(k)
    q, _ = np.linalg.qr(rng.normal(size=(32, 32)))
    x = rng.normal(size=(20_000, k)) @ q[:, :k].T * 3.0 + 5.0  # rotated, scaled, shifted
    assert effective_rank(x) == pytest.approx(k, rel=0.02)


def test_participation_ratio_formula():
    assert participation_ratio([2.0, 2.0, 0.0]) == 2.0
    assert participation_ratio([3.0, 1.0]) == 16 / 10
    with pytest.raises(ValueError, match="all-zero"):
        participation_ratio([0.0, 0.0])


def test_pca_orders_components():
    rng = np.random.default_rng(0)
    x = rng.normal(size=(5000, 3)) * [1.0, 3.0, 2.0]
    _, lam, basis = pca(x)
    assert np.all(np.diff(lam) <= 0)
    assert abs(basis[1, 0]) > 0.99 and lam[0] == pytest.approx(9.0, rel=0.1)


def test_rank_probe_rows_and_fit_only_basis(linear):
    z, ep = linear["z"], linear["episode"]
    split = episode_split(ep, 0.25, 0)
    fit = resolve_fit(ProbeFitConfig(steps=50, batch=128, horizon=5))
    r = rank_probe(z, linear["action"], ep, split, fit, [8, 4, 2], native=True)
    assert [row["projection"] for row in r["rows"]] == ["native", "k=4", "k=2"]
    assert r["skipped"] == [{"k": 8, "reason": "k >= D = 8: no projection to make"}]
    native, k4, k2 = r["rows"]
    assert native["effective_rank"] == r["effective_rank"] and native["retained_variance"] == 1
    assert k2["effective_rank"] <= 2 and 0 < k2["retained_variance"] < k4["retained_variance"] < 1
    assert all(np.isfinite(row["drift_mean"]) for row in r["rows"])
    # The basis and the spectrum come from the fit episodes only: evaluation rows do not move them.
    z2 = z.copy()
    z2[split == 1] *= 100.0
    r2 = rank_probe(z2, linear["action"], ep, split, fit, [4], native=False)
    assert r2["effective_rank"] == r["effective_rank"]
    assert r2["rows"][0]["retained_variance"] == k4["retained_variance"]
