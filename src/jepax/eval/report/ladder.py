"""The control ladder: where success is lost between the expert and a world model.

One row per rung, on one corpus, one scenario protocol and one camera (refused otherwise):

    Expert            the source episode's recorded actions (restored and replayed)
    sim+state         the planner's search with the simulator as dynamics, privileged-state cost
    sim+latent (arm)  ... the run's encoder on the rendered terminal frame (LeWM's cost)
    sim+pixels        ... raw-pixel distance of the rendered terminal frame
    model+latent (arm)  the world model as deployed (each training seed of the arm pooled)
    Random            uniform random chunks

A row's scenarios may be a prefix of the others' draw (a smaller ``per_family`` of the same
seed: the simulator rungs cost ~1,000 simulated candidates per plan), so every row states its
N, its search budget and its 95 % Wilson interval; a table is printed for each success reading
(``any``: first chunk at which the test holds; ``end``: end of the budget) the records hold.
"""

from __future__ import annotations

import json
from pathlib import Path

from omegaconf import OmegaConf

from jepax.errors import UsageError
from jepax.eval.control.tabletop import rung_label
from jepax.eval.report.labels import ARM_LABEL
from jepax.stats import success_summary

RUNG_ORDER = ("expert", "sim+state", "sim+latent", "sim+pixels", "model+latent", "random")
SHARED = ("data", "scenarios.protocol", "scenarios.goal_offset", "scenarios.split", "camera")
"""What every row of one ladder must share (the scenario draw's seed too, checked apart)."""


def rung_of(control: dict) -> str:
    """A control result's rung (``protocol.rung``; older results: from their planner)."""
    return control["protocol"].get("rung") or rung_label(control["protocol"])


def _arm_of_run(run: str | None) -> tuple[str | None, int | None]:
    """(arm, seed) of a run directory's config.yaml (None, None: none)."""
    cfg = Path(run) / "config.yaml" if run else None
    if cfg is None or not cfg.is_file():
        return None, None
    c = OmegaConf.load(cfg)
    return c.get("arm"), c.get("seed")


def control_json_path(d: str | Path) -> Path:
    """A control directory's control.json; a path to the file itself passes through."""
    p = Path(d)
    return p / "control.json" if p.is_dir() else p


def load_controls(dirs: list[str]) -> list[dict]:
    """The control.json of each directory (or file) of a ladder row."""
    out = []
    for d in dirs:
        p = control_json_path(d)
        if not p.is_file():
            raise UsageError(f"{p}: no control.json for a ladder row")
        try:
            out.append(json.loads(p.read_text()))
        except ValueError as e:
            raise UsageError(f"{p}: not valid JSON ({e})") from None
    return out


def _get(protocol: dict, dotted: str):
    v = protocol
    for part in dotted.split("."):
        v = v.get(part) if isinstance(v, dict) else None
    return v


def load_ladder(controls: list[dict], runs: list[dict]) -> list[dict]:
    """Rows from control results (`controls`: rungs and references) and from the runs' own
    control results (model+latent per arm, seeds pooled)."""
    rows: dict[tuple[str, str | None], dict] = {}

    def add(control: dict, arm: str | None, seed) -> None:
        rung = rung_of(control)
        if rung in ("expert", "random", "sim+state", "sim+pixels"):
            arm = None  # no encoder involved
        row = rows.setdefault((rung, arm), {"rung": rung, "arm": arm, "results": [], "seeds": []})
        row["results"].append(control)
        row["seeds"].append(seed)

    for c in controls:
        arm, seed = _arm_of_run(c["protocol"].get("run"))
        add(c, arm, seed if rung_of(c) == "model+latent" else None)
    for r in runs:
        if r.get("control"):
            add(r["control"], r["arm"], r["seed"])
    out = list(rows.values())
    _check_shared(out)
    return sorted(
        out,
        key=lambda r: (
            RUNG_ORDER.index(r["rung"]) if r["rung"] in RUNG_ORDER else 99,
            r["arm"] or "",
        ),
    )


def _check_shared(rows: list[dict]) -> None:
    seen: dict[str, dict] = {}
    for row in rows:
        for c in row["results"]:
            label = _label(row)
            for key in (*SHARED, "scenarios.seed"):
                value = _get(c["protocol"], key)
                if key == "camera":
                    value = value or "front"
                if key == "scenarios.protocol":
                    value = value or "subtask"
                first = seen.setdefault(key, {"value": value, "label": label})
                if value != first["value"]:
                    raise UsageError(
                        f"jepax report: the ladder's rows differ in {key} ({first['label']}: "
                        f"{first['value']}; {label}: {value}); a ladder compares rungs on one "
                        "corpus, protocol and camera"
                    )


