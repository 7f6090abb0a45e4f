"""The report's control ladder: every rung's row with its N and interval, per success reading,
on one corpus / protocol / camera, and each run's control result chosen by name."""

from __future__ import annotations

import json
import shutil

import pytest

from jepax.cli import main

GO = ["scenarios.protocol=goal_offset", "scenarios.goal_offset=3"]


def _control(corpus, out, *overrides):
    main(["control", f"data={corpus}", "preset=smoke", f"out={out}", *overrides])
    return out


@pytest.fixture(scope="module")
def ladder_inputs(smoke_corpus, smoke_run, tmp_path_factory):
    root = tmp_path_factory.mktemp("ladder")
    run = root / "visual"
    shutil.copytree(smoke_run, run)
    _control(smoke_corpus, run / "eval" / "control-goal_offset", "planner=cem", f"run={run}", *GO)
    refs = [_control(smoke_corpus, root / p, f"planner={p}", *GO) for p in ("random", "expert")]
    sim = _control(
        smoke_corpus,
        root / "sim-state",
        "planner=cem",
        "planner.dynamics=sim",
        "planner.cost=state",
        "scenarios.per_family=1",
        "stop_at_success=true",
        *GO,
    )
    return root, run, refs, sim


def test_ladder_rows_carry_n_and_intervals_for_each_reading(ladder_inputs):
    root, run, refs, sim = ladder_inputs
    out = root / "report"
    main(
        [
            "report",
            f"runs=[{run}]",
            f"refs=[{refs[0]},{refs[1]}]",
            f"ladder=[{sim}]",
            "control_result=control-goal_offset",
            f"out={out}",
            "n_mc=200",
        ]
    )
    md = (out / "report.md").read_text()
    assert "## Control ladder: where success is lost" in md and "goal_offset" in md
    numbers = json.loads((out / "report.json").read_text())["ladder"]["rows"]
    order = list(numbers["any"])
    assert order == ["Expert", "sim+state", "model+latent (Visual)", "Random"]
    model = json.loads((run / "eval" / "control-goal_offset" / "control.json").read_text())
    assert numbers["any"]["model+latent (Visual)"]["pooled"]["n"] == len(model["scenarios"])
    assert numbers["any"]["sim+state"]["pooled"]["n"] < len(model["scenarios"])  # a prefix
    # the sim rung stopped at its first success: no `end` reading for it, but the others have one
    assert "sim+state" not in numbers["end"] and "Expert" in numbers["end"]
    for reading in numbers.values():
        for row in reading.values():
            lo, hi = row["pooled"]["ci95"]
            assert 0 <= lo <= row["pooled"]["rate"] <= hi <= 1
    # the Table-4 control column is the chosen control result of the run
    assert json.loads((out / "report.json").read_text())["control"]


def test_a_ladder_row_of_another_protocol_is_refused(ladder_inputs, smoke_corpus):
    root, run, refs, _ = ladder_inputs
    other = _control(smoke_corpus, root / "random-subtask", "planner=random")
    with pytest.raises(SystemExit) as e:
        main(
            [
                "report",
                f"runs=[{run}]",
                f"ladder=[{other}]",
                "control_result=control-goal_offset",
                f"out={root / 'bad'}",
                "n_mc=200",
            ]
        )
    msg = str(e.value.code)
    assert "\n" not in msg.strip() and "scenarios.protocol" in msg, msg
    assert not (root / "bad" / "report.md").exists()
