"""`jepax report runs=[...] refs=[...] out=<dir>`: the paper's tables and figures from runs.

Every number comes from files that the pipeline wrote; nothing is typed by hand. The runs and
references are read by `jepax.eval.report.load` (which files of a run directory mean what).
`refs` are control directories of the reference planners (random, expert) on the same
scenarios. Runs of one arm with several seeds are aggregated as mean +- sample SD over seeds;
paired comparisons (each arm vs `visual`, or the `baseline` arm, same seed) use the
episode-clustered sign-flip test.
Writes `report.md`, `report.json` (every number), `figures/*.png` and `report.html` (the same,
self-contained, with the paired control rollouts: `jepax.eval.report.html`).

Which tables a run fills is its family's: each run's suite has a family
(`jepax.pipelines.Pipeline`, given to `build_report` as ``family_of``), whose
``report_section`` (`jepax.eval.report.section.Section`) makes them. Tabletop runs fill the
multi-task tables (Tables 4 and 5: `jepax.eval.report.multitask`), the report's first section,
shown also when no other section has runs; runs of single-task environments fill Tables 1 and
2 (`jepax.eval.report.singletask`), under `lewm` in report.json. A run whose family has no
report section is a UsageError naming the run and its suite, before anything is written.
Then the tables over every run (`jepax.eval.report.runs`): pooled paired tests, R^2 per axis,
training and convergence, loss curves, seed dots, the budget sweep.
"""

from __future__ import annotations

from collections import defaultdict
from collections.abc import Callable
from pathlib import Path
from typing import Any

from jepax.curves import ConvergenceConfig
from jepax.data.corpus import write_json_atomic
from jepax.envs.suites import DEFAULT_SUITE
from jepax.errors import UsageError
from jepax.eval.report import runs as report_runs
from jepax.eval.report.html import write_html
from jepax.eval.report.labels import ARM_LABEL
from jepax.eval.report.load import env_label, env_order, load_refs, load_run, runs_by_arm
from jepax.eval.report.multitask import FAMILY_ORDER
from jepax.eval.report.section import Inputs, Section

# FAMILY_ORDER lives in jepax.eval.report.multitask; it stays importable from here.
__all__ = ["FAMILY_ORDER", "build_report"]


def _header(loaded: list[dict], with_envs: bool) -> list[str]:
    """The report's title and its runs line."""
    arms = runs_by_arm(loaded)
    commits = sorted({r["git_commit"] for r in loaded if r["git_commit"]})
    presets = sorted({str(r["preset"]) for r in loaded})
    envs = ""
    if with_envs:
        count: dict[str, int] = defaultdict(int)
        for r in loaded:
            count[r["suite"]] += 1
        envs = "; environments " + ", ".join(
            f"{env_label(e)} x{count[e]}" for e in sorted(count, key=env_order)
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
    rule: ConvergenceConfig | None = None,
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
    t_pooled, pooled = report_runs.pooled_control_test(every, rule, n_mc)
    if t_pooled:  # only runs with snapshot control have one
        numbers["control_test_pooled"] = pooled
        md += ["### The control test over every seed", "", t_pooled, ""]
    if report_runs.loss_curves_figure(loaded, out / "figures" / "loss_curves.png"):
        figs["loss_curves"] = "figures/loss_curves.png"
    for env in sorted({r["suite"] for r in loaded}):
        runs_env = [r for r in loaded if r["suite"] == env]
        name = f"figures/seeds_{env}.png"
        if report_runs.seed_bars_figure(
            runs_env, out / name, f"{env_label(env)}: mean over seeds, a dot per seed"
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


def _sections(runs: list[dict], family_of: Callable[[str], Any]) -> dict[str, Section]:
    """{suite: the report section its runs fill}, asked of each run's family (``family_of``);
    a family without one (``report_section`` None or absent) is a UsageError naming the run."""
    out: dict[str, Section] = {}
    for r in runs:
        if r["suite"] in out:
            continue
        family = family_of(r["suite"])
        section = getattr(family, "report_section", None)
        if section is None:
            raise UsageError(
                f"jepax report: run {r['dir']} (suite {r['suite']!r}): its family "
                f"{getattr(family, 'name', family)!r} has no report section"
            )
        out[r["suite"]] = section
    return out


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
    *,
    family_of: Callable[[str], Any],
) -> Path:
    """Write report.md, report.json and figures/ for `runs` (and reference control dirs).

    `family_of`: a suite's name -> its family, the object whose ``report_section`` makes the
    tables of the suite's runs (`jepax.pipelines.family_of`; the report is below the
    pipelines, so it is handed them).

    `ladder`: control directories of ladder rungs (`jepax.eval.report.ladder`), shown with the
    runs' own control results and the references in one table per success reading.

    `baseline`: the arm every paired test compares the others with (None: visual, where there
    is one; an arm given and absent from `runs` is a UsageError).

    Runs compared in one environment must differ only in arm and seed (corpus, training budget,
    model, optimisation, probe and control protocols shared: ``report_runs.mismatches``);
    otherwise a UsageError names the differences, before anything is written, unless
    `allow_mixed`, which reports them anyway with the differences stated at the top.

    The default suite's section (the multi-task tables) comes first and fills report.json's top
    level; every other section with runs follows, its numbers under its ``key`` (the
    single-task tables: `lewm`)."""
    out = Path(out)
    every = [load_run(Path(r), rule, control) for r in runs]
    section_of = _sections(every, family_of)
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
    inputs = Inputs(loaded, ref_ctl, list(ladder or []), n_mc, out, baseline)
    first = family_of(DEFAULT_SUITE).report_section
    by_section: dict[str, list[dict]] = defaultdict(list)
    for r in loaded:
        by_section[section_of[r["suite"]].name].append(r)
    named = {s.name: s for s in section_of.values()}
    others = [named[n] for n in sorted(named) if n != first.name and by_section[n]]
    own = by_section[first.name]
    md_first, numbers = first(own, inputs, show=bool(own) or not others)
    md = _header(loaded, with_envs=any(s.per_environment for s in others))
    if note is not None:
        if not Path(note).is_file():
            raise FileNotFoundError(f"{note}: no such note file (report note=<markdown file>)")
        md += [Path(note).read_text().strip(), ""]
    if mixed:
        md += report_runs.mismatch_section(mixed)
    md += md_first
    protocol = numbers.setdefault("protocol", {})
    protocol["paired_baseline"] = baseline  # the arm the paired tests compare with
    # {environment: {key: {run: value}}}: what the compared runs do not share (empty: like for like)
    protocol["mixed"] = mixed
    for section in others:
        md_s, numbers[section.key] = section(by_section[section.name], inputs, show=True)
        md += md_s
    md += _runs_section(every, loaded, budgets, out, numbers, n_mc, baseline, rule)
    for name, path in numbers["figures"].items():
        md += [f"![{name}]({path})", ""]
    (out / "report.md").write_text("\n".join(md))
    write_json_atomic(out / "report.json", numbers)
    write_html(out, "\n".join(md), numbers, every)
    return out / "report.md"
