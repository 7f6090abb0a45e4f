"""Push-T and Two-Room adapters (Cube and Reacher: test_lewm_cube_reacher.py)."""

import numpy as np
import pytest

from jepax.envs.lewm.swm import swm_available

ok, why = swm_available()
pytestmark = pytest.mark.skipif(not ok, reason=why)


@pytest.fixture(scope="module", params=["pusht", "tworoom"])
def env(request):
    from jepax.envs.lewm import make_env

    e = make_env(request.param, image_size=64, seed=0)
    yield e
    e.close()


def _run(env, steps, seed=3):
    from jepax.envs.lewm.base import privileged_episode

    env.reset(seed)
    act = env.make_policy(env.policies[0], np.random.default_rng(seed), 0.1)
    states = [env.columns()]
    for _ in range(steps):
        env.step(act())
        states.append(env.columns())
    return privileged_episode(env.name, states)


def test_reset_step_render(env):
    env.reset(1)
    frame = env.frame()
    assert frame.shape == (64, 64, 3) and frame.dtype == np.uint8
    env.step(np.full(env.action_dim, 0.9, np.float32))
    assert env.frame().shape == (64, 64, 3)
    assert not np.array_equal(frame, env.frame())  # the agent moved


def test_privileged_state_follows_the_scene(env):
    p = _run(env, 60)
    for k in ("obj_pos", "obj_rot", "ee_pos", "ee_rot", "ee_open"):
        assert np.isfinite(p[k]).all(), k
    assert p["obj_pos"].shape == (61, 6, 3) and p["obj_geom"].shape == (6, 512)
    assert np.ptp(p["ee_pos"][:, :2], axis=0).max() > 5.0  # the agent moved (px)
    if env.name == "pusht":
        assert p["slot_mask"].tolist() == [True] + [False] * 5
        assert np.abs(p["obj_pos"][:, 0] - p["obj_pos"][0, 0]).max() > 1.0  # the block moved
    else:  # Two-Room: agent only, no object slot
        assert not p["slot_mask"].any()
    # no velocities in any token: tokens are functions of the configuration alone
    assert p["ee_pos"].shape == (61, 3) and p["ee_open"].shape == (61, 1)


def test_restore_and_success(env):
    env.reset(5)
    act = env.make_policy(env.policies[0], np.random.default_rng(5), 0.0)
    for _ in range(10):
        env.step(act())
    s, cols, frame = env.sim_state(), env.columns(), env.frame()
    for _ in range(10):
        env.step(act())
    env.set_goal(s)
    assert not env.success()
    env.restore(s)
    assert env.success()
    for k, v in cols.items():  # Push-T's _set_state advances physics by one 10 ms substep
        np.testing.assert_allclose(env.columns()[k], v, atol=2.0 if env.name == "pusht" else 1e-6)
    assert np.abs(env.frame().astype(int) - frame.astype(int)).mean() < 2.0


def test_unknown_policy_is_rejected(env):
    with pytest.raises(ValueError, match="policies"):
        env.make_policy("oracle", np.random.default_rng(0), 0.0)


def test_unknown_env_name():
    from jepax.envs.lewm import make_env

    with pytest.raises(ValueError, match="pusht, tworoom, cube, reacher"):
        make_env("atari")
