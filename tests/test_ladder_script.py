"""scripts/tabletop_ladder.sh end to end at the smoke preset (slow: a few minutes)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.slow
def test_ladder_script_runs_every_rung_and_resumes(tmp_path):
    jepax = Path(sys.executable).with_name("jepax")
    env = {
        **os.environ,
        "PRESET": "smoke",
        "OUT": str(tmp_path),
        "JEPAX": str(jepax),
        "SEEDS": "[0]",
    }
    script = ROOT / "scripts" / "tabletop_ladder.sh"
    subprocess.run(["bash", str(script)], env=env, check=True, capture_output=True, timeout=1800)
    for proto in ("goal_offset", "subtask"):
        report = json.loads((tmp_path / f"report-{proto}" / "report.json").read_text())
        rows = report["ladder"]["rows"]["any"]
        assert {"Expert", "Random", "sim+state"} <= set(rows), rows.keys()
        assert any(k.startswith("model+latent") for k in rows)
    # a second run finds every step finished and changes nothing
    before = {p: p.stat().st_mtime for p in tmp_path.rglob("control.json")}
    subprocess.run(["bash", str(script)], env=env, check=True, capture_output=True, timeout=1800)
    assert {p: p.stat().st_mtime for p in tmp_path.rglob("control.json")} == before
