"""Gymnasium's Pusher-v5 as a third-party suite (`jepax.envs.pusher`), the worked example."""

import json
import re
from pathlib import Path

import h5py
import numpy as np
import pytest

from jepax.envs.pusher import PusherEnv
from jepax.envs.suites import suite_named

REPO = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def env():
    e = PusherEnv(image_size=32, seed=0)
    yield e
    e.close()


def test_reset_step_frame_and_state_shapes(env):
    env.reset(3)
    assert env.frame().shape == (32, 32, 3) and env.frame().dtype == np.uint8
    assert env.frame().std() > 0  # a rendered scene, not a blank image
    s0 = env.sim_state()
    assert s0.shape == (22,) and s0.dtype == np.float64
    assert isinstance(env.step(np.zeros(7)), bool)
    cols = env.columns()
    shapes = {k: v.shape for k, v in cols.items()}
    assert shapes == {
        "qpos": (11,),
        "qvel": (11,),
        "puck_pos": (3,),
        "puck_rot": (9,),
        "puck_size": (2,),
        "tip_pos": (3,),
        "tip_rot": (9,),
    }
    env.reset(3)
    np.testing.assert_array_equal(env.sim_state(), s0)  # the layout is a function of the seed
    env.reset(4)
    assert np.abs(env.sim_state() - s0).max() > 1e-3


def test_restore_returns_to_a_recorded_state(env):
    env.reset(5)
    policy = env.make_policy("random", np.random.default_rng(0), 0.0)
    for _ in range(5):
        env.step(policy())
    s, frame = env.sim_state(), env.frame()
    for _ in range(5):
        env.step(policy())
    env.restore(s)
    np.testing.assert_allclose(env.sim_state(), s)
    np.testing.assert_array_equal(env.frame(), frame)
    with pytest.raises(ValueError, match=r"pusher sim_state must have shape \(22,\)"):
        env.restore(np.zeros(4))


def test_privileged_state_is_the_puck_and_the_fingertip(env):
    env.reset(6)
    rows = [env.columns()]
    env.step(np.ones(7))
    rows.append(env.columns())
    p = suite_named("pusher").privileged(rows)
    k = p["slot_mask"].shape[0]
    assert p["obj_pos"].shape == (2, k, 3) and p["obj_rot"].shape == (2, k, 9)
    assert p["ee_pos"].shape == (2, 3) and p["ee_rot"].shape == (2, 9)
    assert p["ee_open"].shape == (2, 1) and not p["ee_open"].any()
    assert p["slot_mask"].tolist() == [True] + [False] * (k - 1)
    np.testing.assert_allclose(p["obj_pos"][1, 0], env.u.data.body("object").xpos, atol=1e-6)
    np.testing.assert_allclose(p["ee_pos"][1], env.u.data.body("tips_arm").xpos, atol=1e-6)
    np.testing.assert_allclose(p["obj_rot"][0, 0], np.eye(3).reshape(9), atol=1e-6)
    np.testing.assert_allclose(p["obj_extent"][0], [0.05, 0.05, 0.05])  # pusher.xml's puck
    assert np.isfinite(p["obj_geom"][0]).all() and np.abs(p["obj_geom"][0]).sum() > 0
    assert not p["obj_geom"][1:].any() and not p["obj_extent"][1:].any()
    assert p["sim_state"].shape == (2, 22)
    np.testing.assert_allclose(p["sim_state"][1], env.sim_state())


def test_success_is_the_puck_within_the_goal_radius(env):
    env.reset(7)
    here = env.sim_state()
    env.set_goal(here)
    assert env.success()
    moved = here.copy()
    moved[7] += 2 * env.goal_radius  # obj_slidey: the goal puck position 2 radii away
    env.set_goal(moved)
    assert not env.success()
    env.reset(7)  # collection: the goal is the red disc, which reset places apart
    assert not env.success()


def test_the_scripted_pusher_reaches_the_goal_on_most_seeds():
    e = PusherEnv(image_size=32)
    try:
        reached = 0
        for seed in range(10):
            e.reset(seed)
            policy = e.make_policy("expert", np.random.default_rng(seed), noise=0.1)
            reached += any(e.step(policy()) for _ in range(200))
    finally:
        e.close()
    assert reached >= 6, reached  # 7 of these 10 as measured


