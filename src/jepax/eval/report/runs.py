"""The parts of `jepax report` about the runs themselves rather than one table of the paper:
training budget and convergence of every run, loss curves, the budget sweep (drift and R²
against optimizer steps), R² per axis, per-arm bars with one dot per seed, and the paired
tests pooled over training seeds.

Every function takes the loaded runs of ``jepax.eval.report.load.load_run`` (dicts with ``arm``,
``seed``, ``steps``, ``training``, ``forecast``, ``decode``, ``control``, ``dir``).
"""

from __future__ import annotations

from collections import defaultdict
from pathlib import Path

import numpy as np

from jepax.curves import CURVE_TERM, ConvergenceConfig
from jepax.envs.suites import suite_named
from jepax.eval.report.labels import ARM_LABEL, ARM_ORDER
from jepax.eval.report.load import env_order
from jepax.identity import comparison_identity, identity_differences
from jepax.stats import compare_control_pooled, mean_sd, wilson_interval

AXES = ("x", "y", "z")


def _label(arm: str) -> str:
    return ARM_LABEL.get(arm, arm)


def _env(env: str) -> str:
    return suite_named(env).label


def _rank(arm: str) -> tuple[int, str]:
    return (ARM_ORDER.index(arm) if arm in ARM_ORDER else 99, arm)


def _order(arms) -> list[str]:
    return sorted(arms, key=_rank)


def _r2_group(run: dict) -> str | None:
    d = run.get("decode")
    if not d:
        return None
    g = next((g for g in ("object_pos", "effector_pos") if g in d["r2"]), None)
    return g if g is not None and d["r2"][g] is not None else None  # null: undefined R²


# ---------------------------------------------------------------------------- like for like

BUDGET_KEY = "budget (optimizer steps)"
SCENARIOS_KEY = "control protocol.scenarios."


def _scenario_draw(identity: dict) -> dict:
    """The part of a comparison identity that says how control drew its scenarios."""
    return {k: v for k, v in identity.items() if k.startswith(SCENARIOS_KEY)}


def _run_label(r: dict, taken: set[str]) -> str:
    label = f"{_label(r['arm'])} seed {r['seed']}"
    return label if label not in taken else f"{label} ({Path(r['dir']).name})"


def mismatches(
    compared: list[dict], every: list[dict], refs: dict[str, dict[str, dict]] | None = None
) -> dict[str, dict[str, dict]]:
    """What the runs of each environment's comparison do not share (``identity`` of
    ``load_run``: corpus, budget, model, training settings, probe and control protocols), as
    ``{environment: {key: {run label: value}}}``; empty when every comparison is like for like.

    ``compared`` are the runs the paper-layout tables and paired tests put side by side (the
    arms at the largest budget they share, ``largest_budget``); ``every`` adds the other
    budgets of a budget sweep, which must share everything but the budget. ``refs``
    (``load_refs``: {environment: {planner: control.json}}), the reference columns, must have
    drawn their scenarios as the runs did."""
    out: dict[str, dict[str, dict]] = {}
    for env in sorted({r["suite"] for r in every}):
        found: dict[str, dict] = {}
        runs_env = [r for r in compared if r["suite"] == env]
        for runs, skip in (
            (runs_env, ()),
            ([r for r in every if r["suite"] == env], (BUDGET_KEY,)),
        ):
            identities: dict[str, dict] = {}
            for r in runs:
                identities[_run_label(r, set(identities))] = r["identity"]
            for key, values in identity_differences(identities).items():
                if key not in skip:
                    found.setdefault(key, values)
        # the runs agree on their draw (above), so the first one stands for them
        draws = {_run_label(r, set()): _scenario_draw(r["identity"]) for r in runs_env[:1]}
        for planner, record in ((refs or {}).get(env) or {}).items():
            ident = comparison_identity({}, None, {"control": record})
            draws[f"{planner} (reference)"] = _scenario_draw(ident)
        for key, values in identity_differences(draws).items():
            found.setdefault(key, values)
        if found:
            out[env] = found
    return out


