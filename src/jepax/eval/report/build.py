"""`jepax report runs=[...] refs=[...] out=<dir>`: the paper's tables and figures from runs.

Every number comes from files that the pipeline wrote; nothing is typed by hand. A run
directory is read as:

    <run>/config.yaml            arm, seed, preset (written by `jepax train`)
    <run>/meta.json              git commit
    <run>/eval/forecast.json     `jepax probe forecast`   (Table 5: Raw, Copy, Drift; Figure 5)
    <run>/eval/decode.json       `jepax probe decode`     (Table 5: manipulated-object R^2)
    <run>/eval/rank.json         `jepax probe rank`       (Table 8)
    <run>/eval/control.json      `jepax control`          (Table 4, Figure 6)
    <run>/eval/imagine.json/png  `jepax probe imagine`    (Figure 9)

`refs` are control directories of the reference planners (random, expert) on the same
scenarios. Runs of one arm with several seeds are aggregated as mean +- sample SD over seeds;
paired comparisons (each arm vs `visual`, or the `baseline` arm, same seed) use the
episode-clustered sign-flip test.
Writes `report.md`, `report.json` (every number), `figures/*.png` and `report.html` (the same,
self-contained, with the paired control rollouts: `jepax.eval.report.html`).

A run's environment is the suite of the corpus its config.yaml's `data` names (its
`manifest.json`), else its control.json's `protocol.suite`, else the tabletop suite
(`jepax.envs.suites`). Each suite names the section its runs fill (`Suite.report_section`):
tabletop runs the multi-task tables (Tables 4 and 5); runs of single-task environments (LeWM's
Two-Room, OGBench-Cube, Push-T, Reacher, and any other registered one) the Table 1 (drift,
object-position R^2) and Table 2 (control success) layouts, one row per environment (labelled
and ordered by the suite), with per-environment paired tests (McNemar and clustered
sign-flip), under `lewm` in report.json. A ref is matched to an environment by its
control.json's `protocol.suite`.
"""

from __future__ import annotations

import json
import shutil
from collections import defaultdict
from pathlib import Path

import numpy as np
from omegaconf import OmegaConf

from jepax.curves import (
    ConvergenceConfig,
    convergence,
    probe_settling,
    read_metrics,
    run_verdict,
    val_curve,
)
from jepax.data.corpus import write_json_atomic
from jepax.envs.suites import DEFAULT_SUITE, corpus_suite_name, record_suite, suite_named
from jepax.envs.tabletop.tasks.base import EVALUATED_FAMILIES
from jepax.errors import UsageError
from jepax.eval.report import runs as report_runs
from jepax.eval.report.html import write_html
from jepax.eval.report.labels import ARM_LABEL, ARM_ORDER
from jepax.eval.report.ladder import ladder_section, load_controls, rung_of
from jepax.eval.report.runs import converged_text
from jepax.eval.stats import compare_control, mean_sd
from jepax.identity import comparison_identity

FAMILY_ORDER = ("insertion", "grasping", "stacking", "placement", "tossing", "pushing")
"""The evaluated families (`EVALUATED_FAMILIES`) in the column order of the paper's Table 4; a
non-evaluated family (only in a control run that asked for it) is listed after them."""
assert sorted(FAMILY_ORDER) == sorted(EVALUATED_FAMILIES)
MULTITASK, SINGLETASK = "multitask", "singletask"
"""The report sections a suite's runs can fill (`Suite.report_section`)."""
AGENT_NOTE = "†"
"""Footnote mark of an R^2 cell that decodes the agent's position (no object in the scene)."""


def _load(path: Path):
    return json.loads(path.read_text()) if path.is_file() else None


def load_run(run: Path, rule: ConvergenceConfig | None = None, control: str = "control") -> dict:
    """Everything the report reads from one run directory; a finished run's convergence
    verdict is recomputed by ``rule`` (default: ``ConvergenceConfig()``) from its metrics.jsonl
    (the loss test: ``converged_loss``) and its snapshot probes (the probe test: ``probes``);
    ``converged`` is ``jepax.curves.run_verdict`` of the two. ``control`` names the run's
    control result: ``eval/<control>.json``, or ``eval/<control>/control.json`` (a `jepax
    control out=<run>/eval/<control>`, e.g. one per scenario protocol)."""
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
        loss = convergence(rows, rule)
        probes = probe_settling(run, loss.get("last_step") or training.get("steps"), rule)
        training = {
            **training,
            **loss,
            "converged_loss": loss["converged"],
            "probes": probes,
            "converged": run_verdict(loss, probes, rule),
        }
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


