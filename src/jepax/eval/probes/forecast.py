"""Fresh-predictor forecast probe: relative rollout drift of a frozen representation.

Appendix C, "Fresh-predictor probe". The latents are standardised per dimension with the
statistics of the fit episodes. A new action-conditioned predictor sees the H = 3 most recent
latents z_{t-2..t} and the aligned action chunks a_{t-2..t} (``action[i]`` leads from row i to
row i + 1, so a_t is the chunk that produces z_{t+1}) and predicts z_{t+1}, either directly or
as a residual update of z_t. It is fitted by one-step regression on fit episodes, then rolled
out autoregressively for `horizon` steps from every admissible start of the evaluation episodes,
feeding back its own predictions together with the recorded actions. Per horizon,

    drift(h) = E‖ẑ_{t+h} − z_{t+h}‖₂ / E‖z_t − z_{t+h}‖₂,

the expectation over start points, all in **standardised units** (fit-episode mean and SD per
dimension). ``drift_mean`` is the mean over h of these ratios; ``raw_mean`` and ``copy_mean``
average the numerator and the denominator over h (so ``drift_mean`` ≠ raw/copy in general).

Start points. A start t needs H − 1 earlier rows and `horizon` later rows of its own episode:
``H - 1 <= pos(t) <= len - 1 - horizon``. Evaluation episodes shorter than H + horizon rows
therefore contribute nothing (their number is reported); set ``probe.horizon`` lower for corpora
of short episodes. Training pairs need H − 1 earlier rows and one later row (any fit episode of
at least H + 1 rows contributes).
"""

from __future__ import annotations

import numpy as np
import torch
from einops import rearrange
from torch import nn

from jepax.eval.probes.config import ResolvedFit
from jepax.eval.probes.latents import episode_positions
from jepax.eval.probes.mlp import MLP, train_probe
from jepax.stats import mean_sd

STD_FLOOR = 1e-6
"""Dimensions whose fit-episode SD is below this are divided by 1 instead (constant dims)."""