def _values_text(values: dict[str, object]) -> str:
    return "; ".join(f"{label}: {value}" for label, value in values.items())


def mismatch_line(found: dict[str, dict[str, dict]], shown: int = 3) -> str:
    """One line naming the first differences (``mismatches``), for the refusal."""
    items = [(env, key, v) for env, keys in found.items() for key, v in keys.items()]
    text = ", ".join(
        f"{key} ({_env(env)}: {_values_text(values)})" for env, key, values in items[:shown]
    )
    more = f" and {len(items) - shown} more" if len(items) > shown else ""
    return text + more


def mismatch_section(found: dict[str, dict[str, dict]]) -> list[str]:
    """The report's warning when runs that differ were compared anyway (``allow_mixed``)."""
    lines = [
        "**Not a like-for-like comparison** (`allow_mixed=true`): the runs compared below "
        "differ in more than their arm and seed, so a difference between arms may come from "
        "these settings instead:",
        "",
    ]
    for env, keys in found.items():
        for key, values in keys.items():
            lines.append(f"- {_env(env)}, `{key}`: {_values_text(values)}")
    return [*lines, ""]


# ------------------------------------------------------------------------------ convergence


def converged_text(runs: list[dict]) -> str:
    """ "3/3" (runs whose verdict is converged / runs), "?" where no run has a verdict."""
    verdicts = [(r.get("training") or {}).get("converged") for r in runs]
    known = [v for v in verdicts if v is not None]
    if not known:
        return "?"
    return f"{sum(known)}/{len(verdicts)}"


def _signed(x: float | None, pct: bool) -> str:
    if x is None:
        return "-"
    return f"{100 * x:+.1f} %" if pct else f"{x:+.3f}"


def training_table(runs: list[dict]) -> tuple[str, list[dict]]:
    """One row per run: budget, steps done, the loss test (final smoothed val loss, the tail's
    gain and share), the probe test (drift and R² from the snapshot to the final model), the
    control test (closed-loop success from the snapshot to the final model) and the run's
    verdict (both rules in the table's note; ``jepax.curves``). Runs of several
    environments get an Environment column and are grouped by it."""
    rows, numbers, rule, probe_rule, control_rule = [], [], None, None, None
    yes = {True: "yes", False: "**no**", None: "-"}
    several = len({r["suite"] for r in runs}) > 1
    for r in sorted(
        runs, key=lambda r: (env_order(r["suite"]), _rank(r["arm"]), r["steps"] or 0, r["seed"])
    ):
        t = r.get("training") or {}
        p = t.get("probes") or {}
        c = t.get("control") or {}
        rule = rule or t.get("rule")
        probe_rule = probe_rule or (p.get("rule") if p.get("settled") is not None else None)
        control_rule = control_rule or (c.get("rule") if c.get("settled") is not None else None)
        imp, share = t.get("improvement"), t.get("share")
        end = t.get("loss_end")
        numbers.append(
            {"dir": r["dir"], "suite": r["suite"], "arm": r["arm"], "seed": r["seed"], **t}
        )
        snap = p.get("snapshot_step")
        probe_cells = (
            f"{snap} | {p['drift_snapshot']:.3f} -> {p['drift_final']:.3f} "
            f"({_signed(p['drift_change'], True)}) | {_signed(p.get('r2_change'), False)} | "
            f"{yes[p['settled']]}"
            if p.get("settled") is not None
            else "- | - | - | -"
        )
        control_cells = (
            f"{100 * c['success_snapshot']:.0f} -> {100 * c['success_final']:.0f} % "
            f"({c['final_only']} : {c['snapshot_only']}, p {c['mcnemar_p']:.2g}) | "
            f"{yes[c['settled']]}"
            if c.get("settled") is not None
            else "- | -"
        )
        rows.append(
            ("| " + _env(r["suite"]) + " " if several else "")
            + f"| {_label(r['arm'])} | {r['seed']} | {t.get('steps', '?')}/"
            f"{t.get('budget_steps', '?')} | {'-' if end is None else f'{end:.4f}'} | "
            f"{_signed(imp, True)} | {'-' if share is None else f'{100 * share:.1f} %'} | "
            f"{yes[t.get('converged_loss', t.get('converged'))]} | {probe_cells} | "
            f"{control_cells} | {yes[t.get('converged')]} |"
        )
    head = (
        "| Arm | seed | steps / budget | val pred. loss (smoothed, end) | tail's gain (of the "
        "loss) | tail's share of the run's gain | loss test | snapshot step | drift snapshot "
        "-> final | R² change | probe test | control success snapshot -> final (discordant, "
        "McNemar) | control test | converged |\n"
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"
    )
    if several:
        head = "| Environment " + head.replace("\n", "\n|---", 1)
    note = f"Loss test: {rule}." if rule else "No run has a convergence record."
    if probe_rule:
        note += (
            f" Probe test: {probe_rule}. A run is converged when either test passes (unless "
            "its control test fails): a JEPA's loss is a moving target (the encoder co-adapts), "
            "so it can keep falling after the compared quantities have settled (`jepax.curves`)."
        )
    if control_rule:
        note += (
            f" Control test: {control_rule}; a run whose control test fails is not converged, "
            "whatever its loss and probes say (it detects a change, so a pass is weak evidence)."
        )
    return head + "\n" + "\n".join(rows) + "\n\n" + note, numbers