def _order(env: str) -> tuple[int, str]:
    """Where an environment's rows go in the report's tables."""
    return suite_named(env).report_order, env


def load_refs(refs: list[str]) -> dict[str, dict[str, dict]]:
    """Reference control results, as {environment: {planner: control.json}}."""
    out: dict[str, dict[str, dict]] = defaultdict(dict)
    for d in refs:
        p = Path(d) / "control.json" if Path(d).is_dir() else Path(d)
        c = _load(p)
        if c is None:
            raise FileNotFoundError(f"{p}: no control.json for a reference row")
        out[record_suite(c).name][rung_of(c)] = c
    return dict(out)


def _fmt(values: list[float], digits: int = 3, scale: float = 1.0) -> str:
    if not values:
        return "-"
    m, sd = mean_sd([v * scale for v in values])
    return f"{m:.{digits}f}" + (f" ± {sd:.{digits}f}" if len(values) > 1 else "")


def _by_arm(runs: list[dict]) -> dict[str, list[dict]]:
    g: dict[str, list[dict]] = defaultdict(list)
    for r in runs:
        g[r["arm"]].append(r)
    return dict(
        sorted(g.items(), key=lambda kv: ARM_ORDER.index(kv[0]) if kv[0] in ARM_ORDER else 99)
    )


def forecast_table(arms: dict[str, list[dict]]) -> tuple[str, dict]:
    rows, numbers = [], {}
    head = (
        "| Arm | Raw ↓ | Copy | Drift ↓ | Manip.-object pos. R² ↑ | n seeds | converged |\n"
        "|---|---|---|---|---|---|---|"
    )
    for arm, rs in arms.items():
        f = [r["forecast"] for r in rs if r["forecast"]]
        d = [r["decode"] for r in rs if r["decode"]]
        drift = [x["drift_mean"] for x in f]
        r2 = [x["r2"]["object_pos"] for x in d if "object_pos" in x["r2"]]
        numbers[arm] = {
            "raw": [x["raw_mean"] for x in f],
            "copy": [x["copy_mean"] for x in f],
            "drift": drift,
            "r2_object_pos": r2,
            "drift_per_h": [x["drift_per_h"] for x in f],
        }
        raw = f"{np.mean(numbers[arm]['raw']):.3f}" if f else "-"
        copy = f"{np.mean(numbers[arm]['copy']):.3f}" if f else "-"
        rows.append(
            f"| {ARM_LABEL.get(arm, arm)} | {raw} | {copy} | {_fmt(drift)} | "
            f"{_fmt(r2)} | {len(rs)} | {converged_text(rs)} |"
        )
    return head + "\n" + "\n".join(rows), numbers


def control_table(arms: dict[str, list[dict]], refs: dict[str, dict]) -> tuple[str, dict]:
    cols = [
        (ARM_LABEL.get(a, a), [r["control"] for r in rs if r["control"]]) for a, rs in arms.items()
    ]
    cols += [(name.capitalize(), [c]) for name, c in refs.items()]
    fams = sorted(
        {f for _, cs in cols for c in cs for f in c["success"] if f != "overall"},
        key=lambda f: FAMILY_ORDER.index(f) if f in FAMILY_ORDER else 99,
    )
    head = "| Family | " + " | ".join(n for n, _ in cols) + " |\n|---|" + "---|" * len(cols)
    lines, numbers = [], {}
    for fam in [*fams, "overall"]:
        cells = []
        for name, cs in cols:
            vals = [c["success"][fam] for c in cs if fam in c["success"]]
            numbers.setdefault(name, {})[fam] = vals
            cells.append(_fmt(vals, digits=1, scale=100.0))
        label = "All families" if fam == "overall" else fam.capitalize()
        n = _scenario_counts([c for _, cs in cols for c in cs], fam)
        lines.append(f"| {label} (N {n}) | " + " | ".join(cells) + " |")
    note = (
        "\n\nN: scenarios per run (per seed); mean ± SD over seeds. Each rate's k / N and 95 % "
        "Wilson interval: the control ladder below and each run's control.json."
    )
    return head + "\n" + "\n".join(lines) + note, numbers


def _scenario_counts(controls: list[dict], family: str) -> str:
    """The scenarios per control result in `family` ("overall": all), e.g. "50" or "24 / 50"
    where the results differ."""
    counts = sorted(
        {
            sum(1 for s in c.get("scenarios", []) if family in ("overall", s.get("family")))
            for c in controls
        }
    )
    return " / ".join(map(str, counts)) or "?"