def _label(row: dict) -> str:
    name = {"expert": "Expert", "random": "Random"}.get(row["rung"], row["rung"])
    if row["arm"]:
        name += f" ({ARM_LABEL.get(row['arm'], row['arm'])})"
    return name


def _outcomes(c: dict, reading: str) -> list[tuple[str, bool]] | None:
    """(family, success) per scenario under `reading`, or None when not measured."""
    key = f"success_{reading}"
    scs = c["scenarios"]
    if all(key in s for s in scs):
        if any(s[key] is None for s in scs):
            return None
        return [(s["family"], bool(s[key])) for s in scs]
    # an older record holds only its own reading (end of the budget before both were kept)
    if c["protocol"].get("success_at", "end") != reading:
        return None
    return [(s["family"], bool(s["success"])) for s in scs]


def _search(c: dict) -> str:
    p = c["protocol"]
    if p["planner"] in ("expert", "random"):
        return "-"
    s = (p.get("planner_settings") or {}).get("search") or {}
    return f"{p['planner']} {s.get('samples', '?')}x{s.get('iterations', '?')}"


def ladder_tables(rows: list[dict]) -> tuple[list[str], dict]:
    """Markdown (one table per success reading) and numbers of the ladder."""
    families = sorted({s["family"] for row in rows for c in row["results"] for s in c["scenarios"]})
    md: list[str] = []
    numbers: dict = {}
    for reading in ("any", "end"):
        lines = [
            "| Rung | seed(s) | search | scenarios | "
            + " | ".join(f.capitalize() for f in families)
            + " | All (pooled, 95 % CI) |",
            "|---|---|---|---|" + "---|" * (len(families) + 1),
        ]
        table: dict = {}
        for row in rows:
            outs = [_outcomes(c, reading) for c in row["results"]]
            if any(o is None for o in outs):
                continue
            pooled = [ok for o in outs for _, ok in o]
            cells = []
            fam_numbers = {}
            for f in families:
                ys = [ok for o in outs for fam, ok in o if fam == f]
                if ys:
                    s = success_summary(ys)
                    fam_numbers[f] = s
                    cells.append(f"{100 * s['rate']:.0f} % ({s['k']}/{s['n']})")
                else:
                    cells.append("-")
            s = success_summary(pooled)
            seeds = [x for x in row["seeds"] if x is not None]
            n_each = sorted({len(c["scenarios"]) for c in row["results"]})
            lo, hi = s["ci95"]
            lines.append(
                f"| {_label(row)} | {', '.join(map(str, seeds)) or '-'} | "
                f"{_search(row['results'][0])} | {'/'.join(map(str, n_each))}"
                f"{f' x {len(seeds)} seeds' if len(seeds) > 1 else ''} | "
                + " | ".join(cells)
                + f" | **{100 * s['rate']:.1f} %** ({s['k']}/{s['n']}; "
                f"{100 * lo:.1f}-{100 * hi:.1f}) |"
            )
            table[_label(row)] = {"pooled": s, "families": fam_numbers, "seeds": seeds}
        if table:
            md += [f"Success reading `{reading}`:", "", *lines, ""]
            numbers[reading] = table
    return md, numbers


def ladder_section(controls: list[dict], runs: list[dict]) -> tuple[list[str], dict]:
    """The report's ladder section from rung results (`load_controls`) and the runs' own
    control results (empty when there is nothing to ladder)."""
    rows = load_ladder(controls, runs)
    if not rows:
        return [], {}
    md, numbers = ladder_tables(rows)
    c0 = rows[0]["results"][0]["protocol"]
    sc = c0.get("scenarios") or {}
    proto = sc.get("protocol", "subtask")
    if proto == "goal_offset":
        proto += f" (offset {sc.get('goal_offset')} chunks, budget 2x)"
    head = [
        "## Control ladder: where success is lost",
        "",
        f"Scenario protocol {proto}, camera {c0.get('camera', 'front')}, split "
        f"{sc.get('split', '?')}, draw seed {sc.get('seed', '?')}; each row's scenarios are the "
        "first of the same stratified draw. Rows of several training seeds pool them "
        "(N = scenarios x seeds; the interval then treats seeds as independent draws).",
        "",
    ]
    return head + md, {"protocol": c0, "rows": numbers}