def pooled_control_test(
    runs: list[dict], rule: ConvergenceConfig | None = None, n_mc: int = 100_000
) -> tuple[str, dict]:
    """The control test per (environment, arm, budget) over all its seeds: each run's final
    model against its own half-budget snapshot on the same scenarios, pooled with the paper's
    episode-clustered sign-flip test (``compare_control_pooled``), not settled when the pooled
    success changes by >= ``rule.control_tol`` with p < ``rule.control_alpha``. Seeds that
    each pass alone can fail together: N is seeds x scenarios. ("", {}) when no run has a
    snapshot control."""
    rule = rule or ConvergenceConfig()
    groups: dict = defaultdict(list)
    for r in runs:
        if r.get("control") and r.get("snapshot_control"):
            groups[r["suite"], r["arm"], r["steps"] or 0].append(r)
    lines, numbers = [], {}
    yes = {True: "yes", False: "**no**"}
    for (env, arm, steps), rs in sorted(
        groups.items(), key=lambda kv: (env_order(kv[0][0]), _rank(kv[0][1]), kv[0][2])
    ):
        rs = sorted(rs, key=lambda r: r["seed"])
        try:
            pooled = compare_control_pooled(
                [(r["control"], r["snapshot_control"]) for r in rs], n_mc=n_mc
            )
        except ValueError as e:  # the seeds drew other scenarios: no pooled test
            lines.append(f"| {_env(env)} | {_label(arm)} | {steps} | not comparable: {e} |||||")
            continue
        change, p = pooled["mean_diff"], pooled["sign_flip"]["p_value"]
        settled = not rule.control_changed(change, p)
        seeds = [r["seed"] for r in rs]
        key = f"{env}/{arm}/{steps}"
        numbers[key] = {**pooled, "seeds": seeds, "settled": settled}
        per_seed = ", ".join(f"{m['p_value']:.2g}" for m in pooled["mcnemar_per_seed"])
        lines.append(
            f"| {_env(env)} | {_label(arm)} | {steps} | {', '.join(map(str, seeds))} | "
            f"{100 * pooled['success_b']:.1f} -> {100 * pooled['success_a']:.1f} % "
            f"(N = {pooled['n']}) | {100 * change:+.1f} pp | {p:.2g} | {per_seed} | "
            f"{yes[settled]} |"
        )
    if not lines:
        return "", {}
    head = (
        "| Environment | Arm | steps | seeds | success half budget -> final (pooled) | change | "
        "sign-flip p (clustered) | McNemar p per seed | control settled |\n"
        "|---|---|---|---|---|---|---|---|---|"
    )
    note = (
        "Each run's final model against its own model of half the budget on the same "
        "scenarios, the seeds' differences pooled and tested with the sign-flip test clustered "
        f"by source episode; not settled when the pooled success changes by >= "
        f"{100 * rule.control_tol:.0f} points with p < {rule.control_alpha}."
    )
    return head + "\n" + "\n".join(lines) + "\n\n" + note, numbers


