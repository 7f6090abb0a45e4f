"""Statistics of the paper (Appendix B, "Statistical tests"), as pure functions.

- :func:`mean_sd`: mean ± sample SD over training seeds (the tables' ``mean_{±SD}``).
- :func:`sign_flip_test`: episode-clustered paired sign-flip (randomisation) test with Monte
  Carlo assignments, used for the multi-task suite (10^5 assignments; scenarios from the same
  source episode share a sign); :func:`sign_flip_exact` enumerates all assignments.
- :func:`mcnemar_exact`: the exact McNemar test for paired binary outcomes (single-task
  environments), a two-sided binomial test on the discordant pairs.
- :func:`wilson_interval` / :func:`success_summary`: a success rate with its N and 95 % Wilson
  score interval (sensible at 0 / N and N / N, unlike the normal approximation).
"""

from __future__ import annotations

import itertools
from collections.abc import Sequence
from dataclasses import asdict, dataclass

import numpy as np


def mean_sd(values: Sequence[float]) -> tuple[float, float]:
    """Mean and sample standard deviation (ddof = 1).

    Args:
        values: one value per seed (n >= 1).

    Returns:
        ``(mean, sd)``; sd is NaN when n = 1.
    """
    v = np.asarray(values, dtype=np.float64)
    if v.ndim != 1 or v.size == 0:
        raise ValueError(f"mean_sd expects a non-empty 1-d sequence, got shape {v.shape}")
    return float(v.mean()), float(v.std(ddof=1)) if v.size > 1 else float("nan")


Z95 = 1.959963984540054
"""Two-sided 95 % standard-normal quantile."""


def wilson_interval(successes: int, n: int, z: float = Z95) -> tuple[float, float]:
    """The Wilson score interval of a binomial rate.

    Args:
        successes: k, 0 <= k <= n.
        n: trials (n >= 1).
        z: normal quantile (95 % by default).

    Returns:
        (low, high) in [0, 1]; e.g. 0 / 18 -> (0, 0.176): no successes in 18 only bounds the
        rate below ~18 %.
    """
    if n < 1 or not 0 <= successes <= n:
        raise ValueError(f"a rate needs 0 <= successes <= n and n >= 1, got {successes} / {n}")
    p = successes / n
    den = 1 + z * z / n
    centre = (p + z * z / (2 * n)) / den
    half = z * np.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / den
    return float(max(0.0, centre - half)), float(min(1.0, centre + half))


def success_summary(outcomes: Sequence[bool]) -> dict:
    """``{"rate", "k", "n", "ci95": [low, high]}`` of binary outcomes (Wilson interval)."""
    y = [bool(v) for v in outcomes]
    if not y:
        raise ValueError("a success rate needs at least one scenario")
    k = int(sum(y))
    return {"rate": k / len(y), "k": k, "n": len(y), "ci95": list(wilson_interval(k, len(y)))}


def format_rate(summary: dict, digits: int = 1) -> str:
    """``"33.3 % (6 / 18; 95 % CI 16.3-56.3)"`` from a :func:`success_summary` dict."""
    lo, hi = summary["ci95"]
    return (
        f"{100 * summary['rate']:.{digits}f} % ({summary['k']} / {summary['n']}; "
        f"95 % CI {100 * lo:.{digits}f}-{100 * hi:.{digits}f})"
    )


@dataclass
class SignFlipResult:
    """Outcome of a clustered paired sign-flip test."""

    mean_diff: float
    """Observed mean of the per-scenario differences (a − b)."""
    p_value: float
    """Two-sided p: (count + 1) / (n_mc + 1) for Monte Carlo, count / 2^G when exact."""
    p_resolution: float
    """Smallest p the test can report: 1 / (n_mc + 1), or 1 / 2^(G-1) when exact."""
    n_mc: int | None
    """Monte Carlo assignments (None when exact)."""
    n_scenarios: int
    n_clusters: int
    """G, the number of independent signs."""
    exact: bool

    def to_dict(self) -> dict:
        return asdict(self)


def _cluster_sums(diff: np.ndarray, clusters: np.ndarray | None) -> np.ndarray:
    d = np.asarray(diff, dtype=np.float64)
    if d.ndim != 1 or d.size == 0:
        raise ValueError(f"diff must be a non-empty 1-d array of paired differences, got {d.shape}")
    if clusters is None:
        return d
    c = np.asarray(clusters)
    if c.shape != d.shape:
        raise ValueError(f"clusters must have the shape of diff {d.shape}, got {c.shape}")
    _, inv = np.unique(c, return_inverse=True)
    return np.bincount(inv.ravel(), weights=d)


def _tol(s: np.ndarray) -> float:
    # Assignments whose statistic equals the observed one up to rounding count as extreme.
    return 1e-9 * max(1.0, float(np.abs(s).sum()))


