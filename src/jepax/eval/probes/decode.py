"""Decoding probe: R^2 of physical variables predicted from one frozen latent.

Appendix C, "Manipulated-object decoding probe": an MLP (3 linear layers, width 512, GELU) maps
one latent frame z_i to the target row y_i; AdamW lr 1e-3, wd 1e-5, 6000 steps at batch 1024,
fitted on the fit episodes and evaluated on the held-out ones. Per target group g,

    R²_g = 1 − Σ_{i,c∈g} (ŷ_ic − y_ic)² / Σ_{i,c∈g} (y_ic − ȳ_c)²,

over all held-out frames i and all columns c of the group, with ȳ_c the held-out mean.

Units. Inputs and targets are standardised per column with fit-episode statistics for fitting
(it conditions the regression); predictions are mapped back before R² is computed, so R² is in
the units stored in the file's ``target``. Per column that choice does not matter, but a group
pools its columns, weighting each by its held-out variance in those units: the paper pools
normalised positions and a raw rotation matrix, which is what a latents file should store.
Per-column R² is reported too.
"""

from __future__ import annotations

import numpy as np
import torch

from jepax.eval.probes.config import ResolvedFit
from jepax.eval.probes.forecast import fit_standardizer
from jepax.eval.probes.mlp import MLP, train_probe
from jepax.stats import mean_sd


def r2_groups(pred: np.ndarray, true: np.ndarray, groups: dict[str, list[int]]) -> dict:
    """Pooled R² per group, SST about the mean of ``true``.

    Args:
        pred: (M, K) predictions on held-out frames.
        true: (M, K) targets.
        groups: group name -> columns.

    Returns:
        group -> R² (at most 1; NaN if the group's targets are constant).
    """
    if pred.shape != true.shape or pred.ndim != 2:
        raise ValueError(f"expected pred and true (M, K), got {pred.shape} and {true.shape}")
    p, t = pred.astype(np.float64), true.astype(np.float64)
    out = {}
    for name, cols in groups.items():
        sse = ((p[:, cols] - t[:, cols]) ** 2).sum()
        sst = ((t[:, cols] - t[:, cols].mean(0)) ** 2).sum()
        out[name] = float(1.0 - sse / sst) if sst > 0 else float("nan")
    return out


def decode_probe(
    z: np.ndarray,
    target: np.ndarray,
    groups: dict[str, list[int]],
    split: np.ndarray,
    fit: ResolvedFit,
    *,
    progress: bool = False,
) -> dict:
    """Fit the decoder per seed on fit rows and report held-out R² per group.

    Args:
        z: (N, D) latents.
        target: (N, K) targets.
        groups: group name -> target columns.
        split: (N,) 0 = fit, 1 = evaluate.
        fit: resolved decode protocol (steps, batch, lr, ...; seeds).
        progress: print training progress.

    Returns:
        ``r2`` (group -> mean over seeds), ``r2_sd`` (group -> sample SD or None),
        ``r2_per_column``, ``per_seed`` and ``data``.
    """
    fit_mask, eval_mask = split == 0, split == 1
    zm, zsd = fit_standardizer(z, fit_mask)
    ym, ysd = fit_standardizer(target, fit_mask)
    x = torch.from_numpy(((z - zm) / zsd).astype(np.float32))
    y = torch.from_numpy(((target - ym) / ysd).astype(np.float32))
    fit_rows = torch.from_numpy(np.flatnonzero(fit_mask))
    eval_rows = np.flatnonzero(eval_mask)
    true = target[eval_rows]
    per_seed = []
    for seed in fit.seeds:
        g = torch.Generator().manual_seed(seed)
        model = MLP(z.shape[1], target.shape[1], fit.width, fit.depth, g)

        def loss_fn(idx: torch.Tensor, model=model) -> torch.Tensor:
            r = fit_rows[idx]
            return (model(x[r]) - y[r]).pow(2).mean()

        tr = train_probe(
            model, loss_fn, len(fit_rows), fit, g, progress=progress, label=f"decode seed {seed}"
        )
        with torch.no_grad():
            ev = torch.from_numpy(eval_rows)
            pred_s = torch.cat([model(x[c]) for c in ev.split(fit.eval_batch)]).numpy()
        pred = pred_s.astype(np.float64) * ysd + ym
        cols = {str(c): [c] for c in range(target.shape[1])}
        per_seed.append(
            {
                "seed": seed,
                "r2": r2_groups(pred, true, groups),
                "r2_per_column": list(r2_groups(pred, true, cols).values()),
                **tr,
            }
        )
    r2, r2_sd = {}, {}
    for name in groups:
        m, s = mean_sd([r["r2"][name] for r in per_seed])
        r2[name], r2_sd[name] = m, None if np.isnan(s) else s
    return {
        "r2": r2,
        "r2_sd": r2_sd,
        "r2_per_column": np.mean([r["r2_per_column"] for r in per_seed], 0).tolist(),
        "per_seed": per_seed,
        "data": {
            "units": "R^2 in the file's target units; fitting in fit-standardised units",
            "groups": groups,
            "dim": int(z.shape[1]),
            "target_dim": int(target.shape[1]),
            "fit_frames": int(fit_mask.sum()),
            "eval_frames": int(eval_mask.sum()),
        },
    }