def _vs_baseline(arms: dict[str, list[dict]], baseline: str = "visual"):
    """(arm, run, the baseline's control on the run's seed) for every other run with control
    results and a baseline run of the same seed: the pairs every paired table compares."""
    base = {r["seed"]: r["control"] for r in arms.get(baseline, []) if r["control"]}
    for arm, rs in arms.items():
        if arm == baseline:
            continue
        for r in rs:
            if r["control"] is not None and r["seed"] in base:
                yield arm, r, base[r["seed"]]


def paired_tests(
    arms: dict[str, list[dict]], n_mc: int, baseline: str = "visual"
) -> tuple[str, dict]:
    """Each arm vs the baseline arm on the same seed: clustered sign-flip p of the paired
    difference."""
    lines, numbers = [], {}
    vs = ARM_LABEL.get(baseline, baseline)
    for arm, r, base in _vs_baseline(arms, baseline):
        try:
            cmp = compare_control(r["control"], base, n_mc=n_mc)["all"]
        except ValueError as e:  # different scenario sets: say so instead of comparing
            lines.append(f"| {ARM_LABEL.get(arm, arm)} | {r['seed']} | not comparable: {e} | | |")
            continue
        sf = cmp["sign_flip"]
        diff = 100 * (cmp["success_a"] - cmp["success_b"])
        numbers.setdefault(arm, []).append({"seed": r["seed"], **cmp})
        lines.append(
            f"| {ARM_LABEL.get(arm, arm)} − {vs} | {r['seed']} | {diff:+.1f} pp | "
            f"{sf['p_value']:.2g} (resolution {sf['p_resolution']:.1g}) | "
            f"{cmp['mcnemar']['p_value']:.2g} |"
        )
    if not lines:
        return "", numbers
    head = (
        "| Comparison | seed | difference | clustered sign-flip p | McNemar p |\n"
        "|---|---|---|---|---|"
    )
    return head + "\n" + "\n".join(lines), numbers


def _figures(arms, control_numbers, out: Path) -> dict[str, str]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    figs = {}
    fig, ax = plt.subplots(figsize=(5, 3.2))
    drawn = False
    for arm, rs in arms.items():
        curves = [r["forecast"]["drift_per_h"] for r in rs if r["forecast"]]
        if not curves:
            continue
        c = np.asarray(curves, float)
        h = np.arange(1, c.shape[1] + 1)
        ax.plot(h, c.mean(0), marker="o", ms=3, label=ARM_LABEL.get(arm, arm))
        if len(c) > 1:
            ax.fill_between(
                h, c.mean(0) - c.std(0, ddof=1), c.mean(0) + c.std(0, ddof=1), alpha=0.2
            )
        drawn = True
    if drawn:
        ax.set_xlabel("rollout horizon h")
        ax.set_ylabel("relative drift")
        ax.legend(frameon=False)
        ax.set_title("Forecastability of frozen representations")
        fig.tight_layout()
        figs["drift_vs_horizon"] = "figures/drift_vs_horizon.png"
        fig.savefig(out / figs["drift_vs_horizon"], dpi=150)
    plt.close(fig)

    names = list(control_numbers)
    fams = [f for f in next(iter(control_numbers.values()), {}) if f != "overall"]
    if names and fams:
        fig, ax = plt.subplots(figsize=(1.2 + 1.1 * len(fams), 3.2))
        w = 0.8 / len(names)
        for i, name in enumerate(names):
            means = [
                100 * np.mean(control_numbers[name][f]) if control_numbers[name][f] else np.nan
                for f in fams
            ]
            ax.bar(np.arange(len(fams)) + i * w, means, w, label=name)
            for j, f in enumerate(fams):  # one dot per seed
                vals = control_numbers[name][f]
                ax.scatter([j + i * w] * len(vals), [100 * v for v in vals], s=6, c="k")
        ax.set_xticks(np.arange(len(fams)) + 0.4 - w / 2, [f.capitalize() for f in fams])
        ax.set_ylabel("success (%)")
        ax.set_ylim(0, 100)
        ax.legend(frameon=False, fontsize=7)
        fig.tight_layout()
        figs["control_per_family"] = "figures/control_per_family.png"
        fig.savefig(out / figs["control_per_family"], dpi=150)
        plt.close(fig)
    for arm, rs in arms.items():
        for r in rs:
            if r["imagine_png"]:
                name = f"figures/imagine_{arm}_seed{r['seed']}.png"
                shutil.copy(r["imagine_png"], out / name)
                figs[f"imagine_{arm}_seed{r['seed']}"] = name
    return figs