def sign_flip_test(
    diff: np.ndarray,
    clusters: np.ndarray | None = None,
    *,
    n_mc: int = 100_000,
    seed: int = 0,
    chunk: int = 10_000,
) -> SignFlipResult:
    """Episode-clustered paired sign-flip test of H0: the paired differences are symmetric
    about 0 (exchangeable signs), two-sided.

    Under H0 every cluster's differences share one random sign; the statistic is
    |Σ_g ε_g s_g| with s_g the sum of cluster g's differences (equivalent to |mean diff|, the
    number of scenarios being fixed). The observed assignment is counted once, giving
    p = (count + 1) / (n_mc + 1) >= 1 / (n_mc + 1), the resolution limit.

    Args:
        diff: (N,) paired per-scenario differences, e.g. success_a − success_b in {−1, 0, 1}.
        clusters: (N,) source-episode id of each scenario (None: each scenario its own cluster).
        n_mc: Monte Carlo sign assignments.
        seed: seed of the ``numpy.random.Generator`` drawing the signs.
        chunk: assignments drawn at a time (memory only).

    Returns:
        :class:`SignFlipResult`.
    """
    d = np.asarray(diff, dtype=np.float64)
    s = _cluster_sums(d, clusters)
    if n_mc < 1:
        raise ValueError(f"n_mc must be >= 1, got {n_mc}")
    obs = abs(s.sum())
    rng = np.random.default_rng(seed)
    count, done = 0, 0
    tol = _tol(s)
    while done < n_mc:
        m = min(chunk, n_mc - done)
        signs = rng.integers(0, 2, size=(m, s.size), dtype=np.int8) * 2 - 1
        count += int((np.abs(signs @ s) >= obs - tol).sum())
        done += m
    return SignFlipResult(
        mean_diff=float(d.mean()),
        p_value=(count + 1) / (n_mc + 1),
        p_resolution=1.0 / (n_mc + 1),
        n_mc=n_mc,
        n_scenarios=int(d.size),
        n_clusters=int(s.size),
        exact=False,
    )


def sign_flip_exact(diff: np.ndarray, clusters: np.ndarray | None = None) -> SignFlipResult:
    """The same test by enumerating all 2^G sign assignments (small G only, G <= 20).

    Args:
        diff: (N,) paired differences.
        clusters: (N,) cluster ids or None.

    Returns:
        :class:`SignFlipResult` with p = (#assignments at least as extreme) / 2^G.
    """
    d = np.asarray(diff, dtype=np.float64)
    s = _cluster_sums(d, clusters)
    if s.size > 20:
        raise ValueError(f"exact enumeration is for G <= 20 clusters, got {s.size}")
    signs = np.array(list(itertools.product((-1.0, 1.0), repeat=s.size)))
    count = int((np.abs(signs @ s) >= abs(s.sum()) - _tol(s)).sum())
    return SignFlipResult(
        mean_diff=float(d.mean()),
        p_value=count / 2**s.size,
        p_resolution=2.0 / 2**s.size,
        n_mc=None,
        n_scenarios=int(d.size),
        n_clusters=int(s.size),
        exact=True,
    )


@dataclass
class McNemarResult:
    """Outcome of an exact McNemar test."""

    n: int
    """Paired scenarios."""
    a_only: int
    """Discordant pairs where only a succeeded."""
    b_only: int
    """Discordant pairs where only b succeeded."""
    p_value: float
    """Two-sided exact binomial p on the discordant pairs (1.0 when there are none)."""

    def to_dict(self) -> dict:
        return asdict(self)


def mcnemar_exact(a: np.ndarray, b: np.ndarray) -> McNemarResult:
    """Exact McNemar test for paired binary outcomes.

    Under H0 each discordant pair is equally likely to favour a or b, so
    ``a_only ~ Binomial(a_only + b_only, 1/2)``; the p-value is the two-sided exact binomial
    test of :func:`scipy.stats.binomtest`.

    Args:
        a: (N,) bool/0-1 outcomes of method a on each scenario.
        b: (N,) outcomes of method b on the same scenarios.

    Returns:
        :class:`McNemarResult`.
    """
    from scipy.stats import binomtest

    a, b = np.asarray(a), np.asarray(b)
    if a.shape != b.shape or a.ndim != 1:
        raise ValueError(f"a and b must be paired 1-d outcome arrays, got {a.shape} and {b.shape}")
    for name, x in (("a", a), ("b", b)):
        if not np.isin(x, (0, 1)).all():
            raise ValueError(f"{name} must hold binary outcomes (0/1 or bool)")
    a, b = a.astype(bool), b.astype(bool)
    n10, n01 = int((a & ~b).sum()), int((~a & b).sum())
    p = 1.0 if n10 + n01 == 0 else float(binomtest(n10, n10 + n01, 0.5).pvalue)
    return McNemarResult(n=int(a.size), a_only=n10, b_only=n01, p_value=p)


