"""`jepax probe <kind>` end to end on a small synthetic latents file (smoke preset)."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import numpy as np
import pytest

from jepax.cli import compose, main
from jepax.eval.probes.latents import save_latents


@pytest.fixture(scope="module")
def latents_file(tmp_path_factory, make_linear):
    d = make_linear(episodes=24, length=20, dim=6)
    w = np.random.default_rng(0).normal(size=(6, 5))
    target = d["z"] @ w
    path = tmp_path_factory.mktemp("latents") / "z.npz"
    return save_latents(
        path,
        d["z"],
        d["action"],
        d["episode"],
        target=target,
        target_groups={"obj_pos": [0, 1, 2], "ee_pos": [3, 4]},
    )


def _read(path):
    return json.loads(path.read_text())


def test_probe_forecast(latents_file, tmp_path, capsys):
    main(
        [
            "probe",
            "forecast",
            f"latents={latents_file}",
            f"out={tmp_path}",
            "preset=smoke",
            "probe.steps=20",
            "probe.protocol=singletask",
            "probe.seeds=[0,1]",
        ]
    )
    r = _read(tmp_path / "forecast.json")
    assert {"drift_mean", "drift_per_h", "raw_mean", "copy_mean", "protocol"} <= set(r)
    p = r["protocol"]
    assert len(r["drift_per_h"]) == p["horizon"] == 5 and p["seeds"] == [0, 1]
    assert (p["head"], p["steps"], p["batch"], p["cosine"]) == ("residual", 20, 128, False)
    assert p["split"]["source"] == "drawn" and p["split"]["eval_episodes"] == 5
    assert "drift_mean" in capsys.readouterr().out


def test_probe_decode(latents_file, tmp_path):
    main(["probe", "decode", f"latents={latents_file}", f"out={tmp_path}", "preset=smoke"])
    r = _read(tmp_path / "decode.json")
    assert set(r["r2"]) == {"obj_pos", "ee_pos"} and r["protocol"]["steps"] == 100
    assert r["protocol"]["batch"] == 128 and "horizon" not in r["protocol"]


def test_probe_rank(latents_file, tmp_path):
    main(
        [
            "probe",
            "rank",
            f"latents={latents_file}",
            f"out={tmp_path}",
            "preset=smoke",
            "probe.steps=10",
            "rank.ks=[57,3]",
        ]
    )
    r = _read(tmp_path / "rank.json")
    assert [row["projection"] for row in r["rows"]] == ["native", "k=3"]
    assert r["skipped"][0]["k"] == 57 and r["protocol"]["ks"] == [57, 3]


def test_the_default_preset_and_the_paper_protocol_and_bad_arguments_fail(latents_file):
    from jepax.conf import DEFAULT_PRESET

    assert compose("probe", ["kind=forecast"]).preset == DEFAULT_PRESET  # as every command
    cfg = compose("probe", ["kind=forecast", "preset=paper"])
    assert cfg.preset == "paper" and cfg.probe.steps is None and cfg.probe.width == 512
    with pytest.raises(SystemExit, match="bad arguments"):
        compose("probe", ["probe.stepz=3"])
    with pytest.raises(SystemExit, match="unknown probe 'imagin'"):
        main(["probe", "imagin", f"latents={latents_file}"])
    with pytest.raises(SystemExit, match="no such latents file"):
        main(["probe", "forecast", "latents=/nonexistent.npz", "preset=smoke"])


def test_probe_subprocess(latents_file, tmp_path):
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    res = subprocess.run(
        [
            sys.executable,
            "-m",
            "jepax.cli",
            "probe",
            "forecast",
            f"latents={latents_file}",
            f"out={tmp_path}",
            "preset=smoke",
            "probe.steps=5",
        ],
        capture_output=True,
        text=True,
        env=env,
        timeout=120,
    )
    assert res.returncode == 0, res.stderr
    assert (tmp_path / "forecast.json").is_file()