def _protocol(runs: list[dict], refs: dict[str, dict], listed: list[dict] | None = None) -> dict:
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


def _env_label(env: str) -> str:
    return suite_named(env).label


def _by_env(runs: list[dict]) -> dict[str, dict[str, list[dict]]]:
    """LeWM runs as {environment: {arm: runs}}, environments in the paper's order."""
    g: dict[str, list[dict]] = defaultdict(list)
    for r in runs:
        g[r["suite"]].append(r)
    return {env: _by_arm(g[env]) for env in sorted(g, key=_order)}


def _stats(values: list[float], seeds: list[int]) -> dict:
    """Per-seed values with their mean and sample SD (None where undefined)."""
    if not values:
        return {"seeds": [], "values": [], "mean": None, "sd": None}
    m, sd = mean_sd(values)
    return {"seeds": seeds, "values": values, "mean": m, "sd": None if np.isnan(sd) else sd}


def _best(cells: dict[str, list[float]], lower: bool, digits: int, scale: float = 1.0) -> list:
    """The arms whose mean, as the table prints it (`_fmt`), is best; ties are all best."""
    shown = {
        a: float(f"{mean_sd([v * scale for v in vals])[0]:.{digits}f}")
        for a, vals in cells.items()
        if vals
    }
    if not shown:
        return []
    target = min(shown.values()) if lower else max(shown.values())
    return [a for a, v in shown.items() if v == target]


def _cell(values: list[float], best: bool, digits: int = 3, scale: float = 1.0, mark="") -> str:
    """A table cell: mean ± SD, bold when best, then an optional footnote mark."""
    text = _fmt(values, digits, scale)
    if best and values:
        text = f"**{text}**"
    return f"{text} {mark}" if mark and values else text


def _r2_group(decodes: list[dict]) -> str | None:
    """The decode group of the Object-position R² column: `object_pos` where the scene has
    objects, else `effector_pos` (Two-Room: the agent is the only body), else None."""
    groups = {g for d in decodes for g in d["r2"]}
    return next((g for g in ("object_pos", "effector_pos") if g in groups), None)


def lewm_probe_numbers(envs: dict[str, dict[str, list[dict]]]) -> dict:
    """Table 1's numbers: per environment and arm, relative drift and object-position R²
    (per seed, mean, SD), the R² group used and the best arms of each column group."""
    numbers = {}
    for env, arms in envs.items():
        group = _r2_group([r["decode"] for rs in arms.values() for r in rs if r["decode"]])
        per_arm = {}
        for arm, rs in arms.items():
            f = [r for r in rs if r["forecast"]]
            # a null R² is undefined (the target is constant on the eval rows): no value
            d = [r for r in rs if r["decode"] and r["decode"]["r2"].get(group) is not None]
            per_arm[arm] = {
                "drift": _stats([r["forecast"]["drift_mean"] for r in f], [r["seed"] for r in f]),
                "r2": _stats([r["decode"]["r2"][group] for r in d], [r["seed"] for r in d]),
                "raw": [r["forecast"]["raw_mean"] for r in f],
                "copy": [r["forecast"]["copy_mean"] for r in f],
                "drift_per_h": [r["forecast"]["drift_per_h"] for r in f],
                "converged": converged_text(rs),
            }
        numbers[env] = {
            "r2_group": group,
            "arms": per_arm,
            "best_drift": _best({a: v["drift"]["values"] for a, v in per_arm.items()}, True, 3),
            "best_r2": _best({a: v["r2"]["values"] for a, v in per_arm.items()}, False, 3),
        }
    return numbers


def _values(env_numbers: dict, arm: str, metric: str | None = None) -> list[float]:
    """An arm's per-seed values of one metric in one environment ([] when it has none)."""
    entry = env_numbers["arms"].get(arm)
    if entry is None:
        return []
    return (entry[metric] if metric else entry)["values"]


