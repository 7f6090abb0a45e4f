"""Statistics: mean ± SD, the clustered sign-flip test and the exact McNemar test."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.stats import binomtest

from jepax.stats import mcnemar_exact, mean_sd, sign_flip_exact, sign_flip_test


def test_mean_sd_is_sample_sd():
    m, s = mean_sd([1.0, 2.0, 4.0])
    assert m == pytest.approx(7 / 3) and s == pytest.approx(np.std([1, 2, 4], ddof=1))
    assert np.isnan(mean_sd([3.0])[1])


def test_sign_flip_monte_carlo_agrees_with_exact_enumeration():
    rng = np.random.default_rng(0)
    diff = rng.integers(-1, 2, size=12).astype(float) + 0.3
    clusters = np.repeat(np.arange(6), 2)
    exact = sign_flip_exact(diff, clusters)
    mc = sign_flip_test(diff, clusters, n_mc=20_000, seed=1)
    se = np.sqrt(exact.p_value * (1 - exact.p_value) / 20_000)
    assert 0.01 < exact.p_value < 0.99 and abs(mc.p_value - exact.p_value) < 4 * se + 1e-4
    assert exact.n_clusters == mc.n_clusters == 6
    assert sign_flip_test(diff, clusters, n_mc=1000, seed=1) == sign_flip_test(
        diff, clusters, n_mc=1000, seed=1
    )


def test_sign_flip_exact_small_case_by_hand():
    # Cluster sums (1, 2, 3): |±1 ±2 ±3| >= 6 only for all-plus and all-minus -> p = 2/8.
    r = sign_flip_exact([1.0, 1.0, 1.0, 1.0, 1.0, 1.0], [0, 1, 1, 2, 2, 2])
    assert r.p_value == 2 / 8 and r.mean_diff == 1.0


def test_sign_flip_respects_clusters():
    """Five scenarios per source episode, all favouring a: ignoring the clustering treats them
    as 20 independent signs and reports a far smaller p than the 4 real ones allow."""
    diff = np.ones(20)
    clusters = np.repeat(np.arange(4), 5)
    clustered = sign_flip_test(diff, clusters, n_mc=20_000, seed=0)
    naive = sign_flip_test(diff, None, n_mc=20_000, seed=0)
    assert clustered.p_value == pytest.approx(2 / 16, abs=0.01)
    assert naive.p_value == 1 / 20_001 == naive.p_resolution < clustered.p_value


def test_sign_flip_resolution_limit():
    r = sign_flip_test(np.ones(40), n_mc=1000, seed=0)
    assert r.p_value == r.p_resolution == 1 / 1001 and r.n_mc == 1000


def test_mcnemar_matches_binomial_test():
    rng = np.random.default_rng(0)
    a = rng.random(150) < 0.7
    b = rng.random(150) < 0.5
    r = mcnemar_exact(a, b)
    n10, n01 = int((a & ~b).sum()), int((~a & b).sum())
    assert (r.a_only, r.b_only, r.n) == (n10, n01, 150)
    assert r.p_value == binomtest(n10, n10 + n01, 0.5).pvalue
    assert mcnemar_exact(a, a).p_value == 1.0
    with pytest.raises(ValueError, match="binary outcomes"):
        mcnemar_exact(np.array([0, 2]), np.array([0, 1]))


def _ctl(successes, episodes, first_id=0):
    return {
        "scenarios": [
            {
                "id": first_id + i,
                "episode": e,
                "config": "c",
                "family": "f",
                "start_row": i,
                "success": bool(s),
            }
            for i, (s, e) in enumerate(zip(successes, episodes, strict=True))
        ]
    }


def test_pooled_sign_flip_clusters_an_episode_across_seeds():
    """Seeds pool scenarios, not clusters: 2 seeds x 6 scenarios of 3 episodes are 12
    differences in 3 clusters, so the smallest attainable p stays 2 / 2^3 = 0.25."""
    from jepax.stats import compare_control_pooled, sign_flip_exact

    eps = [0, 0, 1, 1, 2, 2]
    a, b = _ctl([1] * 6, eps), _ctl([0] * 6, eps)
    res = compare_control_pooled([(a, b), (a, b)], n_mc=20_000, seed=0)
    assert res["n"] == 12 and res["seeds"] == 2 and res["sign_flip"]["n_clusters"] == 3
    assert res["mean_diff"] == 1.0 and res["success_a"] == 1.0 and res["success_b"] == 0.0
    exact = sign_flip_exact(np.ones(12), np.array(eps * 2)).p_value
    assert exact == pytest.approx(0.25) and res["sign_flip"]["p_value"] == pytest.approx(
        0.25, abs=0.02
    )
    same = compare_control_pooled([(a, a), (b, b)], n_mc=999)
    assert same["mean_diff"] == 0.0 and same["sign_flip"]["p_value"] == 1.0


def test_pooled_sign_flip_refuses_mismatched_scenarios():
    from jepax.stats import compare_control_pooled

    eps = [0, 1, 2]
    a, b = _ctl([1, 0, 1], eps), _ctl([0, 0, 1], eps)
    other = _ctl([1, 1, 1], eps, first_id=10)
    with pytest.raises(ValueError, match="different scenario sets"):
        compare_control_pooled([(a, b), (other, _ctl([0, 0, 0], eps, first_id=10))])
    with pytest.raises(ValueError):
        compare_control_pooled([(a, other)])
    with pytest.raises(ValueError, match="no"):
        compare_control_pooled([])
