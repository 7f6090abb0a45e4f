"""The collection noise model."""

import numpy as np
import pytest

from jepax.data.noise import ACTION_SCALE, ExpertNoise, NoiseLevel
from jepax.envs.tabletop.tasks import get_config
from jepax.envs.tabletop.tasks.base import Waypoint


def test_ou_stationary_std_matches_sigma_a():
    level = NoiseLevel(sigma_p=0.0, sigma_a=0.05)
    noise = ExpertNoise(level, np.random.default_rng(0))
    xs = []
    for t in range(60_000):
        noise.perturb(np.zeros(5))
        if t > 200:  # past the transient
            xs.append(noise.x.copy())
    std = np.std(xs, axis=0)
    # OU samples are correlated (tau ~ 1/theta), so the error is ~sqrt(2/theta/n) relative.
    np.testing.assert_allclose(std, 0.05 * ACTION_SCALE, rtol=0.06)


def test_perturbed_actions_are_clipped():
    noise = ExpertNoise(NoiseLevel(0.0, 5.0), np.random.default_rng(0))
    for _ in range(50):
        a = noise.perturb(np.ones(5))
        assert np.all(np.abs(a) <= 1.0)


def test_waypoint_offset_is_held_for_a_replan_segment():
    cfg = get_config("pick-place-block")
    scenario = cfg.sample(np.random.default_rng(0))
    noise = ExpertNoise(NoiseLevel(sigma_p=0.01, sigma_a=0.0), np.random.default_rng(1))
    expert = cfg.make_expert(scenario, noise)
    offsets = []

    class Env:  # the expert reads only these from the env
        yaw, target, gripper = 0.0, np.array([0.0, 0.6, 0.2]), -1.0

        def tcp(self):
            return self.target

        def obj_pos(self, i):
            return scenario.placements[0].pos

        def obj_rot(self, i):
            return np.eye(3)

    env = Env()
    expert.plan = lambda env: Waypoint(np.array([0.0, 0.6, 0.2]), -1.0, "grasping")
    for _ in range(15):
        expert.act(env)
        offsets.append(noise.offset.copy())
    offsets = np.array(offsets)
    for seg in range(3):
        block = offsets[5 * seg : 5 * seg + 5]
        assert np.all(block == block[0]), "constant within a segment"
    assert not np.allclose(offsets[0], offsets[5]), "redrawn at the next replan tick"


def test_noise_level_from_k():
    assert NoiseLevel.from_k(0.0).clean
    lv = NoiseLevel.from_k(0.0625)
    assert lv.sigma_p == pytest.approx(2.4e-4) and lv.sigma_a == pytest.approx(6.25e-3)
    with pytest.raises(ValueError):
        NoiseLevel.from_k(-1)
