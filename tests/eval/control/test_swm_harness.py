"""`jepax control harness=swm`: LeWM's protocol inside stable-worldmodel 0.1.1's own `World`,
against jepax's own loop on the same scenarios (`jepax.eval.control.swm_harness`)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from jepax.cli import main
from jepax.envs.lewm.swm import swm_available
from jepax.errors import UsageError

ROOT = Path(__file__).resolve().parents[3]


@pytest.fixture(scope="module")
def tworoom_run(tmp_path_factory):
    ok, why = swm_available()
    if not ok:
        pytest.skip(why)
    base = tmp_path_factory.mktemp("swm_harness")
    corpus, run = base / "tw", base / "run"
    main(["collect", "suite=tworoom", "preset=smoke", f"out={corpus}", "episodes=12"])
    main(["train", "arm=visual", f"data={corpus}", "preset=smoke", f"out={run}", "train.epochs=1"])
    return corpus, run


def test_swm_reads_a_jepax_corpus_unchanged(tworoom_run):
    """swm's own HDF5Dataset over the shards gives every episode's rows as jepax stores them."""
    import h5py

    from jepax.data.corpus import open_corpus
    from jepax.envs.lewm.swm import load_swm_harness
    from jepax.eval.control.swm_harness import close_swm_dataset, swm_dataset

    corpus, _ = tworoom_run
    m = open_corpus(corpus)
    dataset, index = swm_dataset(corpus, m, load_swm_harness())
    assert sorted(index.values()) == list(range(len(m["episodes"])))
    swm_rows = {}
    for i, e in enumerate(m["episodes"]):
        (chunk,) = dataset.load_chunk(np.array([index[i]]), np.array([0]), np.array([e["length"]]))
        swm_rows[i] = chunk
    close_swm_dataset(dataset)  # an ordinary open of a shard swm holds open is refused
    for i, e in enumerate(m["episodes"]):
        with h5py.File(corpus / m["shards"][e["shard"]]["file"]) as h:
            rows = slice(e["offset"], e["offset"] + e["length"])
            pixels = swm_rows[i]["pixels"].permute(0, 2, 3, 1)  # swm hands frames channel-first
            np.testing.assert_array_equal(pixels, h["pixels"][rows])
            np.testing.assert_array_equal(swm_rows[i]["sim_state"], h["sim_state"][rows])


def test_both_harnesses_draw_the_same_scenarios_and_mostly_the_same_trajectories(
    tworoom_run, tmp_path, capsys
):
    """Same scenarios; each scenario's whole trajectory (its final state) agrees where the two
    cost implementations rank the candidates alike. The smoke model's costs are nearly flat
    (ties to 1e-7 between candidates), the worst case for the ~6e-7 rounding difference between
    swm's LeWM rollout and jepax's; a wrong frame, goal, seed, action layout or restore would
    make every trajectory differ."""
    corpus, run = tworoom_run
    args = [f"run={run}", f"data={corpus}", "planner=cem_lewm", "history=1", "scenarios.n=6"]
    out = {}
    for harness in ("jepax", "swm"):
        main(["control", *args, f"harness={harness}", f"out={tmp_path / harness}"])
        out[harness] = json.loads((tmp_path / harness / "control.json").read_text())
    assert "solve time" not in capsys.readouterr().out  # swm's per-plan prints are swallowed
    a, b = out["jepax"]["scenarios"], out["swm"]["scenarios"]
    keys = ("id", "episode", "start_row", "goal_row", "budget_rows")
    assert [[s[k] for k in keys] for s in a] == [[s[k] for k in keys] for s in b]
    assert out["swm"]["protocol"]["harness"] == "swm"
    assert out["swm"]["protocol"]["swm"]["plan_config"]["action_block"] == 5
    assert "solved_at_start" not in out["swm"]  # swm does not test the start state
    same = 0
    for x, y in zip(a, b, strict=True):
        if x["success"] or y["success"]:
            same += x["success_step"] == y["success_step"]
        else:
            assert y["steps"] == 50  # the whole budget, in env steps
            same += np.array_equal(x["final_state"], y["final_state"])
    assert same >= len(a) // 2, (same, a, b)

    sys.path.insert(0, str(ROOT / "benchmarks"))
    try:
        from swm_harness import compare
    finally:
        sys.path.pop(0)
    agreement = compare(a, b)
    assert agreement["same_trajectory"] == same and agreement["n"] == 6


@pytest.mark.parametrize("suite", ["tworoom", "pusht", "cube", "reacher"])
def test_swm_callables_restore_what_the_adapter_restores(suite, tmp_path):
    """An env made, reset and restored by swm's `World.evaluate` (its gym.make, its unseeded
    reset, its dataset rows and its `_apply_callables` of `swm_callables`) is in the state the
    adapter's reset / restore / set_goal give, and stays there step for step: the same state
    bit for bit, the same frames, the same success flag."""
    ok, why = swm_available()
    if not ok:
        pytest.skip(why)
    import gymnasium as gym

    from jepax.data.corpus import open_corpus
    from jepax.envs.lewm import make_env
    from jepax.envs.lewm.swm import SWMUnavailable, load_swm_harness
    from jepax.envs.scenarios import Scenario
    from jepax.eval.control.single_task import start_and_goal_states
    from jepax.eval.control.swm_harness import _frame_wrapper, close_swm_dataset, swm_dataset

    corpus = tmp_path / suite
    try:
        main(["collect", f"suite={suite}", "preset=smoke", f"out={corpus}", "episodes=3"])
    except SWMUnavailable as e:  # ogbench / dm_control missing
        pytest.skip(str(e))
    m = open_corpus(corpus)
    sc = Scenario(id=0, episode=0, config="", family="", start_row=2, goal_row=5, budget_rows=10)
    start, goal = start_and_goal_states(corpus, m, sc)
    adapter = make_env(suite, image_size=m["image_size"], seed=0)
    trace = {"steps": 0, "success_step": None, "final_state": None}
    world_env = _frame_wrapper(adapter, trace)(
        gym.make(
            adapter.gym_id,
            render_mode="rgb_array",
            disable_env_checker=True,
            max_episode_steps=50,
            **adapter.swm_make_kwargs(),
        )
    )
    swm = load_swm_harness()
    world = sys.modules[swm.World.__module__]  # swm's world.py: its evaluate's helpers
    dataset, index = swm_dataset(corpus, m, swm, adapter.swm_keys)
    try:
        init, goal_cols = world._extract_init_goal(dataset, [index[0]], [2], 3)[:2]
    finally:
        close_swm_dataset(dataset)
    try:
        world_env.reset()  # unseeded, as World.evaluate resets first
        rows = {k: v[0] for k, v in {**init, **goal_cols}.items()}
        world._apply_callables(world_env.unwrapped, adapter.swm_callables(7, goal), rows)
        adapter.reset(7)
        adapter.restore(start)
        adapter.set_goal(goal)
        u = world_env.unwrapped
        np.testing.assert_array_equal(adapter.state_of(u), adapter.sim_state())
        rng = np.random.default_rng(0)
        for _ in range(3):
            a = rng.uniform(-1, 1, adapter.action_dim).astype(np.float32)  # as swm hands them
            done = world_env.step(a)[2]
            assert done == adapter.step(a)
            np.testing.assert_array_equal(adapter.state_of(u), adapter.sim_state())
            np.testing.assert_array_equal(world_env.render(), adapter.frame())
        assert trace["steps"] == 3
    finally:
        world_env.close()
        adapter.close()


@pytest.mark.parametrize(
    "suite", ["reacher", pytest.param("cube", marks=pytest.mark.slow)]
)  # cube: ~3 min (its env steps at ~40/s)
def test_mujoco_envs_run_in_swm_harness_end_to_end(suite, tmp_path):
    """Reacher and Cube in swm's `World` through `jepax control harness=swm`: the same
    scenarios as jepax's loop, a record per scenario from swm's outcome (success iff a first
    success step), their state read back from swm's env, and swm's EGL renderer closed with
    its env (the process exits without an EGL error)."""
    ok, why = swm_available()
    if not ok:
        pytest.skip(why)
    from jepax.envs.lewm.swm import SWMUnavailable

    corpus, run = tmp_path / "data", tmp_path / "run"
    try:
        main(["collect", f"suite={suite}", "preset=smoke", f"out={corpus}"])
    except SWMUnavailable as e:
        pytest.skip(str(e))
    main(["train", "arm=visual", f"data={corpus}", "preset=smoke", f"out={run}", "train.epochs=1"])
    args = [f"run={run}", f"data={corpus}", "planner=cem_lewm", "history=1", "scenarios.n=3"]
    out = {}
    for harness in ("jepax", "swm"):
        r = subprocess.run(
            [sys.executable, "-m", "jepax", "control", *args, f"harness={harness}",
             f"out={tmp_path / harness}"],
            capture_output=True, text=True, cwd=ROOT,
        )  # fmt: skip
        assert r.returncode == 0, r.stderr[-2000:]
        assert "EGLError" not in r.stderr and "Traceback" not in r.stderr
        out[harness] = json.loads((tmp_path / harness / "control.json").read_text())
    a, b = out["jepax"]["scenarios"], out["swm"]["scenarios"]
    keys = ("id", "episode", "start_row", "goal_row", "budget_rows")
    assert [[s[k] for k in keys] for s in a] == [[s[k] for k in keys] for s in b]
    assert out["swm"]["protocol"]["harness"] == "swm"
    width = len(a[0]["final_state"])
    for y in b:
        assert (y["success_step"] is not None) == y["success"]
        assert 1 <= y["steps"] <= 50 and len(y["final_state"]) == width
        assert y["success"] or y["steps"] == 50


def _adapter(name="cube"):
    return SimpleNamespace(name=name)


def _cfg(**kw):
    planner = SimpleNamespace(
        name="cem", prior=None, search=SimpleNamespace(select="mean", clip=False)
    )
    base = dict(planner=planner, history=1, run="r")
    base.update(kw)
    return SimpleNamespace(**base)


def test_what_swm_cannot_run_is_refused_in_one_line():
    from jepax.envs.lewm.tworoom import TwoRoomEnv
    from jepax.eval.control.swm_harness import check_swm_harness

    tworoom = TwoRoomEnv.__new__(TwoRoomEnv)  # the class is what is checked; no env is built
    with pytest.raises(UsageError, match="OGBench-Cube, Reacher"):
        check_swm_harness(_cfg(), _adapter())
    clipped = _cfg()
    clipped.planner.search.clip = True
    with pytest.raises(UsageError, match="planner=cem_lewm"):
        check_swm_harness(clipped, tworoom)
    with pytest.raises(UsageError, match="history=1"):
        check_swm_harness(_cfg(history=3), tworoom)
    with pytest.raises(UsageError, match="run="):
        check_swm_harness(_cfg(run=None), tworoom)
    check_swm_harness(_cfg(), tworoom)  # accepted


def test_an_unknown_harness_is_refused(tworoom_run, tmp_path):
    corpus, run = tworoom_run
    r = subprocess.run(
        [sys.executable, "-m", "jepax", "control", f"run={run}", f"data={corpus}",
         "harness=lewm", f"out={tmp_path / 'x'}"],
        capture_output=True, text=True, cwd=ROOT,
    )  # fmt: skip
    assert r.returncode != 0
    assert "harness must be jepax or swm" in r.stderr
    assert "Traceback" not in r.stderr
