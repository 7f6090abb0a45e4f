"""The scene builder and the environment's action interface."""

import numpy as np
import pytest

from jepax.envs.tabletop.env import YAW_LIMIT, Placement, TabletopEnv
from jepax.envs.tabletop.rotations import mat_yaw, quat_to_mat, quat_yaw


@pytest.fixture(scope="module")
def env():
    e = TabletopEnv(("block", "book"), image_size=32)
    yield e
    e.close()


def _place(env, x=0.05, yaw=0.3):
    env.set_placements(
        [Placement(np.array([x, 0.62, 0.0201]), yaw), Placement(np.array([-0.1, 0.7, 0.0151]), 0.0)]
    )


def test_steps_deterministically(env):
    rng = np.random.default_rng(0)
    actions = rng.uniform(-1, 1, (20, 5))
    states = []
    for _ in range(2):
        _place(env)
        for a in actions:
            env.step(a)
        states.append(env.get_state())
    np.testing.assert_array_equal(states[0], states[1])


def test_render_shape_and_change(env):
    _place(env)
    a = env.render()
    assert a.shape == (32, 32, 3) and a.dtype == np.uint8
    _place(env, x=-0.15)
    assert np.abs(a.astype(int) - env.render().astype(int)).sum() > 0, (
        "moving an object must change the frame"
    )


def test_yaw_control_reaches_target(env):
    _place(env)
    target = 1.0
    for _ in range(40):  # rate-limited: 0.08 rad per step, then 1 s to settle
        env.step([0, 0, 0, np.clip((target - env.yaw) / 0.08, -1, 1), -1])
    hand_yaw = mat_yaw(env.data.xmat[env._hand].reshape(3, 3) @ quat_to_mat(quat_yaw(0)).T)
    # The hand's x axis points down; its yaw is read from the y axis instead.
    r = env.data.xmat[env._hand].reshape(3, 3)
    measured = np.arctan2(-r[0, 1], r[1, 1])
    assert abs(env.yaw - target) < 1e-9
    assert abs(measured - target) < np.radians(3), (measured, hand_yaw)


def test_yaw_is_clipped(env):
    _place(env)
    for _ in range(40):
        env.step([0, 0, 0, 1, -1])
    assert env.yaw == pytest.approx(YAW_LIMIT)


def test_bad_actions_are_rejected(env):
    with pytest.raises(ValueError, match="shape"):
        env.step([0, 0, 0])
    with pytest.raises(ValueError, match="finite"):
        env.step([0, np.nan, 0, 0, 0])


def test_state_restore_is_exact(env):
    _place(env)
    for a in np.random.default_rng(1).uniform(-1, 1, (10, 5)):
        env.step(a)
    s = env.get_state()
    frame = env.render()
    nxt = [env.step(a) for a in np.full((5, 5), 0.3)]
    after = env.get_state()
    env.set_state(s)
    np.testing.assert_array_equal(env.render(), frame)
    for a in np.full((5, 5), 0.3):
        env.step(a)
    np.testing.assert_array_equal(env.get_state(), after)
    assert len(nxt) == 5


def test_privileged_state_follows_the_pose(env):
    _place(env, x=0.05, yaw=0.3)
    a = env.privileged_state()
    _place(env, x=0.12, yaw=0.3 + np.pi / 2)
    b = env.privileged_state()
    np.testing.assert_allclose(b["obj_pos"][0] - a["obj_pos"][0], [0.07, 0, 0], atol=1e-6)
    np.testing.assert_allclose(
        b["obj_rot"][0].reshape(3, 3), quat_to_mat(quat_yaw(0.3 + np.pi / 2)), atol=1e-6
    )
    np.testing.assert_array_equal(b["obj_pos"][1], a["obj_pos"][1])  # the other slot is unmoved
    assert a["slot_mask"].tolist() == [True, True, False, False, False, False]
    assert np.all(a["obj_pos"][2:] == 0) and np.all(a["obj_rot"][2:] == 0)
    assert set(a) == {"obj_pos", "obj_rot", "slot_mask", "ee_rot", "ee_pos", "ee_open"}
