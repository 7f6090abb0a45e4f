"""Training curves of a run: the convergence verdict and ``loss_curve.png``.

A comparison of arms is only about trained models if every run has stopped improving. The
verdict is computed from the run's own validation curve (``metrics.jsonl`` rows with
``split == "val"``; see ``jepax.train.Validation``) by one stated rule:

    S(t)        = mean of the validation prediction loss over the points with step in (t - w T, t]
    improvement = (S(T - f T) - S(T)) / S(T - f T)      the tail's gain relative to the loss
    share       = (S(T - f T) - S(T)) / (V_1 - S(T))    the tail's part of all the run learned
    converged  <=>  improvement < tol                                 (measure = "level")

with T the run's last step, V_1 the first validation value, f = ``window`` (20 %), w =
``smooth`` (10 %), tol = share_tol = 2 %. ``measure="share"`` (share < share_tol) or
``"either"`` (one of the two) are available; both numbers are always recorded, so a reader can
apply another threshold.

What a loss test can and cannot tell. Under a cosine schedule the learning rate anneals over
the tail, and annealing lowers the loss of *any* run by several per cent there (Two-Room, tiny,
912 steps: 6.6-9.7 % for every Visual, JEPA-x and Regress seed; 7.3 % at 228 steps), so the
level test fails a run that is still learning and a trained one alike, and passes only a curve
that is flat even through its annealing (the tabletop slice: +0.7 %, or a loss that rose). The
``share`` test was meant to separate them (Visual: 5.4 % at 228 steps, 0.9 % at 912), but it
is biased between arms: its denominator is the loss at the first validation, T/12 into the run,
where an arm that learns faster is already far lower. Measured on the twelve Two-Room runs at
912 steps: the tail's gain in loss is the same for JEPA-x and Visual (0.0023-0.0039 vs
0.0026-0.0039), their first validations are not (0.19 vs 0.46), so Visual passed the share test
(0.6-0.9 %) and JEPA-x failed it (1.4-2.5 %) for starting faster. It is therefore no longer
part of the default verdict.

The probe test (``probe_settling``). A JEPA's prediction loss is a moving target: the encoder
co-adapts with the predictor, so the loss can keep falling (measured on Two-Room: by 20-26 %
per doubling of the budget up to 1824 steps, a power law) while what a comparison of arms
compares, the fresh-predictor drift and the decoding R², no longer moves. So a run is judged
trained when those quantities hold between a shorter budget and its own, with the final
model's probe protocol on a snapshot (``<run>/eval/snapshots/step-<N>/{forecast,decode}.json``):

    settled  <=>  |drift(T) - drift(s)| / drift(s) < drift_tol  and  |R²(T) - R²(s)| < r2_tol

drift_tol 5 % and r2_tol 0.01 (the budget sweep's tolerances, in ``jepax.eval.report.runs``).
The snapshot must be the model *of a shorter budget*, which a snapshot inside a cosine schedule
is not: it lacks the annealing the final model had (Two-Room JEPA-x: drift falls by 7.7 % over
the last 20 % of every budget, averaged over 4 probe seeds, while the 912- and 1824-step runs
end at the same drift). ``train.snapshot_cooldown`` gives the snapshot its own annealing: a copy
of the run at step s trains c more steps with the learning rate falling linearly to zero (the
cooldown of a warmup-stable-decay schedule; measured on Two-Room, the branch of half the budget
and a separate cosine run of that budget agree for JEPA-x, 0.096 vs 0.0965, and not for Visual,
0.562 vs 0.621, whose drift depends on its trajectory). ``jepax demo`` and ``jepax sweep`` take
s = 0.4 T and c = 0.1 T, the model of half the budget, so the probe test is the budget sweep's
doubling test inside one run, at 10 % more training. A run with annealed snapshots is compared
at the one nearest T / 2; a run with raw ones (older runs) at the one nearest (1 - window) T.

The control test (``control_settling``). Loss and probes are training quantities; what an
arm comparison's control column compares is closed-loop success, and it can keep moving after
both have flattened. With the snapshot evaluated in closed loop like the final model, on the
same scenarios (the sweep's ``snapshot_control``), the run's control is *not settled* when
success changes by >= ``control_tol`` (10 points) with an exact McNemar p < ``control_alpha``
(0.05). Measured on Reacher (tiny, 50 scenarios; docs/results.md): in the 2736-step runs the
model of half the budget plans about as well as the final one (Visual 44 -> 42 %, 20 -> 30 %,
34 -> 40 %: the test passes), yet a run of twice the budget takes Visual to 78 %, and inside
that run the test sees it (its model of 2736 steps 48 % -> 78 %, p 0.004: it fails). It only
detects a change, and at N = 50 only a large one, so it can fail a run but never proves one
trained; a budget sweep stays the strong evidence.

The report calls a run converged when the loss or the probe test passes
(``ConvergenceConfig.probes``) and the control test, where it was run, does not fail
(``ConvergenceConfig.control``), and shows all three. The strongest evidence stays a budget
sweep (``jepax sweep steps=[N, 2N, ...]``): ``jepax report`` shows how much each arm's loss,
drift and R² change when the budget doubles, and recomputes every run's verdict from its
metrics.jsonl with its own rule (``report convergence.*``), so runs trained at different times
are judged alike.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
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
    """``level``: improvement < tol; ``share``: share < share_tol; ``either``: one of the two.
    Both numbers are always recorded. ``share`` favours an arm that starts slowly (module
    docstring), so it is not the default."""
    share_tol: float = 0.02
    """Largest share of the run's improvement since its first validation that the tail may
    still make."""
    drift_tol: float = 0.05
    """Probe test: largest relative change of the relative drift from the snapshot to the
    final model."""
    r2_tol: float = 0.01
    """Probe test: largest absolute change of the decoding R² from the snapshot to the final
    model."""
    probes: bool = True
    """Whether a run whose probes settled (the probe test) counts as converged when its loss
    test fails. Both verdicts are always recorded."""
    control_tol: float = 0.10
    """Control test: smallest change of closed-loop success (absolute, final minus snapshot)
    that fails the test, when it is also significant."""
    control_alpha: float = 0.05
    """Control test: the exact McNemar p below which a change of ``control_tol`` or more counts
    as a change, not noise of N scenarios."""
    control: bool = True
    """Whether a run whose control test fails is not converged, whatever its loss and probe
    tests say. Runs without snapshot control (no test) are judged by the other two."""

    def control_changed(self, change: float, p: float) -> bool:
        """The control test's rule: a change of success (final minus snapshot) of at least
        ``control_tol`` with p < ``control_alpha`` is a change, not noise."""
        return abs(change) >= self.control_tol - 1e-9 and p < self.control_alpha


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
    if rule.measure not in ("level", "share", "either"):
        raise ValueError(
            f"convergence.measure must be level, share or either, got {rule.measure!r}"
        )
    steps, values = val_curve(rows)
    term = CURVE_TERM.split("/")[-1]
    level = (
        f"smoothed val {term} (mean over the last {rule.smooth:.0%} of steps) improves by "
        f"< {rule.tol:.0%} over the last {rule.window:.0%} of steps"
    )
    share = (
        f"the last {rule.window:.0%} of steps make < {rule.share_tol:.0%} of the run's "
        f"improvement in smoothed val {term} since its first validation"
    )
    sentence = {"level": level, "share": share, "either": f"{level}, or {share}"}[rule.measure]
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
    flat, small = improvement < rule.tol, share < rule.share_tol
    verdict = {"level": flat, "share": small, "either": flat or small}[rule.measure]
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


R2_GROUPS = ("object_pos", "effector_pos")
"""The decoding target the probe test follows: the manipulated object's position, or the
agent's where a scene has no object (the report's R² column)."""


def check_snapshot_fractions(fractions, key: str = "train.snapshots") -> None:
    """Refuse snapshot fractions outside (0, 1) (ValueError naming ``key``)."""
    bad = [f for f in fractions if not 0 < f < 1]
    if bad:
        raise ValueError(f"{key} are fractions of the budget in (0, 1), got {bad}")


def check_snapshot_cooldown(value: float, key: str = "train.snapshot_cooldown") -> None:
    """Refuse a snapshot cooldown outside [0, 1) (ValueError naming ``key``)."""
    if not 0 <= value < 1:
        raise ValueError(f"{key} is a fraction of the budget in [0, 1), got {value}")


def _snapshot_eval_dirs(run_dir: str | Path) -> dict[int, Path]:
    """{step: <run>/eval/snapshots/step-<N>} of every snapshot eval folder."""
    root = Path(run_dir) / "eval" / "snapshots"
    out = {}
    for d in sorted(root.glob("step-*")) if root.is_dir() else []:
        try:
            out[int(d.name.split("-", 1)[1])] = d
        except ValueError:
            continue
    return out


def snapshot_evals(run_dir: str | Path) -> dict[int, Path]:
    """{step: <run>/eval/snapshots/step-<N>} for the snapshots whose forecast and decode
    probes exist."""
    return {
        step: d
        for step, d in _snapshot_eval_dirs(run_dir).items()
        if (d / "forecast.json").is_file() and (d / "decode.json").is_file()
    }


def _probe_numbers(ev: Path) -> tuple[float, float | None, str | None] | None:
    try:
        drift = float(json.loads((ev / "forecast.json").read_text())["drift_mean"])
        r2 = json.loads((ev / "decode.json").read_text())["r2"]
    except (OSError, ValueError, KeyError, TypeError):
        return None
    group = next((g for g in R2_GROUPS if g in r2), None)
    value = r2[group] if group else None  # null: undefined (a target constant on eval rows)
    return drift, (None if value is None else float(value)), group


def snapshot_training(run_dir: str | Path, step: int) -> tuple[int, int]:
    """(trained steps, cooldown steps) of the run's snapshot of ``step``: its step plus the
    annealing branch it was given (``train.snapshot_cooldown``), from
    ``<run>/snapshots/step-<N>/config.json``; (step, 0) for an un-annealed or unrecorded one."""
    path = Path(run_dir) / "snapshots" / f"step-{step:06d}" / "config.json"
    try:
        info = json.loads(path.read_text()).get("jepax", {})
        cooldown = int(info.get("cooldown_steps") or 0)
    except (OSError, ValueError, TypeError, AttributeError):
        return step, 0
    return step + cooldown, cooldown


def compared_snapshot(
    run_dir: str | Path, steps: Sequence[int], last_step: int | None, rule: ConvergenceConfig
) -> tuple[int, tuple[int, int], str | None]:
    """Which of a run's snapshots the probe and control tests compare with the final model.

    An annealed one (``train.snapshot_cooldown``: the model of a shorter budget) when the run
    has any: the one whose trained steps are nearest half the budget (the budget sweep's
    doubling); otherwise the one nearest the loss test's tail start, ``(1 - window) *
    last_step`` (the latest one when ``last_step`` is unknown).

    Returns:
        (snapshot step, (trained steps, cooldown steps), a phrase naming the comparison for an
        annealed snapshot, else None).
    """
    trained = {s: snapshot_training(run_dir, s) for s in steps}
    annealed = [s for s in steps if trained[s][1] > 0]
    if annealed and last_step:
        step = min(annealed, key=lambda s: (abs(trained[s][0] - last_step / 2), -s))
        done, cooldown = trained[step]
        which = (
            f"from the model of {done / last_step:.0%} of the budget (the run at "
            f"{step / last_step:.0%}, annealed to zero over {cooldown} more steps) to the final "
            "model"
        )
        return step, trained[step], which
    target = (1 - rule.window) * last_step if last_step else max(steps)
    step = min(steps, key=lambda s: (abs(s - target), -s))
    return step, trained[step], None


def probe_settling(
    run_dir: str | Path, last_step: int | None, rule: ConvergenceConfig | None = None
) -> dict:
    """The probe test of the module docstring for one run.

    The snapshot compared is ``compared_snapshot``'s (the model of half the budget).

    Args:
        run_dir: the run (its ``eval/{forecast,decode}.json``, ``eval/snapshots/`` and
            ``snapshots/``).
        last_step: the run's final step; None: the latest snapshot is compared.
        rule: tolerances (default ``ConvergenceConfig()``).

    Returns:
        {"settled": bool | None (None: no probed snapshot or no final probes), "snapshot_step",
        "snapshot_trained_steps", "snapshot_cooldown_steps", "drift_snapshot", "drift_final",
        "drift_change" (relative, signed), "r2_group", "r2_snapshot", "r2_final", "r2_change"
        (absolute, signed), "rule": a sentence}.
    """
    rule = rule or ConvergenceConfig()
    tolerances = (
        f"the relative drift changes by < {rule.drift_tol:.0%} and the decoding R² by "
        f"< {rule.r2_tol}"
    )
    sentence = (
        f"from the snapshot at {1 - rule.window:.0%} of the budget to the final model, {tolerances}"
    )
    out: dict = {"settled": None, "snapshot_step": None, "rule": sentence}
    snaps = snapshot_evals(run_dir)
    final = _probe_numbers(Path(run_dir) / "eval")
    if not snaps or final is None:
        return out
    step, trained, which = compared_snapshot(run_dir, snaps, last_step, rule)
    if which:
        out["rule"] = f"{which}, {tolerances}"
    snap = _probe_numbers(snaps[step])
    if snap is None or snap[2] != final[2]:
        return out
    (d0, r0, group), (d1, r1, _) = snap, final
    drift_change = (d1 - d0) / abs(d0) if d0 else float("inf")
    r2_change = None if r0 is None or r1 is None else r1 - r0
    settled = abs(drift_change) < rule.drift_tol and (
        r2_change is None or abs(r2_change) < rule.r2_tol
    )
    out.update(
        settled=bool(settled),
        snapshot_step=int(step),
        snapshot_trained_steps=int(trained[0]),
        snapshot_cooldown_steps=int(trained[1]),
        drift_snapshot=d0,
        drift_final=d1,
        drift_change=float(drift_change),
        r2_group=group,
        r2_snapshot=r0,
        r2_final=r1,
        r2_change=r2_change,
    )
    return out


def control_path(ev: Path, result: str = "control") -> Path:
    """Where a control result named ``result`` lies in an eval folder: ``<result>.json`` where
    that file exists (``control.json``, the default draw), else ``<result>/control.json`` (a
    `jepax control out=<eval>/<result>`: ``control-unsolved``), the report's two layouts."""
    flat = ev / f"{result}.json"
    return flat if result == "control" or flat.is_file() else ev / result / "control.json"