def lewm_probe_table(numbers: dict, arms: list[str]) -> str:
    """Table 1 layout: rows environments; Relative drift ↓ per arm, then Object-position R² ↑
    per arm; bold best mean per group; † marks an agent-position R² (no object in the scene)."""
    labels = [ARM_LABEL.get(a, a) for a in arms]
    head = (
        "| Environment | "
        + " | ".join(f"Relative drift ↓ {x}" for x in labels)
        + " | "
        + " | ".join(f"Object-position R² ↑ {x}" for x in labels)
        + " | Converged runs |\n|---|"
        + "---|" * (2 * len(arms) + 1)
    )
    lines, agent_envs = [], []
    for env, n in numbers.items():
        mark = AGENT_NOTE if n["r2_group"] == "effector_pos" else ""
        if mark:
            agent_envs.append(_env_label(env))
        drift = [_cell(_values(n, a, "drift"), a in n["best_drift"]) for a in arms]
        r2 = [_cell(_values(n, a, "r2"), a in n["best_r2"], mark=mark) for a in arms]
        conv = ", ".join(
            f"{ARM_LABEL.get(a, a)} {n['arms'][a]['converged']}" for a in arms if a in n["arms"]
        )
        lines.append(f"| {_env_label(env)} | " + " | ".join(drift + r2) + f" | {conv} |")
    table = head + "\n" + "\n".join(lines)
    if agent_envs:
        table += (
            f"\n\n{AGENT_NOTE} {', '.join(agent_envs)}: no object in the scene; the cell is the "
            "agent-position R² (decode group `effector_pos`)."
        )
    return table


def _ref_order(names) -> list[str]:
    """Reference planners: random, expert, then any others by name."""
    known = ("random", "expert")
    return sorted(names, key=lambda p: (known.index(p) if p in known else 99, p))


def lewm_control_numbers(envs: dict[str, dict[str, list[dict]]], refs: dict) -> dict:
    """Table 2's numbers: per environment, each arm's success over seeds, the reference
    planners' success on that environment and the best arms."""
    numbers = {}
    for env, arms in envs.items():
        per_arm = {}
        for arm, rs in arms.items():
            c = [r for r in rs if r["control"]]
            per_arm[arm] = _stats(
                [r["control"]["success"]["overall"] for r in c], [r["seed"] for r in c]
            )
        env_refs = refs.get(env, {})
        # The share of scenarios whose start state already meets the goal (same scenarios for
        # every method, so any control file of the environment tells it).
        controls = [r["control"] for rs in arms.values() for r in rs if r["control"]]
        controls += list(env_refs.values())
        at_start = next((c["solved_at_start"] for c in controls if "solved_at_start" in c), None)
        numbers[env] = {
            "arms": per_arm,
            "refs": {p: env_refs[p]["success"]["overall"] for p in _ref_order(env_refs)},
            "best": _best({a: v["values"] for a, v in per_arm.items()}, False, 1, 100.0),
            "solved_at_start": at_start,
        }
    return numbers


def lewm_control_table(numbers: dict, arms: list[str]) -> str:
    """Table 2 layout: rows environments; success % per arm (bold best mean per row), then
    the reference planners' columns (Random, Expert) matched by environment."""
    ref_names = _ref_order({p for n in numbers.values() for p in n["refs"]})
    cols = [ARM_LABEL.get(a, a) for a in arms] + [p.capitalize() for p in ref_names]
    cols.append("Solved at start")
    head = "| Environment | " + " | ".join(cols) + " |\n|---|" + "---|" * len(cols)
    lines = []
    for env, n in numbers.items():
        cells = [_cell(_values(n, a), a in n["best"], 1, 100.0) for a in arms]
        cells += [_fmt([n["refs"][p]], 1, 100.0) if p in n["refs"] else "-" for p in ref_names]
        at_start = n.get("solved_at_start")
        cells.append("-" if at_start is None else _fmt([at_start], 1, 100.0))
        lines.append(f"| {_env_label(env)} | " + " | ".join(cells) + " |")
    return head + "\n" + "\n".join(lines)


def _paired(a: dict, b: dict, seed: int, n_mc: int) -> dict:
    """One paired comparison (a vs b, all scenarios) or why the two are not comparable."""
    try:
        return {"seed": seed, **compare_control(a, b, n_mc=n_mc)["all"]}
    except ValueError as e:  # different scenario sets: say so instead of comparing
        return {"seed": seed, "not_comparable": str(e)}


def lewm_paired_tests(
    envs: dict[str, dict[str, list[dict]]], n_mc: int, baseline: str = "visual"
) -> tuple[str, dict]:
    """Per environment, each arm vs the baseline arm on the same seed: the exact McNemar p and
    the episode-clustered sign-flip p of the paired success difference."""
    lines, numbers = [], {}
    for env, arms in envs.items():
        for arm, r, base in _vs_baseline(arms, baseline):
            cmp = _paired(r["control"], base, r["seed"], n_mc)
            numbers.setdefault(env, {}).setdefault(arm, []).append(cmp)
            lines.append(_paired_line(env, arm, cmp, baseline))
    if not lines:
        return "", numbers
    head = (
        "| Environment | Comparison | seed | difference | McNemar p (exact) | discordant "
        f"(arm : {ARM_LABEL.get(baseline, baseline)}) | clustered sign-flip p |\n"
        "|---|---|---|---|---|---|---|"
    )
    return head + "\n" + "\n".join(lines), numbers


