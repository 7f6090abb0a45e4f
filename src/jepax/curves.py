"""Training curves of a run: the convergence verdict and ``loss_curve.png``.

A comparison of arms is only about trained models if every run has stopped improving. The
verdict is computed from the run's own validation curve (``metrics.jsonl`` rows with
``split == "val"``; see ``jepax.train.Validation``) by one stated rule:

    S(t) = mean of the validation prediction loss over the points with step in (t - w T, t]
    improvement = (S(T - f T) - S(T)) / S(T - f T)
    converged  <=>  improvement < tol

with T the run's last step, f = ``ConvergenceConfig.window`` (the tail fraction compared),
w = ``ConvergenceConfig.smooth`` (the smoothing width) and tol ``ConvergenceConfig.tol``. A
loss that got worse over the tail also counts as converged (training no longer helps it);
``improvement`` is recorded so a reader can apply a stricter threshold.

The default is f = 20 %, tol = 2 %. It is a weak test under a cosine schedule: over the last
20 % of steps the learning rate is below 10 % of its peak, so a run still far from converged
can look flat there, while over a longer tail the annealing itself lowers the loss of any run.
The stronger evidence is the budget sweep (``jepax sweep steps=[N, 2N, ...]``): ``jepax report``
shows, beside each run's verdict, how much its arm's loss, drift and R² still change when the
budget doubles. The report recomputes every run's verdict from its metrics.jsonl with its own
rule (``report convergence.*``), so runs trained at different times are judged alike.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

CURVE_TERM = "loss/pred_o2o"
"""The term the verdict follows: the visual self-prediction loss, which every arm trains."""


@dataclass
class ConvergenceConfig:
    """The convergence rule (module docstring)."""

    window: float = 0.2
    """Tail fraction f of the run whose improvement is measured."""
    smooth: float = 0.1
    """Smoothing width w, as a fraction of the run's steps."""
    tol: float = 0.02
    """Relative improvement over the tail below which the run counts as converged."""
    min_points: int = 5
    """Fewer validation points than this give no verdict (converged = None)."""
    measure: str = "level"
    """What the tail's improvement is compared with: ``level``, the loss at the tail's start
    (improvement < tol), or ``share``, the run's whole improvement since its first validation
    point (share < share_tol). Both numbers are always recorded."""
    share_tol: float = 0.05
    """Largest share of the run's improvement the tail may still make (``measure=share``)."""


def read_metrics(run_dir: str | Path) -> list[dict]:
    """The rows of ``<run_dir>/metrics.jsonl`` ([] when the file does not exist)."""
    path = Path(run_dir) / "metrics.jsonl"
    if not path.is_file():
        return []
    return [json.loads(line) for line in path.read_text().splitlines() if line.strip()]


def val_curve(rows: list[dict], term: str = CURVE_TERM) -> tuple[np.ndarray, np.ndarray]:
    """(steps, values) of one term over the validation rows, in step order."""
    pts = sorted((r["step"], r[term]) for r in rows if r["split"] == "val" and term in r)
    if not pts:
        return np.zeros(0, np.int64), np.zeros(0)
    s, v = zip(*pts, strict=True)
    return np.asarray(s, np.int64), np.asarray(v, np.float64)


def _smoothed(steps: np.ndarray, values: np.ndarray, t: float, width: float) -> float:
    sel = (steps > t - width) & (steps <= t)
    if not sel.any():  # no point inside the window: the last point at or before t
        sel = steps == steps[steps <= t].max()
    return float(values[sel].mean())


def convergence(rows: list[dict], rule: ConvergenceConfig | None = None) -> dict:
    """The verdict of the module docstring's rule on a run's metrics rows.

    Returns:
        {"converged": bool | None, "improvement": float | None, "points": int, "last_step",
        "loss_start", "loss_end" (smoothed, at T - fT and T), "rule": a sentence}.
    """
    rule = rule or ConvergenceConfig()
    if rule.measure not in ("level", "share"):
        raise ValueError(f"convergence.measure must be level or share, got {rule.measure!r}")
    steps, values = val_curve(rows)
    term = CURVE_TERM.split("/")[-1]
    if rule.measure == "level":
        sentence = (
            f"smoothed val {term} (mean over the last {rule.smooth:.0%} of steps) improves by "
            f"< {rule.tol:.0%} over the last {rule.window:.0%} of steps"
        )
    else:
        sentence = (
            f"the last {rule.window:.0%} of steps make < {rule.share_tol:.0%} of the run's "
            f"improvement in smoothed val {term} (mean over {rule.smooth:.0%} of steps) since "
            "its first validation"
        )
    out = {
        "converged": None,
        "improvement": None,
        "share": None,
        "points": int(len(steps)),
        "rule": sentence,
    }
    if len(steps) < rule.min_points or not np.isfinite(values).all():
        return out
    total = float(steps.max())
    width = rule.smooth * total
    start, end = (
        _smoothed(steps, values, total * (1 - rule.window), width),
        _smoothed(steps, values, total, width),
    )
    improvement = (start - end) / start if start > 0 else 0.0
    first = float(values[0])
    share = (start - end) / (first - end) if first > end else 0.0
    verdict = improvement < rule.tol if rule.measure == "level" else share < rule.share_tol
    out.update(
        converged=bool(verdict),
        improvement=float(improvement),
        share=float(share),
        loss_first=first,
        last_step=int(total),
        loss_start=start,
        loss_end=end,
    )
    return out


def plot_loss_curve(rows: list[dict], path: str | Path, title: str = "") -> Path:
    """``loss_curve.png``: training (smoothed) and validation prediction loss against step,
    SIGReg on a second panel, the learning rate on a twin axis."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    path = Path(path)
    train = [r for r in rows if r["split"] == "train"]
    fig, axes = plt.subplots(1, 2, figsize=(9, 3.2))
    for ax, key, label in (
        (axes[0], CURVE_TERM, "prediction loss (o→o)"),
        (axes[1], "loss/sigreg_o", "SIGReg (visual)"),
    ):
        if train and key in train[0]:
            s = np.array([r["step"] for r in train])
            v = np.array([r[key] for r in train])
            k = max(1, len(v) // 50)
            smooth = np.convolve(v, np.ones(k) / k, mode="valid")
            ax.plot(s[k - 1 :], smooth, lw=1, color="0.6", label="train (moving mean)")
        vs, vv = val_curve(rows, key)
        if len(vs):
            ax.plot(vs, vv, "o-", ms=3, lw=1.2, color="C0", label="validation")
        ax.set_yscale("log")
        ax.set_xlabel("optimizer step")
        ax.set_title(label, fontsize=9)
        if ax.get_legend_handles_labels()[0]:
            ax.legend(fontsize=7)
    if train and "lr" in train[0]:
        twin = axes[0].twinx()
        twin.plot([r["step"] for r in train], [r["lr"] for r in train], lw=0.8, color="C3")
        twin.set_ylabel("lr", color="C3", fontsize=8)
        twin.tick_params(labelsize=7, colors="C3")
    if title:
        fig.suptitle(title, fontsize=9)
    fig.tight_layout()
    tmp = path.with_name(path.stem + ".tmp.png")
    fig.savefig(tmp, dpi=110)
    plt.close(fig)
    tmp.replace(path)
    return path