def loss_curves_figure(runs: list[dict], path: Path) -> bool:
    """Validation prediction loss against step of every run, one colour per arm, one line per
    seed (and budget), one panel per environment. Returns whether anything was drawn."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    envs = sorted({r["suite"] for r in runs}, key=env_order)
    fig, axes = plt.subplots(1, len(envs), figsize=(5.5 + 3.5 * (len(envs) - 1), 3.4))
    axes = [axes] if len(envs) == 1 else list(axes)
    colours = {a: f"C{i}" for i, a in enumerate(_order({r["arm"] for r in runs}))}
    drawn = False
    for env, ax in zip(envs, axes, strict=True):
        drawn |= _loss_curves_panel(ax, [r for r in runs if r["suite"] == env], colours)
        if len(envs) > 1:
            ax.set_title(_env(env), fontsize=9)
    if drawn:
        fig.suptitle("Validation prediction loss of every run", fontsize=9)
        fig.tight_layout()
        fig.savefig(path, dpi=130)
    plt.close(fig)
    return drawn


def _loss_curves_panel(ax, runs: list[dict], colours: dict[str, str]) -> bool:
    """One environment's curves on ``ax``; whether any run had a curve."""
    drawn, labelled = False, set()
    for r in runs:
        steps, values = r["val_curve"]
        if not len(steps):
            continue
        arm = r["arm"]
        ax.plot(
            steps,
            values,
            "-o",
            ms=2,
            lw=1,
            alpha=0.8,
            color=colours[arm],
            label=None if arm in labelled else _label(arm),
        )
        labelled.add(arm)
        drawn = True
    if drawn:
        ax.set_yscale("log")
        ax.set_xlabel("optimizer step")
        ax.set_ylabel(f"validation {CURVE_TERM.split('/')[-1]}")
        ax.legend(frameon=False, fontsize=7)
    return drawn


# ----------------------------------------------------------------------------- budget sweep


def has_budgets(runs: list[dict]) -> bool:
    """Whether some arm was trained at several budgets (a `jepax sweep steps=[...]`)."""
    by_arm = defaultdict(set)
    for r in runs:
        by_arm[r["arm"]].add(r["steps"])
    return any(len(s) > 1 for s in by_arm.values())


def largest_budget(runs: list[dict]) -> list[dict]:
    """The runs the paper-layout tables compare: per environment, every arm at the largest
    budget all its arms were trained at (a sweep whose last budget has not finished for
    every arm still compares like for like); with no budget in common, each arm at its own
    largest (which ``mismatches`` then names)."""
    budgets: dict = defaultdict(lambda: defaultdict(set))  # env -> arm -> budgets
    for r in runs:
        budgets[r["suite"]][r["arm"]].add(r["steps"] or 0)
    chosen = {}
    for env, arms in budgets.items():
        common = set.intersection(*arms.values())
        for arm, own in arms.items():
            chosen[env, arm] = max(common) if common else max(own)
    return [r for r in runs if (r["steps"] or 0) == chosen[r["suite"], r["arm"]]]


def budget_numbers(runs: list[dict]) -> dict:
    """{arm: {steps: {"drift": [...], "r2": [...], "converged": [...], "seeds": [...],
    "success": [...] (closed-loop success per seed, where the run has a control result),
    "solved": [...], "scenarios": [...] (its k and N)}}}."""
    out: dict = defaultdict(lambda: defaultdict(lambda: defaultdict(list)))
    for r in runs:
        cell = out[r["arm"]][r["steps"] or 0]
        cell["seeds"].append(r["seed"])
        t = r.get("training") or {}
        cell["converged"].append(t.get("converged_loss", t.get("converged")))
        if (r.get("training") or {}).get("loss_end") is not None:
            cell["val_loss"].append(r["training"]["loss_end"])
        if r.get("forecast"):
            cell["drift"].append(r["forecast"]["drift_mean"])
        g = _r2_group(r)
        if g:
            cell["r2"].append(r["decode"]["r2"][g])
        scenarios = (r.get("control") or {}).get("scenarios")
        if scenarios:
            cell["success"].append(r["control"]["success"]["overall"])
            cell["solved"].append(sum(bool(x["success"]) for x in scenarios))
            cell["scenarios"].append(len(scenarios))
    return {a: {n: dict(c) for n, c in sorted(v.items())} for a, v in out.items()}


