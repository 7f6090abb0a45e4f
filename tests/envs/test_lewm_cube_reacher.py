"""LeWM's OGBench-Cube and DMC-Reacher adapters: collection, privileged tokens through the
import mapping, restore, goals and the env's own success test, and the cube expert."""

import importlib.util

import numpy as np
import pytest

from jepax.envs.lewm.base import ArraySource, privileged_episode
from jepax.envs.lewm.cube import CubeEnv
from jepax.envs.lewm.mappings import MAPPINGS, reacher_kinematics
from jepax.envs.lewm.reacher import ReacherEnv
from jepax.envs.lewm.swm import swm_available
from jepax.state.schema import NUM_SLOTS

ok, why = swm_available()
pytestmark = [
    pytest.mark.skipif(not ok, reason=why),
    pytest.mark.skipif(
        importlib.util.find_spec("ogbench") is None,
        reason="the cube and reacher environments need ogbench (jepax's [lewm] extra)",
    ),
]

ENVS = ("cube", "reacher")
SIZE = 64


@pytest.fixture(scope="module")
def cube():
    env = CubeEnv(image_size=SIZE, seed=0)
    yield env
    env.close()


@pytest.fixture(scope="module")
def reacher():
    env = ReacherEnv(image_size=SIZE, seed=0)
    yield env
    env.close()


@pytest.fixture(params=ENVS)
def env(request):
    return request.getfixturevalue(request.param)


def random_steps(env, n, seed=0):
    policy = env.make_policy("random", np.random.default_rng(seed), noise=0.0)
    rows = []
    for _ in range(n):
        env.step(policy())
        rows.append(env.columns())
    return rows


def test_reset_step_render_and_columns(env):
    env.reset(seed=1)
    rows = [env.columns()] + random_steps(env, 3)
    frame = env.frame()
    assert frame.shape == (SIZE, SIZE, 3) and frame.dtype == np.uint8 and frame.std() > 0
    cols = rows[-1]
    assert all(v.ndim == 1 and np.all(np.isfinite(v)) for v in cols.values())
    # the mapping reads exactly these columns (not a fallback such as cube's 28-d observation)
    src = ArraySource({k: np.stack([r[k] for r in rows]) for k in cols})
    assert set(MAPPINGS[env.name](src).keys.values()) == set(cols)
    np.testing.assert_array_equal(env.sim_state(), np.concatenate([cols["qpos"], cols["qvel"]]))
    action = env.make_policy(env.policies[-1], np.random.default_rng(0), noise=0.0)()
    assert action.shape == (env.action_dim,) and np.all(np.abs(action) <= 1)
    with pytest.raises(ValueError, match="policies"):
        env.make_policy("nope", np.random.default_rng(0), noise=0.0)


def test_reset_is_reproducible(env):
    env.reset(seed=5)
    first = env.columns()
    env.reset(seed=5)
    again = env.columns()
    env.reset(seed=6)
    other = env.columns()
    assert all(np.array_equal(first[k], again[k]) for k in first)
    assert not np.allclose(first["qpos"], other["qpos"])


def test_cube_tokens_follow_the_cube_the_expert_moves(cube):
    cube.reset(seed=0)
    policy = cube.make_policy("expert", np.random.default_rng(0), noise=0.05)
    rows = [cube.columns()]
    start = rows[0]["privileged/block_0_pos"]
    for _ in range(100):  # the expert grasps and lifts the cube within ~30 steps
        cube.step(policy())
        rows.append(cube.columns())
        if np.linalg.norm(rows[-1]["privileged/block_0_pos"] - start) > 0.03:
            break
    tok = privileged_episode("cube", rows)
    r = len(rows)
    assert tok["obj_pos"].shape == (r, NUM_SLOTS, 3) and tok["obj_rot"].shape == (r, NUM_SLOTS, 9)
    assert tok["ee_pos"].shape == (r, 3) and tok["ee_rot"].shape == (r, 9)
    assert tok["ee_open"].shape == (r, 1) and tok["sim_state"].shape == (r, 41)
    assert tok["slot_mask"].tolist() == [True] + [False] * (NUM_SLOTS - 1)
    for k in ("obj_pos", "obj_rot", "ee_pos", "ee_rot", "ee_open", "obj_geom", "obj_extent"):
        assert np.all(np.isfinite(tok[k])), k
    assert np.linalg.norm(tok["obj_pos"][-1, 0] - tok["obj_pos"][0, 0]) > 0.03
    np.testing.assert_allclose(tok["obj_pos"][:, 0], [c["privileged/block_0_pos"] for c in rows])
    np.testing.assert_array_equal(tok["sim_state"][-1], cube.sim_state())


