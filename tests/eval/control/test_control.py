"""Scenario sampling, restore, `jepax control` and `jepax stats` end to end on smoke data."""

import json
from collections import Counter

import h5py
import numpy as np

from jepax.cli import main
from jepax.data.corpus import read_manifest
from jepax.envs.tabletop.env import TabletopEnv
from jepax.envs.tabletop.scenarios import sample_scenarios, segments
from jepax.envs.tabletop.tasks import get_config


def test_segments():
    assert segments(np.array([0, 0, 3, 3, 3, 0])) == [(0, 0, 2), (3, 2, 5), (0, 5, 6)]


def test_scenarios_are_stratified_and_reproducible(smoke_corpus):
    a = sample_scenarios(smoke_corpus, per_family=3, seed=0, split="train")
    b = sample_scenarios(smoke_corpus, per_family=3, seed=0, split="train")
    assert a == b, "the same seed gives every method the same scenarios"
    fams = Counter(s.family for s in a)
    assert set(fams) == {"grasping", "placement", "pushing", "stacking"}
    assert all(n <= 3 for n in fams.values())
    m = read_manifest(smoke_corpus)
    train = set(m["splits"]["train"])
    for s in a:
        assert s.episode in train and s.start_row < s.goal_row and s.budget_rows >= 2
        assert m["episodes"][s.episode]["config"] == s.config
    c = sample_scenarios(smoke_corpus, per_family=3, seed=1, split="train")
    assert [s.id for s in c] == [s.id for s in a]


def test_restoring_a_scenario_reproduces_its_frame(smoke_corpus):
    m = read_manifest(smoke_corpus)
    sc = sample_scenarios(smoke_corpus, per_family=1, seed=0, split="train")[-1]
    e = m["episodes"][sc.episode]
    env = TabletopEnv(get_config(sc.config).asset_names, image_size=m["image_size"])
    with h5py.File(smoke_corpus / m["shards"][e["shard"]]["file"], "r") as h:
        env.set_state(h["sim_state"][e["offset"] + sc.start_row])
        np.testing.assert_array_equal(env.render(), h["pixels"][e["offset"] + sc.start_row])
    env.close()


def _control(tmp_path, name, *extra):
    out = tmp_path / name
    main(["control", *extra, "preset=smoke", "scenarios.split=train", f"out={out}"])
    return json.loads((out / "control.json").read_text()), out


def test_control_end_to_end(smoke_corpus, smoke_run, smoke_prior, tmp_path):
    z, zdir = _control(
        tmp_path,
        "zcem",
        f"run={smoke_run}",
        f"data={smoke_corpus}",
        "planner=zcem",
        f"planner.prior={smoke_prior}",
        "videos=1",
    )
    n = len(sample_scenarios(smoke_corpus, per_family=2, seed=0, split="train"))
    assert z["n_scenarios"] == n and 0.0 <= z["success"]["overall"] <= 1.0
    assert set(z["success"]) == {"overall", "grasping", "placement", "pushing", "stacking"}
    assert all(s["plans"] >= 1 for s in z["scenarios"]) and z["median_plan_s"] > 0
    assert z["protocol"]["planner_settings"]["search"]["samples"] == 16
    assert len(list((zdir / "videos").glob("*.gif"))) == 1
    c, _ = _control(tmp_path, "cem", f"run={smoke_run}", f"data={smoke_corpus}", "planner=cem")
    e, edir = _control(tmp_path, "expert", f"data={smoke_corpus}", "planner=expert")
    assert e["success"]["overall"] == 1.0, "exact replay of the expert's own segment succeeds"
    r, rdir = _control(tmp_path, "random", f"data={smoke_corpus}", "planner=random")
    assert [s["id"] for s in r["scenarios"]] == [s["id"] for s in z["scenarios"]]
    main(
        [
            "stats",
            f"a={edir}",
            f"b={rdir}",
            f"out={tmp_path / 'st'}",
            "n_mc=2000",
            "rollouts=1",
            "labels=[expert,random]",
        ]
    )
    res = json.loads((tmp_path / "st" / "stats.json").read_text())
    st = res["comparisons"]
    assert st["all"]["success_a"] == 1.0 and st["all"]["mcnemar"]["n"] == n
    paired = res["paired_rollouts"]
    lost = {s["family"] for s in r["scenarios"] if not s["success"]}
    assert set(paired["figures"]) == lost, "one figure per family where random failed"
    assert all(row["reproduced"] for row in paired["scenarios"]), "re-runs reproduce outcomes"
    assert all((tmp_path / "st" / f"paired_{f}.png").exists() for f in lost)
    assert c["n_scenarios"] == n


def test_probe_latents_end_to_end(smoke_corpus, smoke_run, tmp_path):
    from jepax.eval.probes.latents import load_latents

    out = tmp_path / "lat.npz"
    main(["probe", "latents", f"run={smoke_run}", f"data={smoke_corpus}", f"out={out}"])
    lat = load_latents(out)
    m = read_manifest(smoke_corpus)
    ids = sorted(m["splits"]["train"] + m["splits"]["test"])
    assert lat.n == sum(m["episodes"][i]["length"] for i in ids)
    assert lat.target.shape == (lat.n, 15) and set(lat.target_groups) == {
        "object_pos",
        "object_rot",
        "effector_pos",
    }
    assert json.loads(out.with_suffix(".json").read_text())["rows"] == lat.n
    main(
        [
            "probe",
            "forecast",
            f"latents={out}",
            "preset=smoke",
            "probe.horizon=3",
            f"out={tmp_path / 'f'}",
        ]
    )
    assert "drift_mean" in json.loads((tmp_path / "f" / "forecast.json").read_text())
