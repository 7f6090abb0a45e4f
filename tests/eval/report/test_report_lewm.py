"""`jepax report` on runs of LeWM's single-task environments (the paper's Tables 1 and 2)."""

from __future__ import annotations

import json

import numpy as np
import pytest
from omegaconf import OmegaConf

from jepax.eval.report.build import build_report
from jepax.eval.report.load import run_suite
from jepax.pipelines import family_of
from jepax.stats import mcnemar_exact

# env -> arm -> per-seed numbers (seeds 0 and 1); Two-Room has no object (effector_pos only).
DRIFT = {
    "tworoom": {"jepax": [0.221, 0.241], "visual": [0.503, 0.513]},
    "cube": {"jepax": [0.269, 0.262], "visual": [0.507, 0.497]},
}
R2 = {  # the group the table must read: effector_pos on Two-Room, object_pos on Cube
    "tworoom": {"jepax": [0.998, 0.996], "visual": [0.921, 0.932]},
    "cube": {"jepax": [0.982, 0.985], "visual": [0.990, 0.991]},
}
OUTCOMES = {  # per-scenario successes, 12 scenarios per run
    "tworoom": {
        "jepax": [[1] * 11 + [0], [1] * 10 + [0, 0]],
        "visual": [[1, 0] * 6, [1, 1, 0] * 4],
    },
    "cube": {
        "jepax": [[1, 1, 1, 0] * 3, [1, 0] * 6],
        "visual": [[1, 0, 0, 0] * 3, [0, 1] * 6],
    },
}
PROBE = {"protocol": "singletask", "head": "residual", "steps": 30000, "batch": 256}
SCENARIOS = {"n": 12, "seed": 0, "split": "test", "goal_offset": 25, "budget": 50}


def _scenarios(outcomes: list[int], suite: str, first_id: int = 0) -> list[dict]:
    return [
        {
            "id": first_id + i,
            "episode": i // 3,
            "config": f"lewm-{suite}",
            "family": suite,
            "start_row": i,
            "goal_row": i + 5,
            "budget_rows": 10,
            "success": bool(s),
            "rows": 10,
            "plans": 2,
        }
        for i, s in enumerate(outcomes)
    ]


AT_START = {"tworoom": 0.0, "cube": 0.25}
"""Share of scenarios solved at their start state (`jepax control` records it)."""


def _control(outcomes: list[int], suite: str, planner: str = "cem", first_id: int = 0) -> dict:
    rate = float(np.mean(outcomes))
    return {
        "success": {"overall": rate, suite: rate},
        "success_pooled": rate,
        "solved_at_start": AT_START[suite],
        "n_scenarios": len(outcomes),
        "scenarios": _scenarios(outcomes, suite, first_id),
        "protocol": {
            "planner": planner,
            "suite": suite,
            "scenarios": SCENARIOS,
            "planner_settings": {"name": planner, "search": {"samples": 300, "iterations": 30}},
        },
    }


def _write(path, obj) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(obj))


def _corpus(root, suite: str | None):
    d = root / f"corpus-{suite or 'tabletop'}"
    _write(d / "manifest.json", {} if suite is None else {"suite": suite})
    return d


def _run(root, suite, arm, seed, corpus, control) -> str:
    """A run directory: config.yaml and eval/{forecast,decode,control}.json (the numbers of
    seed 0 or 1: a seed's parity picks them)."""
    d = root / f"{suite}-{arm}-{seed}"
    d.mkdir(parents=True)
    cfg = {"arm": arm, "seed": seed, "preset": "tiny", "data": str(corpus)}
    OmegaConf.save(OmegaConf.create(cfg), d / "config.yaml")
    seed = seed % 2
    drift = DRIFT[suite][arm][seed]
    _write(
        d / "eval" / "forecast.json",
        {
            "drift_mean": drift,
            "raw_mean": 2 * drift,
            "copy_mean": 1.5,
            "drift_per_h": [drift / 2, drift],
            "protocol": PROBE,
        },
    )
    r2 = {"effector_pos": R2[suite][arm][seed]}
    if suite == "cube":
        r2 = {"object_pos": R2[suite][arm][seed], "object_rot": 0.5, "effector_pos": 0.3}
    _write(d / "eval" / "decode.json", {"r2": r2, "protocol": {"kind": "decode"}})
    _write(d / "eval" / "control.json", control)
    return str(d)