def _paired_line(env: str, arm: str, cmp: dict, baseline: str = "visual") -> str:
    """A row of the per-environment paired-tests table."""
    name = f"{ARM_LABEL.get(arm, arm)} − {ARM_LABEL.get(baseline, baseline)}"
    if "not_comparable" in cmp:
        why = cmp["not_comparable"]
        return f"| {_env_label(env)} | {name} | {cmp['seed']} | not comparable: {why} | | | |"
    mc, sf = cmp["mcnemar"], cmp["sign_flip"]
    diff = 100 * (cmp["success_a"] - cmp["success_b"])
    return (
        f"| {_env_label(env)} | {name} | {cmp['seed']} | {diff:+.1f} pp | {mc['p_value']:.3g} | "
        f"{mc['a_only']} : {mc['b_only']} | {sf['p_value']:.2g} (resolution "
        f"{sf['p_resolution']:.1g}) |"
    )


def _lewm_protocol_text(protocol: dict) -> str:
    """The probe and control protocol of one environment, in words."""
    f, c = protocol.get("forecast") or {}, protocol.get("control") or {}
    search = (c.get("planner_settings") or {}).get("search") or {}
    sc = c.get("scenarios") or {}
    return (
        f"fresh {f.get('protocol', '?')} forecast probe ({f.get('head', '?')} head, "
        f"{f.get('steps', '?')} steps); control: planner {c.get('planner', '?')}, "
        f"{search.get('samples', '?')} samples × {search.get('iterations', '?')} iterations, "
        f"N = {sc.get('n', '?')} scenarios, goal offset {sc.get('goal_offset', '?')} env steps, "
        f"budget {sc.get('budget', '?')} env steps"
    )


def _lewm_protocol_lines(protocols: dict[str, dict]) -> list[str]:
    """One protocol line per distinct protocol, naming the environments that share it."""
    groups: dict[str, list[str]] = defaultdict(list)
    for env, p in protocols.items():
        groups[_lewm_protocol_text(p)].append(_env_label(env))
    return [
        f"Protocol of Tables 1 and 2 ({', '.join(envs)}): {text}." for text, envs in groups.items()
    ]


def lewm_section(
    runs: list[dict], refs: dict[str, dict[str, dict]], n_mc: int, baseline: str = "visual"
):
    """Markdown lines and report.json numbers (`lewm`) of the single-task environments."""
    envs = _by_env(runs)
    arms = list(_by_arm(runs))
    probe = lewm_probe_numbers(envs)
    control = lewm_control_numbers(envs, refs)
    tp, paired = lewm_paired_tests(envs, n_mc, baseline)
    protocols = {
        env: {
            k: v
            for k, v in _protocol([r for rs in a.values() for r in rs], refs.get(env, {})).items()
            if k != "runs"
        }
        for env, a in envs.items()
    }
    md = [
        "## Single-task environments: forecastability and object decodability (Table 1 layout)",
        "",
        lewm_probe_table(probe, arms),
        "",
        "## Single-task environments: control success, % (Table 2 layout)",
        "",
        lewm_control_table(control, arms),
        "",
        "Random and Expert are reference columns on the same scenarios of each environment; "
        "Solved at start is the % of those scenarios whose start state already meets the goal "
        "(they count as successes for every method, as in LeWM's protocol).",
        "",
    ]
    for line in _lewm_protocol_lines(protocols):
        md += [line, ""]
    if tp:
        md += ["## Single-task environments: paired comparisons", "", tp, ""]
    numbers = {
        "environments": list(envs),
        "probe": probe,
        "control": control,
        "paired": paired,
        "protocol": protocols,
    }
    return md, numbers


