"""The single-task section of `jepax report`: Tables 1 and 2 of LeWM's environments.

Runs of single-task environments (LeWM's Two-Room, OGBench-Cube, Push-T, Reacher, and any other
registered one) fill the Table 1 (drift, object-position R^2) and Table 2 (control success)
layouts, one row per environment (labelled and ordered by the suite), with per-environment
paired tests (McNemar and clustered sign-flip), under `lewm` in report.json.
"""

from __future__ import annotations

from collections import defaultdict

import numpy as np

from jepax.eval.report.labels import ARM_LABEL
from jepax.eval.report.load import (
    env_label,
    env_order,
    fmt_mean_sd,
    protocol_record,
    runs_by_arm,
    vs_baseline,
)
from jepax.eval.report.runs import converged_text
from jepax.eval.report.section import Inputs
from jepax.stats import compare_control, mean_sd

AGENT_NOTE = "†"
"""Footnote mark of an R^2 cell that decodes the agent's position (no object in the scene)."""


def _by_env(runs: list[dict]) -> dict[str, dict[str, list[dict]]]:
    """LeWM runs as {environment: {arm: runs}}, environments in the paper's order."""
    g: dict[str, list[dict]] = defaultdict(list)
    for r in runs:
        g[r["suite"]].append(r)
    return {env: runs_by_arm(g[env]) for env in sorted(g, key=env_order)}


def _stats(values: list[float], seeds: list[int]) -> dict:
    """Per-seed values with their mean and sample SD (None where undefined)."""
    if not values:
        return {"seeds": [], "values": [], "mean": None, "sd": None}
    m, sd = mean_sd(values)
    return {"seeds": seeds, "values": values, "mean": m, "sd": None if np.isnan(sd) else sd}


def _best(cells: dict[str, list[float]], lower: bool, digits: int, scale: float = 1.0) -> list:
    """The arms whose mean, as the table prints it (`fmt_mean_sd`), is best; ties are all best."""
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
    text = fmt_mean_sd(values, digits, scale)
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
            agent_envs.append(env_label(env))
        drift = [_cell(_values(n, a, "drift"), a in n["best_drift"]) for a in arms]
        r2 = [_cell(_values(n, a, "r2"), a in n["best_r2"], mark=mark) for a in arms]
        conv = ", ".join(
            f"{ARM_LABEL.get(a, a)} {n['arms'][a]['converged']}" for a in arms if a in n["arms"]
        )
        lines.append(f"| {env_label(env)} | " + " | ".join(drift + r2) + f" | {conv} |")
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
        cells += [
            fmt_mean_sd([n["refs"][p]], 1, 100.0) if p in n["refs"] else "-" for p in ref_names
        ]
        at_start = n.get("solved_at_start")
        cells.append("-" if at_start is None else fmt_mean_sd([at_start], 1, 100.0))
        lines.append(f"| {env_label(env)} | " + " | ".join(cells) + " |")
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
        for arm, r, base in vs_baseline(arms, baseline):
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
        return f"| {env_label(env)} | {name} | {cmp['seed']} | not comparable: {why} | | | |"
    mc, sf = cmp["mcnemar"], cmp["sign_flip"]
    diff = 100 * (cmp["success_a"] - cmp["success_b"])
    return (
        f"| {env_label(env)} | {name} | {cmp['seed']} | {diff:+.1f} pp | {mc['p_value']:.3g} | "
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
        + (
            ", only starts not already at their goal (unsolved-only draw)"
            if sc.get("unsolved_only")
            else ""
        )
    )


def _lewm_protocol_lines(protocols: dict[str, dict]) -> list[str]:
    """One protocol line per distinct protocol, naming the environments that share it."""
    groups: dict[str, list[str]] = defaultdict(list)
    for env, p in protocols.items():
        groups[_lewm_protocol_text(p)].append(env_label(env))
    return [
        f"Protocol of Tables 1 and 2 ({', '.join(envs)}): {text}." for text, envs in groups.items()
    ]


def lewm_section(
    runs: list[dict], refs: dict[str, dict[str, dict]], n_mc: int, baseline: str = "visual"
):
    """Markdown lines and report.json numbers (`lewm`) of the single-task environments."""
    envs = _by_env(runs)
    arms = list(runs_by_arm(runs))
    probe = lewm_probe_numbers(envs)
    control = lewm_control_numbers(envs, refs)
    tp, paired = lewm_paired_tests(envs, n_mc, baseline)
    protocols = {
        env: {
            k: v
            for k, v in protocol_record(
                [r for rs in a.values() for r in rs], refs.get(env, {})
            ).items()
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


class SingletaskSection:
    """Tables 1 and 2, their protocol lines and the per-environment paired comparisons of the
    single-task suites' runs (`jepax.eval.report.section.Section`)."""

    name = "singletask"
    key = "lewm"
    per_environment = True

    def __call__(self, runs: list[dict], inputs: Inputs, show: bool) -> tuple[list[str], dict]:
        md, numbers = lewm_section(runs, inputs.refs, inputs.n_mc, inputs.baseline)
        return (md if show else []), numbers


SECTION = SingletaskSection()
"""The section of the single-task family (`jepax.pipelines.SingleTaskPipeline`)."""