def _tworoom_pair(tmp_path, corpus, seed: int, outcome: int) -> list[str]:
    """A Visual and a JEPA-x Two-Room run of `seed` with control outcomes number `outcome`."""
    return [
        _run(
            tmp_path / "runs",
            "tworoom",
            arm,
            seed,
            corpus,
            _control(OUTCOMES["tworoom"][arm][outcome], "tworoom"),
        )
        for arm in ("visual", "jepax")
    ]


@pytest.fixture()
def lewm(tmp_path):
    """Runs of visual and jepax x 2 seeds on Two-Room and Cube, and random/expert refs.

    Cube seed 1's visual run evaluated other scenario ids (not comparable with jepax)."""
    runs, refs = [], []
    for suite in ("cube", "tworoom"):  # the report orders the rows itself
        corpus = _corpus(tmp_path, suite)
        for arm in ("visual", "jepax"):
            for seed in (0, 1):
                first = 100 if (suite, arm, seed) == ("cube", "visual", 1) else 0
                ctl = _control(OUTCOMES[suite][arm][seed], suite, first_id=first)
                runs.append(_run(tmp_path / "runs", suite, arm, seed, corpus, ctl))
        for planner, rate in (("random", [0, 0, 1] * 4), ("expert", [1] * 12)):
            d = tmp_path / "refs" / f"{suite}-{planner}"
            _write(d / "control.json", _control(rate, suite, planner))
            refs.append(str(d))
    out = tmp_path / "report"
    build_report(runs, refs, out, n_mc=999, family_of=family_of)
    md = (out / "report.md").read_text()
    return md, json.loads((out / "report.json").read_text())


def _section(md: str, title: str) -> str:
    start = md.index(title)
    end = md.find("\n## ", start)
    return md[start : None if end < 0 else end]


def _row(section: str, label: str) -> list[str]:
    line = next(x for x in section.splitlines() if x.startswith(f"| {label} |"))
    return [c.strip() for c in line.strip("|").split("|")][1:]


def _fmt(values, digits=3, scale=1.0) -> str:
    v = np.asarray(values) * scale
    return f"{v.mean():.{digits}f} ± {v.std(ddof=1):.{digits}f}"


def test_table1_numbers_bold_and_agent_footnote(lewm):
    md, _ = lewm
    t1 = _section(md, "Table 1 layout")
    head = next(x for x in t1.splitlines() if x.startswith("| Environment"))
    assert "Relative drift ↓ JEPA-x" in head and "Object-position R² ↑ Visual" in head
    assert head.index("JEPA-x") < head.index("Visual")  # ARM_ORDER
    assert t1.index("| Two-Room |") < t1.index("| OGBench-Cube |")  # the paper's row order
    two = _row(t1, "Two-Room")  # drift jepax, drift visual, R² jepax, R² visual
    assert two[0] == f"**{_fmt(DRIFT['tworoom']['jepax'])}**"  # lowest drift is bold
    assert two[1] == _fmt(DRIFT["tworoom"]["visual"])
    assert two[2] == f"**{_fmt(R2['tworoom']['jepax'])}** †"  # agent position, footnoted
    assert two[3] == f"{_fmt(R2['tworoom']['visual'])} †"
    cube = _row(t1, "OGBench-Cube")
    assert cube[0] == f"**{_fmt(DRIFT['cube']['jepax'])}**"
    assert cube[2] == _fmt(R2["cube"]["jepax"])  # object_pos, and here Visual is best
    assert cube[3] == f"**{_fmt(R2['cube']['visual'])}**"
    assert "† Two-Room" in t1 and "effector_pos" in t1 and "agent" in t1