def tabletop_section(
    runs: list[dict],
    refs: dict[str, dict],
    n_mc: int,
    out: Path,
    show: bool,
    baseline: str = "visual",
):
    """Markdown lines (when `show`), numbers and figures of the multi-task (tabletop) suite."""
    arms = _by_arm(runs)
    t5, n5 = forecast_table(arms)
    t4, n4 = control_table(arms, refs)
    tp, np_ = paired_tests(arms, n_mc, baseline)
    figs = _figures(arms, n4, out)
    protocol = _protocol(runs, refs)
    fp, cp = protocol["forecast"] or {}, protocol["control"] or {}
    md = [
        "## Forecastability and decodability (Table 5 layout)",
        "",
        t5,
        "",
        f"Protocol: fresh {fp.get('protocol', '?')} probe ({fp.get('head', '?')} head), "
        f"{fp.get('steps', '?')} steps at batch {fp.get('batch', '?')}, horizon "
        f"{fp.get('horizon', '?')}, seeds {fp.get('seeds', '?')}; split {fp.get('split', '?')}.",
        "",
        "## Control success per family, % (Table 4 layout)",
        "",
        t4,
        "",
        f"Protocol: planner {cp.get('planner', '?')}, settings "
        f"{json.dumps(cp.get('planner_settings', {}).get('search', {}))}, scenarios "
        f"{json.dumps(cp.get('scenarios', {}))}, success reading "
        f"`{cp.get('success_at', 'end')}` (`any`: the first executed chunk after which the test "
        "holds; `end`: the end of the budget), camera "
        f"{cp.get('camera', 'front')}. Random and Expert are reference rows on the same "
        "scenarios (Expert replays the source episode's recorded actions from the start row "
        "for the same budget).",
        "",
    ]
    if tp:
        md += ["## Paired comparisons", "", tp, ""]
    numbers = {"forecast_decode": n5, "control": n4, "paired": np_, "figures": figs}
    return (md if show else []), numbers


def _header(loaded: list[dict], with_envs: bool) -> list[str]:
    """The report's title and its runs line."""
    arms = _by_arm(loaded)
    commits = sorted({r["git_commit"] for r in loaded if r["git_commit"]})
    presets = sorted({str(r["preset"]) for r in loaded})
    envs = ""
    if with_envs:
        count: dict[str, int] = defaultdict(int)
        for r in loaded:
            count[r["suite"]] += 1
        envs = "; environments " + ", ".join(
            f"{_env_label(e)} x{count[e]}" for e in sorted(count, key=_order)
        )
    return [
        "# jepax report",
        "",
        f"Runs: {len(loaded)} ({', '.join(f'{a} x{len(rs)}' for a, rs in arms.items())}){envs}; "
        f"preset {', '.join(presets)}; git commit {', '.join(commits) or 'unknown'}. "
        "Values are mean ± sample SD over training seeds where several exist.",
        "",
    ]


def _runs_section(
    every: list[dict],
    loaded: list[dict],
    budgets: bool,
    out: Path,
    numbers: dict,
    n_mc: int,
    baseline: str = "visual",
) -> list[str]:
    """Pooled paired tests, R² per axis, training / convergence of every run, loss curves,
    seed-dot bars and (with several budgets) the budget sweep; figures go to
    ``numbers["figures"]``."""
    figs = numbers["figures"]
    md: list[str] = []
    tp, numbers["paired_pooled"] = report_runs.pooled_tests(loaded, n_mc, baseline)
    if tp:
        md += [
            "## Paired tests over all training seeds",
            "",
            tp,
            "",
            f"Per environment, arm vs {ARM_LABEL.get(baseline, baseline)} on the same scenarios: "
            "the per-scenario differences "
            "of every seed both arms have are pooled and tested with the sign-flip test "
            "clustered by source episode (all scenarios of an episode, in every seed, share one "
            "sign); McNemar's exact test is per seed.",
            "",
        ]
    t_axis, numbers["r2_per_axis"] = report_runs.r2_axis_table(loaded)
    if numbers["r2_per_axis"]:
        md += ["## Decodability per axis (held-out episodes)", "", t_axis, ""]
    t_train, numbers["training"] = report_runs.training_table(every)
    md += ["## Training: budget and convergence of every run", "", t_train, ""]
    if report_runs.loss_curves_figure(loaded, out / "figures" / "loss_curves.png"):
        figs["loss_curves"] = "figures/loss_curves.png"
    for env in sorted({r["suite"] for r in loaded}):
        runs_env = [r for r in loaded if r["suite"] == env]
        name = f"figures/seeds_{env}.png"
        if report_runs.seed_bars_figure(
            runs_env, out / name, f"{env}: mean over seeds, a dot per seed"
        ):
            figs[f"seeds_{env}"] = name
    if budgets:
        numbers["budget"] = report_runs.budget_numbers(every)
        report_runs.budget_figure(numbers["budget"], out / "figures" / "budget.png")
        figs["budget"] = "figures/budget.png"
        md += [
            "## Training budget sweep",
            "",
            report_runs.budget_table(numbers["budget"]),
            "",
            "The tables above compare the arms at their largest common budget.",
            "",
        ]
    return md