def test_reacher_tokens_follow_the_links(reacher):
    reacher.reset(seed=0)
    rows = [reacher.columns()] + random_steps(reacher, 10)
    tok = privileged_episode("reacher", rows)  # raises if finger_pos disagrees with the FK
    assert tok["obj_pos"].shape == (11, NUM_SLOTS, 3) and tok["sim_state"].shape == (11, 4)
    assert tok["slot_mask"].tolist() == [True, True] + [False] * (NUM_SLOTS - 2)
    assert all(np.all(np.isfinite(v)) for v in tok.values() if v.dtype != bool)
    moved = np.linalg.norm(tok["obj_pos"][-1, :2] - tok["obj_pos"][0, :2], axis=-1)
    assert np.all(moved > 1e-3)
    qpos = np.stack([r["qpos"] for r in rows])
    finger = np.stack([r["finger_pos"] for r in rows])
    np.testing.assert_allclose(reacher_kinematics(qpos)["finger"][:, :2], finger, atol=1e-9)
    np.testing.assert_allclose(tok["ee_pos"][:, :2], finger, atol=1e-6)


def test_restore_reproduces_a_recorded_state(env):
    env.reset(seed=2)
    random_steps(env, 5)
    state, cols, frame = env.sim_state(), env.columns(), env.frame()
    later = random_steps(env, 5, seed=1)[-1]
    assert not np.allclose(later["qpos"], cols["qpos"])
    env.restore(state)
    restored = env.columns()
    for k in cols:
        # the cube's effector pose after a step is MuJoCo's kinematics from before the last
        # 2 ms physics substep (as in LeWM's files); restore recomputes it from qpos
        atol = 3e-3 if k.startswith("proprio/effector") else 1e-9
        np.testing.assert_allclose(restored[k], cols[k], atol=atol, err_msg=k)
    np.testing.assert_array_equal(env.sim_state(), state)
    diff = np.abs(env.frame().astype(np.float64) - frame.astype(np.float64))
    assert diff.mean() < 1.0


def test_goal_of_the_current_state_succeeds_and_a_far_one_fails(env):
    env.reset(seed=3)
    far = env.sim_state()
    far_cols = env.columns()
    env.reset(seed=4)
    here = env.columns()
    if env.name == "cube":  # a different cube position (success radius 0.04 m)
        gap = np.linalg.norm(here["privileged/block_0_pos"] - far_cols["privileged/block_0_pos"])
        assert gap > 0.1
    else:  # a different configuration (tolerance 0.05 rad per joint)
        assert np.abs(here["qpos"] - far_cols["qpos"]).max() > 0.1
    env.set_goal(far)
    assert not env.success()
    env.set_goal(env.sim_state())
    assert env.success()
    assert env.step(np.zeros(env.action_dim))  # the env's own terminated flag agrees
    env.set_goal(far)
    assert not env.success() and not env.step(np.zeros(env.action_dim))


def test_cube_expert_reaches_the_target(cube):
    successes = 0
    for seed in (0, 2):
        cube.reset(seed=seed)
        start = cube.columns()["privileged/block_0_pos"]
        policy = cube.make_policy("expert", np.random.default_rng(seed), noise=0.05)
        terminated = False
        for _ in range(150):  # noise-free episodes take ~40-50 steps
            terminated = cube.step(policy())
            if terminated:
                break
        assert terminated == cube.success()
        successes += terminated
        assert np.linalg.norm(cube.columns()["privileged/block_0_pos"] - start) > 0.05
    assert successes >= 1


def test_reacher_keeps_its_state_after_a_success(reacher):
    """dm_control ends its episode on the qpos_match success and, on the next step, silently
    resets to a new random configuration; the adapter continues the current state instead."""
    reacher.reset(seed=7)
    reacher.set_goal(reacher.sim_state())
    assert reacher.step(np.zeros(2))
    before = reacher.columns()["qpos"]
    reacher.step(np.zeros(2))
    assert np.abs(reacher.columns()["qpos"] - before).max() < 0.05
    assert reacher.success()  # the goal survives the restart