def test_table2_success_refs_and_bold(lewm):
    md, numbers = lewm
    t2 = _section(md, "Table 2 layout")
    head = next(x for x in t2.splitlines() if x.startswith("| Environment"))
    assert [c.strip() for c in head.strip("|").split("|")] == [
        "Environment",
        "JEPA-x",
        "Visual",
        "Random",
        "Expert",
        "Solved at start",
    ]
    for env, label in (("tworoom", "Two-Room"), ("cube", "OGBench-Cube")):
        row = _row(t2, label)
        rates = {a: [np.mean(o) for o in OUTCOMES[env][a]] for a in ("jepax", "visual")}
        assert row[0] == f"**{_fmt(rates['jepax'], 1, 100)}**"  # jepax is best on both
        assert row[1] == _fmt(rates["visual"], 1, 100)
        assert row[2:4] == ["33.3", "100.0"]  # reference columns of that environment
        assert row[4] == f"{100 * AT_START[env]:.1f}"
        assert numbers["lewm"]["control"][env]["solved_at_start"] == AT_START[env]
        assert numbers["lewm"]["control"][env]["refs"] == {"random": 1 / 3, "expert": 1.0}
        assert numbers["lewm"]["control"][env]["best"] == ["jepax"]
    proto = next(x for x in md.splitlines() if x.startswith("Protocol of Tables 1 and 2"))
    for text in ("singletask", "residual", "30000", "cem", "300 samples × 30", "N = 12"):
        assert text in proto
    assert "goal offset 25" in proto and "budget 50" in proto
    assert "Two-Room, OGBench-Cube" in proto  # one shared protocol line


def test_paired_tests_per_environment(lewm):
    md, numbers = lewm
    paired = numbers["lewm"]["paired"]
    tp = _section(md, "Single-task environments: paired comparisons")
    for env, label in (("tworoom", "Two-Room"), ("cube", "OGBench-Cube")):
        cmp = paired[env]["jepax"][0]
        assert cmp["seed"] == 0
        a, b = OUTCOMES[env]["jepax"][0], OUTCOMES[env]["visual"][0]
        p = mcnemar_exact(np.array(a, bool), np.array(b, bool)).p_value
        assert cmp["mcnemar"]["p_value"] == p
        line = next(x for x in tp.splitlines() if x.startswith(f"| {label} | JEPA-x − Visual | 0"))
        assert f"| {p:.3g} |" in line and "resolution" in line
        assert 0 < cmp["sign_flip"]["p_value"] <= 1 and cmp["sign_flip"]["n_mc"] == 999
    assert paired["tworoom"]["jepax"][1]["seed"] == 1 and "mcnemar" in paired["tworoom"]["jepax"][1]
    assert "not_comparable" in paired["cube"]["jepax"][1]  # scenario sets differ on seed 1
    assert "| OGBench-Cube | JEPA-x − Visual | 1 | not comparable:" in tp


def _header(table: str) -> list[str]:
    return [c.strip() for c in table.splitlines()[0].strip("|").split("|")]


def test_pooled_tests_list_the_seeds_they_pool(lewm):
    """The pooled table's seed column is "seed(s)" and lists the seed ids, never a count."""
    md, numbers = lewm
    tp = _section(md, "## Paired tests over all training seeds")
    table = tp[tp.index("| Environment") :]
    assert _header(table)[:4] == ["Environment", "Comparison", "seed(s)", "difference"]
    assert "| Two-Room | JEPA-x − Visual | 0, 1 |" in tp
    assert "| OGBench-Cube | JEPA-x − Visual | 0, 1 | not comparable:" in tp  # not "[0, 1]"
    assert numbers["paired_pooled"]["tworoom"]["jepax"]["seeds"] == [0, 1]


def test_a_single_seed_3_run_reads_as_seed_3_not_three_seeds(tmp_path):
    """One run per arm, training seed 3: the pooled table says seed(s) 3, and the count
    column of the tabletop table (Table 5 layout) is "n seeds" with 1."""
    room = _corpus(tmp_path, "tworoom")
    runs = _tworoom_pair(tmp_path, room, seed=3, outcome=1)
    table = _corpus(tmp_path, None)
    runs += [_tabletop_run(tmp_path, table, a, 3, x) for a, x in (("visual", 0.36), ("jepax", 0.1))]
    build_report(runs, [], tmp_path / "r", n_mc=99, family_of=family_of)
    md = (tmp_path / "r" / "report.md").read_text()
    tp = _section(md, "## Paired tests over all training seeds")
    rows = [x for x in tp.splitlines() if x.startswith("| ")]
    assert _header(rows[0])[2] == "seed(s)" and "seeds |" not in rows[0]
    cells = {tuple(c.strip() for c in x.strip("|").split("|"))[:3] for x in rows[1:]}
    assert ("Two-Room", "JEPA-x − Visual", "3") in cells
    assert ("tabletop", "JEPA-x − Visual", "3") in cells
    t5 = _section(md, "Table 5 layout")
    head = next(x for x in t5.splitlines() if x.startswith("| Arm"))
    assert _header(head)[5] == "n seeds"
    assert _row(t5, "JEPA-x")[4] == "1" and _row(t5, "Visual")[4] == "1"
    numbers = json.loads((tmp_path / "r" / "report.json").read_text())
    assert numbers["paired_pooled"]["tworoom"]["jepax"]["seeds"] == [3]