def build_report(
    runs: list[str],
    refs: list[str],
    out: str | Path,
    n_mc: int = 100_000,
    note: str | Path | None = None,
    rule: ConvergenceConfig | None = None,
    baseline: str | None = None,
    allow_mixed: bool = False,
    ladder: list[str] | None = None,
    control: str = "control",
) -> Path:
    """Write report.md, report.json and figures/ for `runs` (and reference control dirs).

    `ladder`: control directories of ladder rungs (`jepax.eval.report.ladder`), shown with the
    runs' own control results and the references in one table per success reading.

    `baseline`: the arm every paired test compares the others with (None: visual, where there
    is one; an arm given and absent from `runs` is a UsageError).

    Runs compared in one environment must differ only in arm and seed (corpus, training budget,
    model, optimisation, probe and control protocols shared: ``report_runs.mismatches``);
    otherwise a UsageError names the differences, before anything is written, unless
    `allow_mixed`, which reports them anyway with the differences stated at the top.

    Tabletop runs fill the multi-task tables; runs of single-task environments fill the
    single-task tables (rendered, and stored under `lewm` in report.json, only when there are
    some): each run's suite says which (`Suite.report_section`)."""
    out = Path(out)
    every = [load_run(Path(r), rule, control) for r in runs]
    ref_ctl = load_refs(refs)
    # Several budgets per arm (a budget sweep): the paper-layout tables compare the arms at
    # their largest common budget; the budget section shows them all.
    budgets = report_runs.has_budgets(every)
    loaded = report_runs.largest_budget(every) if budgets else every
    mixed = report_runs.mismatches(loaded, every, ref_ctl)
    if mixed and not allow_mixed:
        raise UsageError(
            "jepax report: the runs compared differ in more than arm and seed: "
            f"{report_runs.mismatch_line(mixed)}; report runs trained and evaluated alike, or "
            "pass allow_mixed=true to report them with the differences stated"
        )
    (out / "figures").mkdir(parents=True, exist_ok=True)
    arms_present = sorted({r["arm"] for r in loaded})
    if baseline is not None and baseline not in arms_present:
        raise UsageError(
            f"jepax report: baseline={baseline!r} is not an arm of these runs "
            f"(arms: {', '.join(arms_present)})"
        )
    baseline = baseline or "visual"
    section = {r["suite"]: suite_named(r["suite"]).report_section for r in loaded}
    tabletop = [r for r in loaded if section[r["suite"]] == MULTITASK]
    single = [r for r in loaded if section[r["suite"]] == SINGLETASK]
    multitask_envs = sorted({r["suite"] for r in tabletop}) or [DEFAULT_SUITE]
    table_refs = {p: c for env in multitask_envs for p, c in ref_ctl.get(env, {}).items()}
    md_t, numbers = tabletop_section(
        tabletop, table_refs, n_mc, out, show=bool(tabletop) or not single, baseline=baseline
    )
    md = _header(loaded, with_envs=bool(single))
    if note is not None:
        if not Path(note).is_file():
            raise FileNotFoundError(f"{note}: no such note file (report note=<markdown file>)")
        md += [Path(note).read_text().strip(), ""]
    if mixed:
        md += report_runs.mismatch_section(mixed)
    md += md_t
    if ladder or table_refs:
        rungs = [*table_refs.values(), *load_controls(ladder or [])]
        md_ladder, numbers["ladder"] = ladder_section(rungs, tabletop)
        md += md_ladder
    numbers["protocol"] = _protocol(tabletop, table_refs, listed=loaded)
    numbers["protocol"]["paired_baseline"] = baseline  # the arm the paired tests compare with
    # {environment: {key: {run: value}}}: what the compared runs do not share (empty: like for like)
    numbers["protocol"]["mixed"] = mixed
    if single:
        md_l, numbers["lewm"] = lewm_section(single, ref_ctl, n_mc, baseline)
        md += md_l
    md += _runs_section(every, loaded, budgets, out, numbers, n_mc, baseline)
    for name, path in numbers["figures"].items():
        md += [f"![{name}]({path})", ""]
    (out / "report.md").write_text("\n".join(md))
    write_json_atomic(out / "report.json", numbers)
    write_html(out, "\n".join(md), numbers, every)
    return out / "report.md"