def _pooled_success(cell: dict) -> str:
    """Success pooled over the seeds of one budget: "k/N = x % (lo-hi)"; "-" without control."""
    k, n = sum(cell.get("solved", [])), sum(cell.get("scenarios", []))
    if not n:
        return "-"
    lo, hi = wilson_interval(k, n)
    return f"{k}/{n} = {100 * k / n:.0f} % ({100 * lo:.0f}-{100 * hi:.0f})"


def _success_change(cell: dict, nxt: dict | None) -> str:
    """Change of the pooled success at the next budget, in points."""
    if not nxt or not sum(cell.get("scenarios", [])) or not sum(nxt.get("scenarios", [])):
        return "-"
    rate = [sum(c["solved"]) / sum(c["scenarios"]) for c in (cell, nxt)]
    return f"{100 * (rate[1] - rate[0]):+.0f} pp"


def _ms(values: list[float], digits: int = 3) -> str:
    if not values:
        return "-"
    m, sd = mean_sd(values)
    return f"{m:.{digits}f}" + (f" ± {sd:.{digits}f}" if len(values) > 1 else "")


def _change(a: list[float], b: list[float]) -> str:
    """Relative change of the mean from a to b, as a signed percentage."""
    if not a or not b or np.mean(a) == 0:
        return "-"
    return f"{100 * (np.mean(b) - np.mean(a)) / abs(np.mean(a)):+.1f} %"


BUDGET_DRIFT_TOL = 0.05
"""A budget is *stable* when doubling it changes the arm's mean drift by less than this
(relative) ..."""
BUDGET_R2_TOL = 0.01
"""... and its mean R² by less than this (absolute): the compared metrics have converged."""


def budget_stable(cell: dict, nxt: dict | None) -> bool | None:
    """Whether the compared metrics (drift, R²) of one budget hold at the next budget; None
    without a next budget or without both metrics."""
    if nxt is None or not (cell["drift"] and nxt["drift"] and cell["r2"] and nxt["r2"]):
        return None
    d0, d1 = np.mean(cell["drift"]), np.mean(nxt["drift"])
    return bool(
        abs(d1 - d0) / abs(d0) < BUDGET_DRIFT_TOL
        and abs(np.mean(nxt["r2"]) - np.mean(cell["r2"])) < BUDGET_R2_TOL
    )


