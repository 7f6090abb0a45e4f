"""scripts/tables12.sh: its budget ladder against a stand-in for the jepax command (fast), and
end to end at the smoke preset (slow: a few minutes)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

# A stand-in for the jepax command: logs each call, writes what the script reads (a corpus
# manifest, a sweep's report.json in which a budget converges from CONVERGES_AT steps on).
FAKE_JEPAX = """
import json, os, sys
from pathlib import Path
cmd, *kv = sys.argv[1:]
args = dict(a.split("=", 1) for a in kv)
with open(os.environ["FAKE_LOG"], "a") as f:
    f.write(json.dumps([cmd, args]) + "\\n")
out = Path(args["out"])
if cmd == "collect":
    out.mkdir(parents=True)
    (out / "manifest.json").write_text("{}")
else:
    report = out if cmd == "report" else out / "report"
    report.mkdir(parents=True, exist_ok=True)
    steps = json.loads(args.get("steps", "[]"))
    at = int(os.environ["CONVERGES_AT"])
    training = [{"steps": n, "arm": arm, "converged": n >= at} for n in steps
                for arm in ("visual", "jepax")]
    (report / "report.json").write_text(json.dumps({"training": training}))
    (report / "report.md").write_text("")
"""


def _ladder_run(tmp_path, converges_at: int, **extra: str) -> tuple[list, str]:
    """Run the script on one environment with the stand-in; (its jepax calls, stdout)."""
    tmp_path.mkdir(parents=True, exist_ok=True)
    fake = tmp_path / "fake_jepax"
    fake.write_text(f"#!{sys.executable}\n{FAKE_JEPAX}")
    fake.chmod(0o755)
    log = tmp_path / "calls.jsonl"
    env = {
        **os.environ,
        "OUT": str(tmp_path / "out"),
        "JEPAX": str(fake),
        "PYTHON": sys.executable,
        "ENVS": "reacher",
        "FAKE_LOG": str(log),
        "CONVERGES_AT": str(converges_at),
        **extra,
    }
    script = ROOT / "scripts" / "tables12.sh"
    r = subprocess.run(["bash", str(script)], env=env, check=True, capture_output=True, text=True)
    return [json.loads(line) for line in log.read_text().splitlines()], r.stdout + r.stderr


def _sweeps(calls: list) -> list[tuple[str, str]]:
    return [(Path(a["out"]).name, a["steps"]) for c, a in calls if c == "sweep"]


def test_budget_ladder_doubles_until_every_run_converges(tmp_path):
    calls, out = _ladder_run(tmp_path, converges_at=5472)
    assert _sweeps(calls) == [
        ("budget", "[1368]"),
        ("budget", "[1368,2736]"),
        ("budget", "[1368,2736,5472]"),
        ("arms", "[5472]"),
    ]
    assert "budget reacher: 5472 optimizer steps" in out
    assert [c for c, _ in calls] == ["collect", "sweep", "sweep", "sweep", "sweep", "report"]


def test_budget_ladder_stops_at_max_steps_with_a_warning(tmp_path):
    calls, out = _ladder_run(tmp_path, converges_at=10**9, MAX_STEPS="5472")
    assert _sweeps(calls)[-2:] == [("budget", "[1368,2736,5472]"), ("arms", "[5472]")]
    assert "no budget of [1368,2736,5472] converges every run; using 5472" in out


def test_fixed_budgets_and_a_given_budget_are_not_extended(tmp_path):
    calls, out = _ladder_run(tmp_path / "a", converges_at=10**9, BUDGETS="[100,200]")
    assert _sweeps(calls) == [("budget", "[100,200]"), ("arms", "[200]")]
    assert "using 200" in out
    calls, _ = _ladder_run(tmp_path / "b", converges_at=200, BUDGETS="[100,200,400]")
    assert _sweeps(calls) == [("budget", "[100,200,400]"), ("arms", "[200]")]
    calls, _ = _ladder_run(tmp_path / "c", converges_at=1, STEPS_REACHER="21888")
    assert _sweeps(calls) == [("arms", "[21888]")]


@pytest.mark.slow
def test_tables12_script_chooses_a_budget_sweeps_both_corpora_and_resumes(tmp_path):
    env = {
        **os.environ,
        "PRESET": "smoke",
        "OUT": str(tmp_path),
        "JEPAX": str(Path(sys.executable).with_name("jepax")),
        "PYTHON": sys.executable,
        "ENVS": "tworoom",
        "SEEDS": "[0]",
        "ARMS": "[visual,jepax]",
    }
    script = ROOT / "scripts" / "tables12.sh"
    r = subprocess.run(["bash", str(script)], env=env, check=True, capture_output=True, text=True)
    for name, seed in (("tworoom", 0), ("tworoom-d1", 1)):
        manifest = json.loads((tmp_path / name / "corpus" / "manifest.json").read_text())
        assert manifest["seed"] == seed
        budget = json.loads((tmp_path / name / "budget" / "report" / "report.json").read_text())
        # the budget is chosen with the control test: every budget's runs controlled, snapshots too
        assert all(t["control"]["settled"] is not None for t in budget["training"])
        chosen = int(r.stdout.split(f"budget {name}: ")[1].split()[0])
        # the ladder doubles from 2 and stops at the first budget where every run converged,
        # else at MAX_STEPS (4 at the smoke preset)
        first_ok = all(t["converged"] for t in budget["training"] if t["steps"] == 2)
        assert sorted({t["steps"] for t in budget["training"]}) == ([2] if first_ok else [2, 4])
        assert chosen == (2 if first_ok else 4)
        arms = json.loads((tmp_path / name / "arms" / "report" / "report.json").read_text())
        assert {(t["arm"], t["steps"]) for t in arms["training"]} == {
            ("visual", chosen),
            ("jepax", chosen),
        }
    # the report over every environment: data seed 0's runs at its chosen budget
    chosen = int(r.stdout.split("budget tworoom: ")[1].split()[0])
    every = json.loads((tmp_path / "report" / "report.json").read_text())
    assert sorted(t["dir"] for t in every["training"]) == [
        str(tmp_path / "tworoom" / "arms" / "runs" / f"{arm}_seed0_steps{chosen}")
        for arm in ("jepax", "visual")
    ]
    assert set(every["lewm"]["control"]["tworoom"]["refs"]) == {"random", "expert"}
    # a second run finds every stage finished and changes nothing
    before = {p: p.stat().st_mtime for p in tmp_path.rglob("control.json")}
    subprocess.run(["bash", str(script)], env=env, check=True, capture_output=True)
    assert {p: p.stat().st_mtime for p in tmp_path.rglob("control.json")} == before