def test_baseline_arm_of_the_paired_tests(tmp_path):
    """`baseline=jepax`: every paired test is <arm> − JEPA-x (the same p-values as the default
    JEPA-x − Visual, the difference negated); an arm that is not among the runs is refused."""
    from jepax.errors import UsageError

    corpus = _corpus(tmp_path, "tworoom")
    runs = _tworoom_pair(tmp_path, corpus, seed=0, outcome=0)
    build_report(runs, [], tmp_path / "a", n_mc=999, family_of=family_of)
    build_report(runs, [], tmp_path / "b", n_mc=999, baseline="jepax", family_of=family_of)
    a, b = (json.loads((tmp_path / d / "report.json").read_text()) for d in ("a", "b"))
    baselines = (a["protocol"]["paired_baseline"], b["protocol"]["paired_baseline"])
    assert baselines == ("visual", "jepax")
    va, vb = a["lewm"]["paired"]["tworoom"]["jepax"][0], b["lewm"]["paired"]["tworoom"]["visual"][0]
    assert va["mcnemar"]["p_value"] == vb["mcnemar"]["p_value"]
    assert va["success_a"] - va["success_b"] == -(vb["success_a"] - vb["success_b"])
    md = (tmp_path / "b" / "report.md").read_text()
    assert "| Two-Room | Visual − JEPA-x | 0 |" in md and "(arm : JEPA-x)" in md
    assert "JEPA-x − Visual" not in md
    with pytest.raises(UsageError, match="baseline='regress' is not an arm of these runs"):
        build_report(runs, [], tmp_path / "c", n_mc=99, baseline="regress", family_of=family_of)


def test_report_json_has_every_lewm_number(lewm):
    md, numbers = lewm
    lw = numbers["lewm"]
    assert lw["environments"] == ["tworoom", "cube"]
    for env in ("tworoom", "cube"):
        for arm in ("jepax", "visual"):
            a = lw["probe"][env]["arms"][arm]
            assert a["drift"]["values"] == DRIFT[env][arm] and a["drift"]["seeds"] == [0, 1]
            assert a["drift"]["mean"] == pytest.approx(np.mean(DRIFT[env][arm]))
            assert a["drift"]["sd"] == pytest.approx(np.std(DRIFT[env][arm], ddof=1))
            assert a["r2"]["values"] == R2[env][arm]
            rates = [np.mean(o) for o in OUTCOMES[env][arm]]
            assert lw["control"][env]["arms"][arm]["values"] == pytest.approx(rates)
    assert lw["probe"]["tworoom"]["r2_group"] == "effector_pos"
    assert lw["probe"]["cube"]["r2_group"] == "object_pos"
    assert lw["probe"]["cube"]["best_r2"] == ["visual"]
    assert lw["protocol"]["cube"]["forecast"]["head"] == "residual"
    assert set(lw["protocol"]["cube"]["refs"]) == {"random", "expert"}
    # no tabletop run: the multi-task tables are left out, their numbers are empty
    assert "Table 5 layout" not in md and "Table 4 layout" not in md
    assert numbers["forecast_decode"] == {} and numbers["control"] == {}


def _tabletop_run(root, corpus, arm, seed, drift) -> str:
    d = root / f"tabletop-{arm}-{seed}"
    d.mkdir(parents=True)
    cfg = {"arm": arm, "seed": seed, "preset": "tiny", "data": str(corpus)}
    OmegaConf.save(OmegaConf.create(cfg), d / "config.yaml")
    _write(
        d / "eval" / "forecast.json",
        {
            "drift_mean": drift,
            "raw_mean": 0.5,
            "copy_mean": 1.0,
            "drift_per_h": [drift, drift],
            "protocol": {"protocol": "multitask", "head": "direct"},
        },
    )
    decode = {"r2": {"object_pos": 0.9, "effector_pos": 0.8}, "protocol": {"kind": "decode"}}
    _write(d / "eval" / "decode.json", decode)
    scen = [
        {"id": i, "episode": i, "config": "c", "family": "stacking", "start_row": 0}
        | {"success": bool(i % 2)}
        for i in range(6)
    ]
    ctl = {
        "success": {"overall": 0.5, "stacking": 0.5},
        "scenarios": scen,
        "protocol": {"planner": "zcem", "scenarios": {"per_family": 6}},
    }
    _write(d / "eval" / "control.json", ctl)
    return str(d)