def snapshot_controls(run_dir: str | Path, result: str = "control") -> dict[int, Path]:
    """{step: control.json} of the snapshots whose closed-loop control (``result``) exists."""
    paths = {step: control_path(d, result) for step, d in _snapshot_eval_dirs(run_dir).items()}
    return {step: path for step, path in paths.items() if path.is_file()}


def same_protocol(a: dict, b: dict) -> bool:
    """Whether two control results ran one protocol: ``jepax.identity``'s comparison of their
    ``protocol`` records (what the model was and where it ran are not compared; a key only one
    of them records, from an older run, is not a difference)."""
    from jepax.identity import comparison_identity, identity_differences

    ids = {k: comparison_identity({}, None, {"control": r}) for k, r in (("a", a), ("b", b))}
    return not identity_differences(ids)


def control_settling(
    run_dir: str | Path,
    last_step: int | None,
    rule: ConvergenceConfig | None = None,
    result: str = "control",
) -> dict:
    """The control test: does closed-loop success still change from the model of half the
    budget to the final one, on the same scenarios?

        changed  <=>  |success(T) - success(s)| >= control_tol  and  McNemar p < control_alpha
        settled  <=>  not changed

    with s the snapshot ``compared_snapshot`` picks (the probe test's), both evaluated with the
    same planner and protocol on the same scenarios (``<run>/eval/snapshots/step-<N>/
    control.json`` beside ``<run>/eval/control.json``; the sweep's ``snapshot_control``). The
    loss and probe tests watch training quantities; on Reacher control kept improving after both
    had flattened (docs/results.md), which only this test or a budget sweep can show. It is a
    test of no *detectable* change: with 50 scenarios a change under ~20 points is rarely
    significant, so a pass is weak evidence and a budget sweep stays the strong one.

    Returns:
        {"settled": bool | None (None: no snapshot control, or the scenario sets differ),
        "snapshot_step", "success_snapshot", "success_final", "success_change" (signed),
        "n", "final_only", "snapshot_only" (discordant scenarios), "mcnemar_p",
        "snapshot_result" (the snapshot's control.json), "rule": a sentence}.
    """
    from jepax.stats import compare_control

    rule = rule or ConvergenceConfig()
    test = (
        f"closed-loop success changes by >= {100 * rule.control_tol:.0f} points with exact McNemar "
        f"p < {rule.control_alpha} on the same scenarios"
    )
    out: dict = {"settled": None, "snapshot_step": None, "rule": f"not settled when {test}"}
    snaps = snapshot_controls(run_dir, result)
    final_path = control_path(Path(run_dir) / "eval", result)
    if not snaps or not final_path.is_file():
        return out
    step, _, which = compared_snapshot(run_dir, list(snaps), last_step, rule)
    if which:
        out["rule"] = f"{which}, not settled when {test}"
    try:
        final = json.loads(final_path.read_text())
        snap = json.loads(snaps[step].read_text())
        if not same_protocol(final, snap):
            return out  # another planner, draw or success reading: not the same test
        # n_mc=1: compare_control checks the scenarios match; the test is its McNemar
        overall = compare_control(final, snap, n_mc=1)["all"]
    except (OSError, ValueError, KeyError, TypeError, AttributeError):
        return out  # unreadable, or another scenario set: no verdict
    change = overall["success_a"] - overall["success_b"]
    p = overall["mcnemar"]["p_value"]
    out.update(
        settled=not rule.control_changed(change, p),
        snapshot_step=int(step),
        success_snapshot=overall["success_b"],
        success_final=overall["success_a"],
        success_change=float(change),
        n=overall["n"],
        final_only=overall["mcnemar"]["a_only"],
        snapshot_only=overall["mcnemar"]["b_only"],
        mcnemar_p=float(p),
        snapshot_result=str(snaps[step]),
    )
    return out


