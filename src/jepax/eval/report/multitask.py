"""The multi-task section of `jepax report`: the tabletop suite's tables and figures.

Table 5 (forecastability: Raw, Copy, Drift; manipulated-object decoding R^2), Table 4 (control
success per family, with the reference planners' rows), the paired comparisons of each arm
with the baseline arm (episode-clustered sign-flip test), the drift-vs-horizon and per-family
control figures, and the control ladder (`jepax.eval.report.ladder`). As the default suite's
section it is the report's first: its numbers are report.json's top level, and a report
without its runs still has its protocol record (``protocol``: every run listed).
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np

from jepax.envs.suites import DEFAULT_SUITE
from jepax.eval.report.labels import ARM_LABEL
from jepax.eval.report.ladder import ladder_section, load_controls
from jepax.eval.report.load import fmt_mean_sd, protocol_record, runs_by_arm, vs_baseline
from jepax.eval.report.runs import converged_text
from jepax.eval.report.section import Inputs
from jepax.stats import compare_control

FAMILY_ORDER = ("insertion", "grasping", "stacking", "placement", "tossing", "pushing")
"""The evaluated families (`EVALUATED_FAMILIES`) in the column order of the paper's Table 4; a
non-evaluated family (only in a control run that asked for it) is listed after them. The
column order is the report's; that it names the env's evaluated families is checked by the
tests (tests/envs/test_righting.py), so this module imports nothing from the env."""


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
            f"| {ARM_LABEL.get(arm, arm)} | {raw} | {copy} | {fmt_mean_sd(drift)} | "
            f"{fmt_mean_sd(r2)} | {len(rs)} | {converged_text(rs)} |"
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
            cells.append(fmt_mean_sd(vals, digits=1, scale=100.0))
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


def paired_tests(
    arms: dict[str, list[dict]], n_mc: int, baseline: str = "visual"
) -> tuple[str, dict]:
    """Each arm vs the baseline arm on the same seed: clustered sign-flip p of the paired
    difference."""
    lines, numbers = [], {}
    vs = ARM_LABEL.get(baseline, baseline)
    for arm, r, base in vs_baseline(arms, baseline):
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


def tabletop_section(
    runs: list[dict],
    refs: dict[str, dict],
    n_mc: int,
    out: Path,
    show: bool,
    baseline: str = "visual",
):
    """Markdown lines (when `show`), numbers and figures of the multi-task (tabletop) suite."""
    arms = runs_by_arm(runs)
    t5, n5 = forecast_table(arms)
    t4, n4 = control_table(arms, refs)
    tp, np_ = paired_tests(arms, n_mc, baseline)
    figs = _figures(arms, n4, out)
    protocol = protocol_record(runs, refs)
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


class MultitaskSection:
    """Tables 4 and 5, the paired comparisons, the control ladder and the protocol record of
    the multi-task suites' runs (`jepax.eval.report.section.Section`)."""

    name = "multitask"
    key = "multitask"
    per_environment = False

    def __call__(self, runs: list[dict], inputs: Inputs, show: bool) -> tuple[list[str], dict]:
        multitask_envs = sorted({r["suite"] for r in runs}) or [DEFAULT_SUITE]
        table_refs = {p: c for env in multitask_envs for p, c in inputs.refs.get(env, {}).items()}
        md, numbers = tabletop_section(
            runs, table_refs, inputs.n_mc, inputs.out, show=show, baseline=inputs.baseline
        )
        if inputs.ladder or table_refs:
            rungs = [*table_refs.values(), *load_controls(inputs.ladder)]
            md_ladder, numbers["ladder"] = ladder_section(rungs, runs)
            md += md_ladder
        numbers["protocol"] = protocol_record(runs, table_refs, listed=inputs.loaded)
        return md, numbers


SECTION = MultitaskSection()
"""The section of the tabletop family (`jepax.pipelines.TabletopPipeline.report_section`)."""
