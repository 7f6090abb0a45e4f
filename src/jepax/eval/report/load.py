"""What `jepax report` reads: run directories, reference control results, and the records of the
loaded runs that every report section shares (grouping by arm, the protocol record, the pairs
of a paired test, a mean ± SD cell).

A run directory is read as:

    <run>/config.yaml            arm, seed, preset (written by `jepax train`)
    <run>/meta.json              git commit
    <run>/eval/forecast.json     `jepax probe forecast`   (Table 5: Raw, Copy, Drift; Figure 5)
    <run>/eval/decode.json       `jepax probe decode`     (Table 5: manipulated-object R^2)
    <run>/eval/rank.json         `jepax probe rank`       (Table 8)
    <run>/eval/control.json      `jepax control`          (Table 4, Figure 6)
    <run>/eval/imagine.json/png  `jepax probe imagine`    (Figure 9)

A run's environment is the suite of the corpus its config.yaml's `data` names (its
`manifest.json`), else its control.json's `protocol.suite`, else the tabletop suite
(`jepax.envs.suites`). A ref is matched to an environment by its control.json's
`protocol.suite`.
"""

from __future__ import annotations

import json
from collections import defaultdict
from pathlib import Path

from omegaconf import OmegaConf

from jepax.curves import ConvergenceConfig, judge_run, read_metrics, val_curve
from jepax.envs.suites import DEFAULT_SUITE, corpus_suite_name, record_suite, suite_named
from jepax.eval.report.labels import ARM_ORDER
from jepax.eval.report.ladder import control_json_path, rung_of
from jepax.identity import comparison_identity
from jepax.stats import mean_sd


def _load(path: Path):
    return json.loads(path.read_text()) if path.is_file() else None


def load_run(run: Path, rule: ConvergenceConfig | None = None, control: str = "control") -> dict:
    """Everything the report reads from one run directory; a finished run's convergence verdict is
    recomputed by ``rule`` (default: ``ConvergenceConfig()``) from its metrics.jsonl (the loss
    test: ``converged_loss``), its snapshot probes (the probe test: ``probes``) and its snapshot
    control (the control test: ``control``, on the same control result); ``converged`` is the
    verdict of the three (``jepax.curves.judge_run``). ``control`` names the run's control
    result: ``eval/<control>.json``, or ``eval/<control>/control.json`` (a `jepax control
    out=<run>/eval/<control>`, e.g. one per scenario protocol)."""
    run = Path(run)
    cfg_path = run / "config.yaml"
    if not cfg_path.is_file():
        raise FileNotFoundError(f"{run}: no config.yaml (not a `jepax train` run directory)")
    cfg = OmegaConf.to_container(OmegaConf.load(cfg_path))
    meta = _load(run / "meta.json") or {}
    ev = run / "eval"
    evals = {k: _load(ev / f"{k}.json") for k in ("forecast", "decode", "rank", "imagine")}
    evals["control"] = _load(ev / f"{control}.json") or _load(ev / control / "control.json")
    # What the run was built from: resolved.yaml (config.yaml with the values taken from the
    # corpus, such as the action width) where the run has one, else config.yaml (older runs
    # wrote those values into it).
    resolved = run / "resolved.yaml"
    built = OmegaConf.to_container(OmegaConf.load(resolved)) if resolved.is_file() else cfg
    identity = comparison_identity(built, meta, evals)
    rows = read_metrics(run)  # read once: the verdict and the loss-curves figure use it
    training = meta.get("training")
    if training and training.get("finished"):
        tests = judge_run(run, rows, training.get("steps"), rule, control)
        training = {
            **training,
            **tests["loss"],
            "converged_loss": tests["loss"]["converged"],
            "probes": tests["probes"],
            "control": tests["control"],
            "converged": tests["converged"],
        }
    compared = ((training or {}).get("control") or {}).get("snapshot_result")
    return {
        "dir": str(run),
        "arm": cfg["arm"],
        "seed": cfg["seed"],
        "preset": cfg.get("preset"),
        "suite": run_suite(cfg.get("data"), evals["control"]),
        "git_commit": meta.get("git_commit"),
        # How far it trained and the convergence verdict (jepax.curves); None for runs made
        # before the record existed.
        "training": training,
        "steps": (training or {}).get("steps"),
        "val_curve": val_curve(rows),
        **evals,
        # the control result of the snapshot the control test compared (None: no test)
        "snapshot_control": _load(Path(compared)) if compared else None,
        # what a like-for-like comparison with another arm needs shared (jepax.identity)
        "identity": identity,
        "imagine_png": str(ev / "imagine.png") if (ev / "imagine.png").is_file() else None,
    }


def run_suite(data: str | None, control: dict | None) -> str:
    """The environment of a run: its corpus manifest's `suite`, else its control.json's
    `protocol.suite` (the corpus may be gone), else the tabletop suite."""
    name = corpus_suite_name(data)
    if name is None:
        name = record_suite(control).name if control else DEFAULT_SUITE
    return suite_named(name).name  # an unknown suite: one line naming the known ones


def env_order(env: str) -> tuple[int, str]:
    """Where an environment's rows go in the report's tables."""
    return suite_named(env).report_order, env


def load_refs(refs: list[str]) -> dict[str, dict[str, dict]]:
    """Reference control results, as {environment: {planner: control.json}}."""
    out: dict[str, dict[str, dict]] = defaultdict(dict)
    for d in refs:
        p = control_json_path(d)
        c = _load(p)
        if c is None:
            raise FileNotFoundError(f"{p}: no control.json for a reference row")
        out[record_suite(c).name][rung_of(c)] = c
    return dict(out)


def fmt_mean_sd(values: list[float], digits: int = 3, scale: float = 1.0) -> str:
    if not values:
        return "-"
    m, sd = mean_sd([v * scale for v in values])
    return f"{m:.{digits}f}" + (f" ± {sd:.{digits}f}" if len(values) > 1 else "")


def runs_by_arm(runs: list[dict]) -> dict[str, list[dict]]:
    g: dict[str, list[dict]] = defaultdict(list)
    for r in runs:
        g[r["arm"]].append(r)
    return dict(
        sorted(g.items(), key=lambda kv: ARM_ORDER.index(kv[0]) if kv[0] in ARM_ORDER else 99)
    )


def vs_baseline(arms: dict[str, list[dict]], baseline: str = "visual"):
    """(arm, run, the baseline's control on the run's seed) for every other run with control
    results and a baseline run of the same seed: the pairs every paired table compares."""
    base = {r["seed"]: r["control"] for r in arms.get(baseline, []) if r["control"]}
    for arm, rs in arms.items():
        if arm == baseline:
            continue
        for r in rs:
            if r["control"] is not None and r["seed"] in base:
                yield arm, r, base[r["seed"]]


def protocol_record(
    runs: list[dict], refs: dict[str, dict], listed: list[dict] | None = None
) -> dict:
    """Protocols of the first run with each eval file (of `runs`) and of the refs; `listed`
    (default `runs`) are the runs named in the record."""

    def first(key):
        return next((r[key]["protocol"] for r in runs if r.get(key)), None)

    keys = ("dir", "arm", "seed", "preset", "suite", "git_commit")
    return {
        "runs": [{k: r[k] for k in keys} for r in (runs if listed is None else listed)],
        "forecast": first("forecast"),
        "decode": first("decode"),
        "control": first("control"),
        "refs": {k: v.get("protocol") for k, v in refs.items()},
    }


def env_label(env: str) -> str:
    return suite_named(env).label