def budget_table(numbers: dict) -> str:
    """Rows (arm, budget): val loss, drift, R², the loss rule's verdict, how much the val loss
    and the drift still change at the next budget, and whether the budget is stable (drift and
    R² hold at the next budget: the cross-budget convergence test of the compared metrics)."""
    control = any(c.get("scenarios") for cells in numbers.values() for c in cells.values())
    lines = [
        "| Arm | steps | val pred. loss | Relative drift ↓ | R² ↑ | converged (loss rule) | "
        "val loss at next budget | drift at next budget | stable at next budget |"
        + (" control success (pooled) | success at next budget |" if control else ""),
        "|---|---|---|---|---|---|---|---|---|" + ("---|---|" if control else ""),
    ]
    for arm in _order(numbers):
        budgets = list(numbers[arm])
        for i, n in enumerate(budgets):
            c = numbers[arm][n]
            nxt = numbers[arm][budgets[i + 1]] if i + 1 < len(budgets) else None
            v = [x for x in c["converged"] if x is not None]
            conv = f"{sum(v)}/{len(c['converged'])}" if v else "?"
            loss_next = _change(c.get("val_loss", []), nxt.get("val_loss", [])) if nxt else "-"
            drift_next = _change(c["drift"], nxt["drift"]) if nxt else "-"
            stable = {True: "yes", False: "**no**", None: "-"}[budget_stable(c, nxt)]
            lines.append(
                f"| {_label(arm)} | {n} | {_ms(c.get('val_loss', []), 4)} | {_ms(c['drift'])} | "
                f"{_ms(c['r2'])} | {conv} | {loss_next} | {drift_next} | {stable} |"
                + (f" {_pooled_success(c)} | {_success_change(c, nxt)} |" if control else "")
            )
    note = (
        f"Stable: doubling the budget changes the mean drift by < {BUDGET_DRIFT_TOL:.0%} "
        f"(relative) and the mean R² by < {BUDGET_R2_TOL} (absolute)."
    )
    if control:
        note += (
            " Control success is pooled over the budget's seeds, with its 95 % Wilson interval; "
            "every budget is evaluated on the same scenarios, so a change of success at the next "
            "budget is the model's, not the draw's: stable drift and R² do not mean settled "
            "control."
        )
    return "\n".join(lines) + "\n\n" + note


def budget_figure(numbers: dict, path: Path) -> None:
    """Drift, R² and (where the runs have control results) closed-loop success against the
    training budget, one line per arm, a dot per seed; the x axis is logarithmic (budgets
    double)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    keys = [("drift", "relative drift ↓"), ("r2", "R² ↑")]
    if any(c.get("success") for cells in numbers.values() for c in cells.values()):
        keys.append(("success", "control success ↑"))
    fig, axes = plt.subplots(1, len(keys), figsize=(4 * len(keys), 3.2))
    for i, arm in enumerate(_order(numbers)):
        steps = list(numbers[arm])
        for ax, (key, _) in zip(axes, keys, strict=True):
            cells = [numbers[arm][n].get(key, []) for n in steps]
            means = [np.mean(v) if v else np.nan for v in cells]
            ax.plot(steps, means, "-o", ms=3, color=f"C{i}", label=_label(arm))
            for n, vals in zip(steps, cells, strict=True):
                ax.scatter([n] * len(vals), vals, s=8, color=f"C{i}", alpha=0.5)
    for ax, (_, name) in zip(axes, keys, strict=True):
        ax.set_xscale("log", base=2)
        ax.set_xlabel("training budget (optimizer steps)")
        ax.set_ylabel(name)
        ax.legend(frameon=False, fontsize=7)
    fig.suptitle("Representation quality and control against training budget", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=130)
    plt.close(fig)


# ------------------------------------------------------------------------------ R² per axis


def r2_axis_table(runs: list[dict]) -> tuple[str, dict]:
    """Per (environment, arm): the pooled position R² beside each axis's (mean ± SD over
    seeds), and the held-out size, so a pooled number made by one axis is visible."""
    cells: dict = defaultdict(lambda: defaultdict(list))
    sizes = {}
    for r in runs:
        g = _r2_group(r)
        if not g:
            continue
        d = r["decode"]
        cols = (d.get("protocol") or {}).get("groups", {}).get(g, [])
        per_col = d.get("r2_per_column") or []
        key = (r["suite"], r["arm"], g)
        cells[key]["pooled"].append(d["r2"][g])
        for ax, c in zip(AXES, cols, strict=False):
            v = per_col[c] if c < len(per_col) else None
            if v is not None:
                cells[key][ax].append(v)
        split = (d.get("protocol") or {}).get("split", {})
        sizes[r["suite"]] = (split.get("eval_episodes"), split.get("eval_rows"))
    lines = [
        "| Environment | Arm | group | pooled R² | x | y | z | held-out episodes (frames) |",
        "|---|---|---|---|---|---|---|---|",
    ]
    numbers: dict = {}
    for (env, arm, g), c in sorted(cells.items(), key=lambda kv: (kv[0][0], _rank(kv[0][1]))):
        eps, rows = sizes.get(env, (None, None))
        lines.append(
            f"| {_env(env)} | {_label(arm)} | {g} | {_ms(c['pooled'])} | "
            + " | ".join(_ms(c[ax]) for ax in AXES)
            + f" | {eps} ({rows}) |"
        )
        numbers.setdefault(env, {})[arm] = {"group": g, **{k: list(v) for k, v in c.items()}}
    return "\n".join(lines), numbers


# ----------------------------------------------------------------------- seed-dot bar figure


def seed_bars_figure(runs: list[dict], path: Path, title: str) -> bool:
    """Bars of each arm's mean drift, R² and control success, one black dot per seed."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    arms = _order({r["arm"] for r in runs})
    metrics = {
        "relative drift ↓": lambda r: r["forecast"]["drift_mean"] if r.get("forecast") else None,
        "R² ↑": lambda r: r["decode"]["r2"][_r2_group(r)] if _r2_group(r) else None,
        "success % ↑": lambda r: (
            100 * r["control"]["success"]["overall"] if r.get("control") else None
        ),
    }
    fig, axes = plt.subplots(1, len(metrics), figsize=(3 * len(metrics), 3))
    drawn = False
    for ax, (name, get) in zip(axes, metrics.items(), strict=True):
        for i, arm in enumerate(arms):
            vals = [v for r in runs if r["arm"] == arm and (v := get(r)) is not None]
            if not vals:
                continue
            drawn = True
            ax.bar(i, np.mean(vals), 0.7, color=f"C{i}", alpha=0.7)
            ax.scatter(i + np.linspace(-0.15, 0.15, len(vals)), vals, s=10, c="k", zorder=3)
        ax.set_xticks(range(len(arms)), [_label(a) for a in arms], fontsize=7)
        ax.set_title(name, fontsize=9)
    fig.suptitle(title, fontsize=9)
    fig.tight_layout()
    if drawn:
        fig.savefig(path, dpi=130)
    plt.close(fig)
    return drawn