def fit_standardizer(x: np.ndarray, fit_mask: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per-dimension mean and SD over the fit rows.

    Args:
        x: (N, D) values.
        fit_mask: (N,) bool, the rows whose statistics are used.

    Returns:
        ``(mean, sd)``, float64 (D,) each; SDs below :data:`STD_FLOOR` are replaced by 1.
    """
    xf = x[fit_mask].astype(np.float64)
    mean = xf.mean(0)
    sd = xf.std(0)
    sd[sd < STD_FLOOR] = 1.0
    return mean, sd


def start_rows(
    episode: np.ndarray, mask: np.ndarray, history: int, horizon: int
) -> tuple[np.ndarray, dict]:
    """Rows t with `history` − 1 rows before and `horizon` rows after them in their episode.

    Args:
        episode: (N,) contiguous episode ids.
        mask: (N,) bool, the rows (episodes) eligible as starts.
        history: H.
        horizon: future rows required.

    Returns:
        ``(rows, info)``: int64 (S,) start rows; info counts the episodes used and those too
        short (fewer than H + horizon rows).
    """
    pos, length = episode_positions(episode)
    ok = mask & (pos >= history - 1) & (pos <= length - 1 - horizon)
    eps = np.unique(episode[mask])
    used = np.unique(episode[ok])
    info = {
        "episodes_used": int(len(used)),
        "episodes_too_short": int(len(eps) - len(used)),
        "starts": int(ok.sum()),
    }
    return np.flatnonzero(ok), info


class ForecastProbe(nn.Module):
    """The probe predictor: (z_{t-H+1..t}, a_{t-H+1..t}) -> z_{t+1}, in standardised units.

    Args:
        dim: D.
        action_dim: A.
        fit: width, depth, history H and head (``residual``: z_t + MLP(x); ``direct``: MLP(x)).
        generator: initialisation.
    """

    def __init__(
        self, dim: int, action_dim: int, fit: ResolvedFit, generator: torch.Generator
    ) -> None:
        super().__init__()
        self.history, self.residual = fit.history, fit.head == "residual"
        self.mlp = MLP(fit.history * (dim + action_dim), dim, fit.width, fit.depth, generator)

    def forward(self, z_hist: torch.Tensor, a_hist: torch.Tensor) -> torch.Tensor:
        """Predict the next latent.

        Args:
            z_hist: (B, H, D) latents, oldest first.
            a_hist: (B, H, A) the action chunk applied at each of those rows.

        Returns:
            (B, D) the predicted next latent.
        """
        assert z_hist.shape[1] == self.history == a_hist.shape[1], (z_hist.shape, a_hist.shape)
        x = torch.cat(
            [rearrange(z_hist, "b h d -> b (h d)"), rearrange(a_hist, "b h a -> b (h a)")], 1
        )
        out = self.mlp(x)
        return z_hist[:, -1] + out if self.residual else out


@torch.no_grad()
def rollout(
    predict,
    z: torch.Tensor,
    action: torch.Tensor,
    starts: torch.Tensor,
    history: int,
    horizon: int,
    eval_batch: int = 4096,
) -> torch.Tensor:
    """Autoregressive rollout from recorded histories under the recorded actions.

    To predict z_{t+h} the predictor sees the H latents before it, true ones up to z_t and
    its own predictions after, with the recorded chunks a_{t+h-H..t+h-1}.

    Args:
        predict: callable (B, H, D), (B, H, A) -> (B, D).
        z: (N, D) latents.
        action: (N, A) action chunks.
        starts: (S,) long start rows t (admissible, see :func:`start_rows`).
        history: H.
        horizon: rollout length.
        eval_batch: starts per forward pass.

    Returns:
        (S, horizon, D) predictions ẑ_{t+1..t+horizon}.
    """
    offs = torch.arange(-history + 1, 1)
    outs = []
    for chunk in starts.split(eval_batch):
        buf = z[chunk[:, None] + offs]  # (B, H, D)
        preds = []
        for h in range(1, horizon + 1):
            a_hist = action[chunk[:, None] + offs + (h - 1)]  # (B, H, A): a_{t+h-H..t+h-1}
            nxt = predict(buf, a_hist)
            preds.append(nxt)
            buf = torch.cat([buf[:, 1:], nxt[:, None]], 1)
        outs.append(torch.stack(preds, 1))
    return torch.cat(outs, 0)


def error_norms(pred: np.ndarray, true: np.ndarray, z0: np.ndarray) -> tuple[np.ndarray, ...]:
    """Per-start, per-horizon errors of the predictor and of the copy baseline.

    Args:
        pred: (S, T, D) predictions ẑ_{t+h}, h = 1..T.
        true: (S, T, D) targets z_{t+h}.
        z0: (S, D) the latest observed latents z_t.

    Returns:
        ``(raw, copy)``, float64 (S, T): ‖ẑ_{t+h} − z_{t+h}‖₂ and ‖z_t − z_{t+h}‖₂.
    """
    if pred.shape != true.shape or pred.ndim != 3 or z0.shape != (pred.shape[0], pred.shape[2]):
        raise ValueError(
            f"expected pred, true (S, T, D) and z0 (S, D); got {pred.shape}, "
            f"{true.shape}, {z0.shape}"
        )
    true = true.astype(np.float64)
    raw = np.linalg.norm(pred.astype(np.float64) - true, axis=-1)
    copy = np.linalg.norm(z0[:, None].astype(np.float64) - true, axis=-1)
    return raw, copy


def drift_from_norms(raw: np.ndarray, copy: np.ndarray) -> dict:
    """Relative drift against the constant-latent (copy) baseline, per horizon.

    Args:
        raw: (S, T) predictor errors ‖ẑ_{t+h} − z_{t+h}‖ (see :func:`error_norms`).
        copy: (S, T) copy-baseline errors ‖z_t − z_{t+h}‖.

    Returns:
        ``drift_per_h`` (T: E raw / E copy), ``raw_per_h``, ``copy_per_h`` (T: the means over
        starts), ``drift_mean`` (mean of the per-h ratios), ``raw_mean``, ``copy_mean``
        (means over h).

    Raises:
        ValueError: the copy baseline is exactly 0 at some horizon.
    """
    raw_h, copy_h = raw.mean(0), copy.mean(0)
    if (copy_h == 0).any():
        raise ValueError(
            f"the copy baseline has zero error at horizons "
            f"{(np.flatnonzero(copy_h == 0) + 1).tolist()}: the latents do not move"
        )
    drift = raw_h / copy_h
    return {
        "drift_mean": float(drift.mean()),
        "drift_per_h": drift.tolist(),
        "raw_mean": float(raw_h.mean()),
        "copy_mean": float(copy_h.mean()),
        "raw_per_h": raw_h.tolist(),
        "copy_per_h": copy_h.tolist(),
    }


def drift_metrics(pred: np.ndarray, true: np.ndarray, z0: np.ndarray) -> dict:
    """:func:`drift_from_norms` of :func:`error_norms` (arrays (S, T, D), (S, T, D), (S, D))."""
    return drift_from_norms(*error_norms(pred, true, z0))


def forecast_probe(
    z: np.ndarray,
    action: np.ndarray,
    episode: np.ndarray,
    split: np.ndarray,
    fit: ResolvedFit,
    *,
    progress: bool = False,
    label: str = "forecast",
) -> dict:
    """Fit a fresh predictor per seed on fit episodes and measure its drift on eval episodes.

    Args:
        z: (N, D) latents.
        action: (N, A) action chunks, ``action[i]`` from row i to row i + 1.
        episode: (N,) contiguous episode ids.
        split: (N,) 0 = fit, 1 = evaluate (episode-level).
        fit: the resolved probe protocol.
        progress: print training progress.
        label: prefix of progress lines.

    Returns:
        ``drift_mean``, ``drift_sd`` (sample SD over seeds, None for one seed), ``drift_per_h``,
        ``raw_mean``, ``copy_mean`` (means over seeds), ``per_seed`` (each seed's metrics and
        final training loss) and ``data`` (standardisation, start-point counts).

    Raises:
        ValueError: no training pairs or no evaluation start points.
    """
    H, T = fit.history, fit.horizon
    fit_mask, eval_mask = split == 0, split == 1
    mean, sd = fit_standardizer(z, fit_mask)
    zs = torch.from_numpy(((z - mean) / sd).astype(np.float32))
    act = torch.from_numpy(np.ascontiguousarray(action, dtype=np.float32))
    train_rows, train_info = start_rows(episode, fit_mask, H, 1)
    eval_rows, eval_info = start_rows(episode, eval_mask, H, T)
    if not len(train_rows):
        raise ValueError(
            f"no training pairs: every fit episode is shorter than H + 1 = {H + 1} rows"
        )
    if not len(eval_rows):
        _, length = episode_positions(episode)
        raise ValueError(
            f"no evaluation start points: every evaluation episode is shorter than history + "
            f"horizon = {H + T} rows (longest: {int(length[eval_mask].max())}); "
            "lower probe.horizon"
        )
    train_t = torch.from_numpy(train_rows)
    eval_t = torch.from_numpy(eval_rows)
    offs = torch.arange(-H + 1, 1)
    ahead = torch.arange(1, T + 1)

    per_seed = []
    for seed in fit.seeds:
        g = torch.Generator().manual_seed(seed)
        model = ForecastProbe(z.shape[1], action.shape[1], fit, g)

        def loss_fn(idx: torch.Tensor, model=model) -> torch.Tensor:
            t = train_t[idx]
            rows = t[:, None] + offs  # (B, H)
            pred = model(zs[rows], act[rows])
            return (pred - zs[t + 1]).pow(2).mean()

        tr = train_probe(
            model, loss_fn, len(train_t), fit, g, progress=progress, label=f"{label} seed {seed}"
        )
        norms = []  # evaluated in chunks: memory O(S T), not O(S T D)
        for chunk in eval_t.split(fit.eval_batch):
            pred = rollout(model, zs, act, chunk, H, T, fit.eval_batch).numpy()
            norms.append(error_norms(pred, zs[chunk[:, None] + ahead].numpy(), zs[chunk].numpy()))
        m = drift_from_norms(*(np.concatenate(x) for x in zip(*norms, strict=True)))
        per_seed.append({"seed": seed, **m, **tr})

    d_mean, d_sd = mean_sd([r["drift_mean"] for r in per_seed])
    return {
        "drift_mean": d_mean,
        "drift_sd": None if np.isnan(d_sd) else d_sd,
        "drift_per_h": np.mean([r["drift_per_h"] for r in per_seed], 0).tolist(),
        "raw_mean": float(np.mean([r["raw_mean"] for r in per_seed])),
        "copy_mean": float(np.mean([r["copy_mean"] for r in per_seed])),
        "per_seed": per_seed,
        "data": {
            "units": "standardised per dimension with fit-episode mean and SD",
            "dim": int(z.shape[1]),
            "action_dim": int(action.shape[1]),
            "train_pairs": int(len(train_rows)),
            "train_episodes": train_info["episodes_used"],
            "eval_starts": eval_info["starts"],
            "eval_episodes_used": eval_info["episodes_used"],
            "eval_episodes_too_short": eval_info["episodes_too_short"],
        },
    }