def test_unknown_policy():
    e = PusherEnv(image_size=32)
    try:
        with pytest.raises(ValueError, match="pusher policies are"):
            e.make_policy("oracle", np.random.default_rng(0), 0.0)
    finally:
        e.close()


def test_collect_smoke(tmp_path):
    from jepax.cli import main
    from jepax.data.corpus import read_manifest, validate_shard

    out = tmp_path / "pusher"
    main(["collect", "suite=pusher", "preset=smoke", f"out={out}"])
    m = read_manifest(out)
    assert m["suite"] == "pusher" and m["configs"] == ["pusher"]
    assert m["action"] == {"dim": 7, "frameskip": 5, "chunk_dim": 35}
    assert m["counts"]["episodes"] == 6 and m["image_size"] == 32
    assert json.loads((out / "collect_config.json").read_text())["policy"] == "expert"
    info = validate_shard(out / m["shards"][0]["file"])
    assert info["env"] == "pusher" and info["group"] == "pusher"
    e = m["episodes"][0]
    with h5py.File(out / m["shards"][e["shard"]]["file"], "r") as h:
        r = slice(e["offset"], e["offset"] + e["length"])
        pixels, action, sim = h["pixels"][r], h["action"][r], h["sim_state"][r]
        assert h["slot_mask"][e["index"]].tolist()[0]
    assert pixels.shape == (e["length"], 32, 32, 3) and action.shape == (e["length"], 35)
    # the recorded chunks lead from each row to the next
    sim_env = PusherEnv(image_size=32)
    try:
        sim_env.reset(e["seed"])
        for chunk in action[:3]:
            for a in chunk.reshape(5, 7):
                sim_env.step(a)
        np.testing.assert_allclose(sim_env.sim_state(), sim[3], rtol=1e-5, atol=1e-5)
    finally:
        sim_env.close()


def test_the_pusher_module_is_the_only_place_that_names_it():
    """Adding the environment was one module and its registration line: nothing else under
    src/ mentions it."""
    src = REPO / "src" / "jepax"
    hits = [
        f"{p.relative_to(src)}:{n}"
        for p in sorted(src.rglob("*"))
        if p.is_file() and p.suffix in (".py", ".yaml", ".yml", ".json", ".txt", ".md", ".toml")
        for n, line in enumerate(p.read_text().splitlines(), 1)
        if re.search("pusher", line, re.IGNORECASE) and p.name != "pusher.py"
    ]
    line = (src / "envs" / "suites.py").read_text().splitlines()[int(hits[0].split(":")[1]) - 1]
    assert len(hits) == 1 and hits[0].startswith("envs/suites.py:"), hits
    assert line.strip() == '"pusher": "jepax.envs.pusher:JEPAX_SUITES",'  # in REGISTRY
    pyproject = (REPO / "pyproject.toml").read_text()
    assert not re.search("pusher", pyproject, re.IGNORECASE)


@pytest.mark.slow
def test_pusher_demo_end_to_end(tmp_path, monkeypatch):
    """`jepax demo suite=pusher preset=smoke`: collect, train, probes, control with LeWM's
    protocol, references, report, with no Pusher-specific code outside its module."""
    from jepax.cli import main

    monkeypatch.delenv("JEPAX_DEBUG", raising=False)
    main(["demo", "suite=pusher", "preset=smoke", f"out={tmp_path}", "steps=3"])
    for arm in ("visual", "jepax"):
        ev = tmp_path / "runs" / arm / "eval"
        f = json.loads((ev / "forecast.json").read_text())
        assert f["protocol"]["protocol"] == "singletask"
        assert "object_pos" in json.loads((ev / "decode.json").read_text())["r2"]
        c = json.loads((ev / "control.json").read_text())
        assert c["protocol"]["suite"] == "pusher" and c["protocol"]["planner"] == "cem"
    md = (tmp_path / "report" / "report.md").read_text()
    assert "Table 1 layout" in md and "| Pusher |" in md and "Table 5 layout" not in md