def compare_control(a: dict, b: dict, n_mc: int = 100_000, seed: int = 0) -> dict:
    """Paired comparison of two `control.json` results on the same scenarios.

    Scenarios are matched by id and must agree on source episode, configuration and family
    (i.e. both runs drew them from the same corpus with the same scenario seed). Reports, per
    family and over all scenarios, each run's success, the mean paired difference (a - b), the
    episode-clustered sign-flip p-value and the exact McNemar p-value; each success rate also
    as k / N with its 95 % Wilson interval (``rate_a``, ``rate_b``).
    """
    sa = {s["id"]: s for s in a["scenarios"]}
    sb = {s["id"]: s for s in b["scenarios"]}
    if sa.keys() != sb.keys():
        raise ValueError(
            f"the two runs evaluated different scenario sets ({len(sa)} vs {len(sb)} ids); "
            "use the same corpus, scenarios.seed and scenarios.per_family"
        )
    for i, x in sa.items():
        y = sb[i]
        if (x["episode"], x["config"], x["family"], x["start_row"]) != (
            y["episode"],
            y["config"],
            y["family"],
            y["start_row"],
        ):
            raise ValueError(f"scenario {i} differs between the runs: {x} vs {y}")
    ids = sorted(sa)
    fam = np.array([sa[i]["family"] for i in ids])
    ep = np.array([sa[i]["episode"] for i in ids])
    ya = np.array([sa[i]["success"] for i in ids], dtype=float)
    yb = np.array([sb[i]["success"] for i in ids], dtype=float)
    groups = {"all": np.ones(len(ids), bool)} | {f: fam == f for f in sorted(set(fam))}
    out = {}
    for name, m in groups.items():
        sf = sign_flip_test(ya[m] - yb[m], ep[m], n_mc=n_mc, seed=seed)
        mc = mcnemar_exact(ya[m].astype(bool), yb[m].astype(bool))
        out[name] = {
            "success_a": float(ya[m].mean()),
            "success_b": float(yb[m].mean()),
            "rate_a": success_summary(ya[m].astype(bool)),
            "rate_b": success_summary(yb[m].astype(bool)),
            "n": int(m.sum()),
            "sign_flip": sf.to_dict(),
            "mcnemar": mc.to_dict(),
        }
    return out


def compare_control_pooled(
    pairs: Sequence[tuple[dict, dict]], n_mc: int = 100_000, seed: int = 0
) -> dict:
    """The paper's pooled test: arm a vs arm b over the scenarios of several training seeds.

    Each element of ``pairs`` is (a's control.json, b's control.json) of one training seed,
    both on the same scenario set (the scenarios of one corpus: the same for every seed). The
    per-scenario differences of all seeds are pooled and tested with the episode-clustered
    sign-flip test, a cluster being a source episode with all its scenarios of every seed (so
    seeds do not count as independent evidence about one episode); McNemar stays per seed
    (``compare_control``).

    Returns:
        {"seeds": number of pairs, "n": scenarios x seeds, "success_a", "success_b" (pooled
        means), "mean_diff", "sign_flip": SignFlipResult dict, "mcnemar_per_seed": the exact
        McNemar result of each pair over all its scenarios}.

    Raises:
        ValueError: a pair's scenario sets differ, or the seeds' scenario sets differ.
    """
    if not pairs:
        raise ValueError("no (a, b) pairs to pool")
    clusters, ya, yb, ref, mcnemar = [], [], [], None, []
    for a, b in pairs:
        # Checks the pair evaluated the same scenarios (raises otherwise); its McNemar is kept.
        mcnemar.append(compare_control(a, b, n_mc=1)["all"]["mcnemar"])
        sa = {s["id"]: s for s in a["scenarios"]}
        sb = {s["id"]: s for s in b["scenarios"]}
        key = sorted((i, s["episode"], s["start_row"]) for i, s in sa.items())
        if ref is None:
            ref = key
        elif key != ref:
            raise ValueError("the seeds were evaluated on different scenario sets")
        for i in sorted(sa):
            ya.append(float(sa[i]["success"]))
            yb.append(float(sb[i]["success"]))
            clusters.append(sa[i]["episode"])
    ya_, yb_ = np.asarray(ya), np.asarray(yb)
    sf = sign_flip_test(ya_ - yb_, np.asarray(clusters), n_mc=n_mc, seed=seed)
    return {
        "seeds": len(pairs),
        "n": int(ya_.size),
        "success_a": float(ya_.mean()),
        "success_b": float(yb_.mean()),
        "mean_diff": float((ya_ - yb_).mean()),
        "sign_flip": sf.to_dict(),
        "mcnemar_per_seed": mcnemar,
    }
