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
paired comparisons (each arm vs `visual`, same seed) use the episode-clustered sign-flip test.
Writes `report.md`, `report.json` (every number) and `figures/*.png`.
"""

from __future__ import annotations

import json
import shutil
from collections import defaultdict
from pathlib import Path

import numpy as np
from omegaconf import OmegaConf

from jepax.data.corpus import write_json_atomic
from jepax.eval.stats import compare_control, mean_sd

ARM_ORDER = (
    "jepax",
    "visual",
    "regress",
    "distill",
    "shuffle",
    "cross_only",
    "share_only",
    "align_only",
    "fut_abs",
    "fut_delta",
)
ARM_LABEL = {
    "jepax": "JEPA-x",
    "visual": "Visual",
    "regress": "Regress",
    "distill": "Distill",
    "shuffle": "Shuffle",
    "cross_only": "Cross-only",
    "share_only": "Share-only",
    "align_only": "Align-only",
    "fut_abs": "Fut-abs",
    "fut_delta": "Fut-delta",
}
FAMILY_ORDER = ("insertion", "grasping", "stacking", "placement", "tossing", "pushing")


def _load(path: Path):
    return json.loads(path.read_text()) if path.is_file() else None


def load_run(run: Path) -> dict:
    """Everything the report reads from one run directory."""
    run = Path(run)
    cfg_path = run / "config.yaml"
    if not cfg_path.is_file():
        raise FileNotFoundError(f"{run}: no config.yaml (not a `jepax train` run directory)")
    cfg = OmegaConf.to_container(OmegaConf.load(cfg_path))
    meta = _load(run / "meta.json") or {}
    ev = run / "eval"
    return {
        "dir": str(run),
        "arm": cfg["arm"],
        "seed": cfg["seed"],
        "preset": cfg.get("preset"),
        "git_commit": meta.get("git_commit"),
        **{
            k: _load(ev / f"{k}.json") for k in ("forecast", "decode", "rank", "control", "imagine")
        },
        "imagine_png": str(ev / "imagine.png") if (ev / "imagine.png").is_file() else None,
    }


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
        "| Arm | Raw ↓ | Copy | Drift ↓ | Manip.-object pos. R² ↑ | seeds |\n"
        "|---|---|---|---|---|---|"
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
            f"{_fmt(r2)} | {len(rs)} |"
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
        lines.append(f"| {label} | " + " | ".join(cells) + " |")
    return head + "\n" + "\n".join(lines), numbers


def paired_tests(arms: dict[str, list[dict]], n_mc: int) -> tuple[str, dict]:
    """Each arm vs visual on the same seed: clustered sign-flip p of the paired difference."""
    base = {r["seed"]: r["control"] for r in arms.get("visual", []) if r["control"]}
    lines, numbers = [], {}
    for arm, rs in arms.items():
        if arm == "visual":
            continue
        for r in rs:
            if r["control"] is None or r["seed"] not in base:
                continue
            try:
                cmp = compare_control(r["control"], base[r["seed"]], n_mc=n_mc)["all"]
            except ValueError as e:  # different scenario sets: say so instead of comparing
                lines.append(
                    f"| {ARM_LABEL.get(arm, arm)} | {r['seed']} | not comparable: {e} | | |"
                )
                continue
            sf = cmp["sign_flip"]
            diff = 100 * (cmp["success_a"] - cmp["success_b"])
            numbers.setdefault(arm, []).append({"seed": r["seed"], **cmp})
            lines.append(
                f"| {ARM_LABEL.get(arm, arm)} − Visual | {r['seed']} | {diff:+.1f} pp | "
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


def _protocol(runs: list[dict], refs: dict[str, dict]) -> dict:
    def first(key):
        return next((r[key]["protocol"] for r in runs if r.get(key)), None)

    return {
        "runs": [{k: r[k] for k in ("dir", "arm", "seed", "preset", "git_commit")} for r in runs],
        "forecast": first("forecast"),
        "decode": first("decode"),
        "control": first("control"),
        "refs": {k: v.get("protocol") for k, v in refs.items()},
    }


def build_report(runs: list[str], refs: list[str], out: str | Path, n_mc: int = 100_000) -> Path:
    """Write report.md, report.json and figures/ for `runs` (and reference control dirs)."""
    out = Path(out)
    (out / "figures").mkdir(parents=True, exist_ok=True)
    loaded = [load_run(Path(r)) for r in runs]
    ref_ctl = {}
    for d in refs:
        p = Path(d) / "control.json" if Path(d).is_dir() else Path(d)
        c = _load(p)
        if c is None:
            raise FileNotFoundError(f"{p}: no control.json for a reference row")
        ref_ctl[c["protocol"]["planner"]] = c
    arms = _by_arm(loaded)
    t5, n5 = forecast_table(arms)
    t4, n4 = control_table(arms, ref_ctl)
    tp, np_ = paired_tests(arms, n_mc)
    figs = _figures(arms, n4, out)
    protocol = _protocol(loaded, ref_ctl)
    commits = sorted({r["git_commit"] for r in loaded if r["git_commit"]})
    presets = sorted({str(r["preset"]) for r in loaded})
    fp, cp = protocol["forecast"] or {}, protocol["control"] or {}
    md = [
        "# jepax report",
        "",
        f"Runs: {len(loaded)} ({', '.join(f'{a} x{len(rs)}' for a, rs in arms.items())}); "
        f"preset {', '.join(presets)}; git commit {', '.join(commits) or 'unknown'}. "
        "Values are mean ± sample SD over training seeds where several exist.",
        "",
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
        f"{json.dumps(cp.get('scenarios', {}))}. Random and Expert are reference rows on the "
        "same scenarios (Expert replays the source episode's own segment).",
        "",
    ]
    if tp:
        md += ["## Paired comparisons", "", tp, ""]
    for name, path in figs.items():
        md += [f"![{name}]({path})", ""]
    (out / "report.md").write_text("\n".join(md))
    write_json_atomic(
        out / "report.json",
        {
            "forecast_decode": n5,
            "control": n4,
            "paired": np_,
            "figures": figs,
            "protocol": protocol,
        },
    )
    return out / "report.md"
