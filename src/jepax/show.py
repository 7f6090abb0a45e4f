"""`jepax show run=<dir>` / `jepax show corpus=<dir>`: what a run or a corpus is, in a few lines.

    jepax show run=runs/demo-tworoom/runs/jepax
    jepax show corpus=runs/demo-tworoom/corpus

A run: arm, preset, seed, how far it trained (steps of the budget), the convergence verdict and
its two numbers, the corpus it was trained on, the final validation loss, and the evaluation
results present in ``eval/`` (drift, R², control success). A corpus: suite, configurations,
episodes per split, rows, image size, fingerprint, the collection plan's seed and shards.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

from jepax.curves import judge_run, read_metrics, val_curve
from jepax.data.corpus import read_manifest
from jepax.data.plan import PLAN_FILE
from jepax.envs.suites import suite_name
from jepax.errors import UsageError
from jepax.identity import corpus_fingerprint


@dataclass
class ShowConfig:
    """`jepax show run=<run dir>` or `jepax show corpus=<corpus dir>`."""

    run: str | None = None
    """A `jepax train` run directory."""
    corpus: str | None = None
    """A `jepax collect` corpus directory."""
    camera: str | None = None
    """A tabletop camera (front | workspace | side): what it sees, measured
    (`jepax.envs.tabletop.framing`): each asset's pixel footprint at the suite's sampled
    layouts and whether the finger pads stay in frame through the clean experts' episodes."""
    image_size: int = 64
    """Frame side the camera is measured at (camera= only)."""
    layouts: int = 12
    """Sampled initial layouts per configuration (camera= only)."""
    episodes: int = 1
    """Clean expert episodes per configuration for the gripper test (camera= only)."""
    configs: list[str] = field(default_factory=list)
    """Configurations measured (camera= only; empty: all of the suite)."""


def _json(path: Path) -> dict | None:
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):
        return None


def describe_run(run: str | Path) -> list[str]:
    """The lines `jepax show run=` prints."""
    from omegaconf import OmegaConf

    run = Path(run)
    if not (run / "config.yaml").is_file():
        raise FileNotFoundError(f"{run}: no config.yaml (not a `jepax train` run directory)")
    cfg = OmegaConf.load(run / "config.yaml")
    meta = _json(run / "meta.json") or {}
    t = meta.get("training") or {}
    rows = read_metrics(run)
    judged = judge_run(run, rows, t.get("steps"))
    loss, probes, settling = (judged[k] for k in ("loss", "probes", "control"))
    words = {True: "converged", False: "NOT converged", None: "no verdict"}
    finished = bool(t.get("finished"))
    # A run that never wrote its finished training record (stopped, killed, still running) has
    # no verdict: its curve is cut where it stopped, not where its budget ends.
    conv = words[judged["converged"]] if finished else "no convergence verdict"
    tests = []
    if loss.get("improvement") is not None:
        tests.append(
            f"loss test {'passed' if loss['converged'] else 'failed'}: tail gain "
            f"{100 * loss['improvement']:+.1f} % of the loss, {100 * loss['share']:.1f} % of "
            "the run's gain"
        )
    if probes.get("settled") is not None:
        r2 = probes.get("r2_change")
        tests.append(
            f"probe test {'passed' if probes['settled'] else 'failed'}: from step "
            f"{probes['snapshot_step']} drift {100 * probes['drift_change']:+.1f} %"
            + ("" if r2 is None else f", R² {r2:+.3f}")
        )
    if settling.get("settled") is not None:
        tests.append(
            f"control test {'passed' if settling['settled'] else 'failed'}: from step "
            f"{settling['snapshot_step']} success {100 * settling['success_snapshot']:.0f} -> "
            f"{100 * settling['success_final']:.0f} % (McNemar p {settling['mcnemar_p']:.2g})"
        )
    nums = f" ({'; '.join(tests)})" if tests else ""
    steps, values = val_curve(rows)
    lines = [
        f"run {run}: arm {cfg.arm}, preset {cfg.preset}, seed {cfg.seed}, "
        f"{cfg.model.vision.image_size} px",
        (
            f"  trained {t.get('steps', '?')} of {t.get('budget_steps', '?')} steps "
            f"({'finished' if finished else 'unfinished'}); {conv}{nums}"
            if t
            else f"  unfinished: no training record in meta.json (stopped, killed or still "
            f"running; metrics reach step {loss.get('last_step', '?')}); {conv}"
        ),
        f"  corpus {cfg.data} (fingerprint {meta.get('corpus_fingerprint', '?')}); "
        f"git {str(meta.get('git_commit') or '?')[:10]}",
    ]
    if len(values):
        lines.append(f"  val prediction loss at step {steps[-1]}: {values[-1]:.4f}")
    ev = run / "eval"
    forecast, decode, control = (_json(ev / f"{k}.json") for k in ("forecast", "decode", "control"))
    results = []
    if forecast:
        results.append(f"drift {forecast['drift_mean']:.3f} (Raw {forecast['raw_mean']:.3f})")
    if decode:
        results.append("R² " + ", ".join(f"{g} {v:.3f}" for g, v in decode["r2"].items()))
    if control:
        results.append(
            f"control success {100 * control['success']['overall']:.1f} % "
            f"of {control.get('n_scenarios', '?')} scenarios"
        )
    lines.append(
        "  eval: " + ("; ".join(results) if results else "none yet (jepax probe / control)")
    )
    return lines


def describe_corpus(corpus: str | Path) -> list[str]:
    """The lines `jepax show corpus=` prints."""
    corpus = Path(corpus)
    m = read_manifest(corpus)
    plan = _json(corpus / PLAN_FILE) or {}
    split = {k: len(v) for k, v in m["splits"].items()}
    configs = m["configs"]
    shown = ", ".join(configs[:5]) + (f" and {len(configs) - 5} more" if len(configs) > 5 else "")
    return [
        f"corpus {corpus}: suite {suite_name(m)}, {len(configs)} configuration(s) "
        f"({shown}), tiers {', '.join(m.get('tiers', []))}",
        f"  {m['counts']['episodes']} episodes (splits {split}), {m['counts']['rows']} rows at "
        f"{m['image_size']} px ({m.get('camera', 'front')} camera) in {len(m['shards'])} shards",
        f"  fingerprint {corpus_fingerprint(m)}; collected with seed "
        f"{plan.get('seed', m.get('seed', '?'))}" + ("" if plan else " (no collect.json)"),
    ]


def show(c: ShowConfig) -> list[str]:
    if sum(bool(x) for x in (c.run, c.corpus, c.camera)) != 1:
        raise UsageError(
            "jepax show needs one of run=<run dir>, corpus=<corpus dir> or camera=<tabletop camera>"
        )
    if c.camera:
        from jepax.envs.tabletop.framing import framing_report
        from jepax.envs.tabletop.scene import CAMERAS

        names = [cam.name for cam in CAMERAS]
        if c.camera not in names:
            raise UsageError(f"jepax show: camera must be one of {names}, got {c.camera!r}")
        report = framing_report(c.camera, c.image_size, c.layouts, c.episodes, list(c.configs))
        return report.splitlines()
    return describe_run(c.run) if c.run else describe_corpus(c.corpus)