def run_verdict(
    loss: dict,
    probes: dict,
    rule: ConvergenceConfig | None = None,
    control: dict | None = None,
) -> bool | None:
    """A run's converged verdict from its loss test (``convergence``), its probe test
    (``probe_settling``) and its control test (``control_settling``): the loss or the probe
    test passing (the probe test only when ``rule.probes``), and, when ``rule.control``, the
    control test not failing. None when neither the loss nor the probe test could judge."""
    rule = rule or ConvergenceConfig()
    verdicts = [loss.get("converged")] + ([probes.get("settled")] if rule.probes else [])
    known = [v for v in verdicts if v is not None]
    if not known:
        return None
    return any(known) and not (rule.control and (control or {}).get("settled") is False)


def judge_run(
    run_dir: str | Path,
    rows: list[dict],
    steps: int | None,
    rule: ConvergenceConfig | None = None,
    result: str = "control",
) -> dict:
    """All three tests of a finished run and its verdict.

    Args:
        run_dir: the run directory.
        rows: its metrics rows (``read_metrics``).
        steps: its trained steps (``meta.json``'s ``training.steps``), used where the
            validation curve gives no last step.
        rule: the rule (default ``ConvergenceConfig()``).
        result: which control result the control test compares (``control_path``).

    Returns:
        {"loss": ``convergence``, "probes": ``probe_settling``, "control":
        ``control_settling``, "converged": ``run_verdict`` of the three}.
    """
    loss = convergence(rows, rule)
    last = loss.get("last_step") or steps
    probes = probe_settling(run_dir, last, rule)
    control = control_settling(run_dir, last, rule, result)
    return {
        "loss": loss,
        "probes": probes,
        "control": control,
        "converged": run_verdict(loss, probes, rule, control),
    }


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
