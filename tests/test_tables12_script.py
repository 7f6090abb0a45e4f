"""scripts/tables12.sh end to end at the smoke preset (slow: a few minutes)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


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
        assert {t["steps"] for t in budget["training"]} == {2, 4}
        # the budget is chosen with the control test: every budget's runs controlled, snapshots too
        assert all(t["control"]["settled"] is not None for t in budget["training"])
        chosen = int(r.stdout.split(f"budget {name}: ")[1].split()[0])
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