# --------------------------------------------------------------------------- pooled tests


def pooled_tests(runs: list[dict], n_mc: int, baseline: str = "visual") -> tuple[str, dict]:
    """Each arm vs the baseline arm (default Visual) per environment: the sign-flip test over
    the scenarios of all seeds that both arms have (clustered by source episode), beside the
    per-seed McNemar p-values of the per-seed table."""
    by_env: dict = defaultdict(lambda: defaultdict(dict))
    for r in runs:
        if r.get("control"):
            by_env[r["suite"]][r["arm"]][r["seed"]] = r["control"]
    lines, numbers = [], {}
    for env, arms in by_env.items():
        base = arms.get(baseline, {})
        for arm in _order(arms):
            if arm == baseline:
                continue
            seeds = sorted(set(arms[arm]) & set(base))
            if not seeds:
                continue
            try:
                pooled = compare_control_pooled([(arms[arm][s], base[s]) for s in seeds], n_mc=n_mc)

            except ValueError as e:
                lines.append(
                    f"| {_env(env)} | {_label(arm)} − {_label(baseline)} | "
                    f"{', '.join(map(str, seeds))} | not "
                    f"comparable: {e} | | |"
                )
                continue
            sf = pooled["sign_flip"]
            mcn = pooled["mcnemar_per_seed"]
            numbers.setdefault(env, {})[arm] = {**pooled, "seeds": seeds}
            lines.append(
                f"| {_env(env)} | {_label(arm)} − {_label(baseline)} | "
                f"{', '.join(map(str, seeds))} | "
                f"{100 * pooled['mean_diff']:+.1f} pp | {sf['p_value']:.2g} ({sf['n_clusters']} "
                f"episodes, {pooled['n']} scenario-seeds) | "
                + ", ".join(f"{m['p_value']:.2g}" for m in mcn)
                + " |"
            )
    if not lines:
        return "", numbers
    head = (
        "| Environment | Comparison | seed(s) | difference | clustered sign-flip p, seeds pooled "
        "| McNemar p per seed |\n|---|---|---|---|---|---|"
    )
    return head + "\n" + "\n".join(lines), numbers
