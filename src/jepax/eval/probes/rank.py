"""Rank-controlled forecastability (Appendix C, "Rank-controlled forecastability", Table 8).

Effective rank is the participation ratio of the covariance eigenspectrum,
PR = (Σ λ)² / Σ λ². The principal basis is fitted on the fit episodes only (centred, raw
latent units: the representation as the encoder emits it) and applied to every row; for each k
the identical forecast probe (:func:`jepax.eval.probes.forecast.forecast_probe`, which standardises
its inputs per dimension as always) is refitted on the k leading components. Each row reports
the projection's measured effective rank (PR of the projected fit rows, i.e. of the k leading
eigenvalues), the fraction of fit-row variance it retains, and the probe's drift.
"""

from __future__ import annotations

import numpy as np

from jepax.eval.probes.config import ResolvedFit
from jepax.eval.probes.forecast import forecast_probe


def participation_ratio(eigvals: np.ndarray) -> float:
    """(Σ λ)² / Σ λ² of non-negative eigenvalues (tiny negative round-off is clipped to 0)."""
    lam = np.clip(np.asarray(eigvals, dtype=np.float64), 0.0, None)
    den = (lam**2).sum()
    if den == 0:
        raise ValueError("participation ratio of an all-zero spectrum is undefined")
    return float(lam.sum() ** 2 / den)


def pca(x: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Principal axes of the rows of ``x``.

    Args:
        x: (M, D) rows (M >= 2).

    Returns:
        ``(mean, eigvals, basis)``: mean (D,), eigenvalues (D,) of the sample covariance in
        descending order, and basis (D, D) whose columns are the matching unit eigenvectors.
    """
    x = np.asarray(x, dtype=np.float64)
    if x.ndim != 2 or x.shape[0] < 2:
        raise ValueError(f"pca needs (M >= 2, D) rows, got {x.shape}")
    mean = x.mean(0)
    cov = np.cov(x - mean, rowvar=False).reshape(x.shape[1], x.shape[1])
    lam, vec = np.linalg.eigh(cov)
    order = np.argsort(lam)[::-1]
    return mean, np.clip(lam[order], 0.0, None), vec[:, order]


def effective_rank(x: np.ndarray) -> float:
    """Participation ratio of the covariance eigenspectrum of the rows of ``x`` (M, D)."""
    return participation_ratio(pca(x)[1])


def rank_probe(
    z: np.ndarray,
    action: np.ndarray,
    episode: np.ndarray,
    split: np.ndarray,
    fit: ResolvedFit,
    ks: list[int],
    *,
    native: bool = True,
    progress: bool = False,
) -> dict:
    """Table 8: effective rank, retained variance and drift, native and per projection width.

    Args:
        z: (N, D) latents.
        action: (N, A) action chunks.
        episode: (N,) contiguous episode ids.
        split: (N,) 0 = fit, 1 = evaluate.
        fit: the forecast probe protocol (identical for every row).
        ks: projection widths; k >= D is skipped with a note.
        native: also probe the unprojected latents.
        progress: print training progress.

    Returns:
        ``effective_rank`` (native), ``rows`` (one per condition: ``projection`` "native" or
        k, ``effective_rank``, ``retained_variance``, ``drift_mean``, ``drift_sd``,
        ``drift_per_h``, ``raw_mean``, ``copy_mean``, ``per_seed_drift``, ``eval_starts``,
        ``train_pairs``) and ``skipped``.
    """
    D = z.shape[1]
    mean, lam, basis = pca(z[split == 0])
    total = lam.sum()
    rows, skipped = [], []

    def row(name, k, zk, pr, retained):
        f = forecast_probe(zk, action, episode, split, fit, progress=progress, label=f"rank {name}")
        return {
            "projection": name,
            "k": k,
            "effective_rank": pr,
            "retained_variance": retained,
            "drift_mean": f["drift_mean"],
            "drift_sd": f["drift_sd"],
            "drift_per_h": f["drift_per_h"],
            "raw_mean": f["raw_mean"],
            "copy_mean": f["copy_mean"],
            "per_seed_drift": [s["drift_mean"] for s in f["per_seed"]],
            "eval_starts": f["data"]["eval_starts"],
            "train_pairs": f["data"]["train_pairs"],
        }

    native_pr = participation_ratio(lam)
    if native:
        rows.append(row("native", D, z, native_pr, 1.0))
    for k in ks:
        if k >= D:
            skipped.append({"k": int(k), "reason": f"k >= D = {D}: no projection to make"})
            continue
        if k < 1:
            raise ValueError(f"rank.ks must be positive, got {k}")
        zk = ((z.astype(np.float64) - mean) @ basis[:, :k]).astype(np.float32)
        rows.append(
            row(f"k={k}", int(k), zk, participation_ratio(lam[:k]), float(lam[:k].sum() / total))
        )
    return {"effective_rank": native_pr, "dim": int(D), "rows": rows, "skipped": skipped}