def test_tabletop_only_report_keeps_its_structure(tmp_path):
    corpus = _corpus(tmp_path, None)  # no `suite` key: the tabletop suite
    runs = [_tabletop_run(tmp_path, corpus, a, 0, x) for a, x in (("visual", 0.36), ("jepax", 0.1))]
    build_report(runs, [], tmp_path / "r", n_mc=99, family_of=family_of)
    md = (tmp_path / "r" / "report.md").read_text()
    numbers = json.loads((tmp_path / "r" / "report.json").read_text())
    assert set(numbers) == {
        "forecast_decode",
        "control",
        "paired",
        "figures",
        "protocol",
        "paired_pooled",
        "r2_per_axis",
        "training",  # jepax.eval.report.runs
    }
    assert "Table 5 layout" in md and "Table 4 layout" in md and "## Paired comparisons" in md
    assert "Table 1 layout" not in md and "environments" not in md
    assert numbers["forecast_decode"]["jepax"]["drift"] == [0.1]
    assert [r["suite"] for r in numbers["protocol"]["runs"]] == ["tabletop", "tabletop"]


def test_mixed_report_keeps_the_suites_apart(tmp_path):
    corpus = _corpus(tmp_path, None)
    runs = [_tabletop_run(tmp_path, corpus, "visual", 0, 0.36)]
    room = _corpus(tmp_path, "tworoom")
    for arm in ("visual", "jepax"):
        ctl = _control(OUTCOMES["tworoom"][arm][0], "tworoom")
        runs.append(_run(tmp_path / "runs", "tworoom", arm, 0, room, ctl))
    build_report(runs, [], tmp_path / "r", n_mc=99, family_of=family_of)
    md = (tmp_path / "r" / "report.md").read_text()
    numbers = json.loads((tmp_path / "r" / "report.json").read_text())
    assert numbers["forecast_decode"]["visual"]["drift"] == [0.36]  # tabletop run only
    assert set(numbers["forecast_decode"]) == {"visual"}
    assert numbers["lewm"]["environments"] == ["tworoom"]
    assert numbers["lewm"]["probe"]["tworoom"]["arms"]["visual"]["drift"]["values"] == [0.503]
    for title in ("Table 5 layout", "Table 4 layout", "Table 1 layout", "Table 2 layout"):
        assert title in md
    t2 = _section(md, "Table 2 layout")
    assert "Random" not in t2.splitlines()[2]  # no refs given: no reference columns


def test_run_suite_falls_back_to_the_control_protocol(tmp_path):
    assert run_suite(str(_corpus(tmp_path, "pusht")), None) == "pusht"
    gone = str(tmp_path / "deleted-corpus")
    assert run_suite(gone, {"protocol": {"planner": "cem", "suite": "reacher"}}) == "reacher"
    assert run_suite(gone, {"protocol": {"planner": "cem"}}) == "tabletop"
    assert run_suite(None, None) == "tabletop"


def test_training_table_names_the_environment_of_every_run(lewm):
    """Runs of several environments share arm and seed labels: each row names its
    environment, grouped in the tables' environment order."""
    md, numbers = lewm
    table = _section(md, "Training: budget and convergence")
    rows = [x for x in table.splitlines() if x.startswith("| ")]
    assert rows[0].startswith("| Environment | Arm | seed |")
    assert len(rows[1].split("|")) == len(rows[0].split("|"))  # the separator has the column
    envs = [r.split("|")[1].strip() for r in rows[1:] if not r.startswith("|---")]
    assert envs == ["Two-Room"] * 4 + ["OGBench-Cube"] * 4
    assert [t["suite"] for t in numbers["training"]] == ["tworoom"] * 4 + ["cube"] * 4
