"""Each implemented family's expert succeeds on a few seeded episodes (>= 90% on 50 episodes
is measured by `jepax experts`; see the README)."""

import numpy as np
import pytest

from jepax.data.noise import NoiseLevel
from jepax.envs.tabletop.env import TabletopEnv
from jepax.envs.tabletop.rollout import run_episode
from jepax.envs.tabletop.tasks import FAMILIES, REGISTRY, get_config


@pytest.mark.parametrize("name", ["push-book", "pick-place-can", "stack-eraser-on-block"])
def test_expert_succeeds(name):
    cfg = get_config(name)
    env = TabletopEnv(cfg.asset_names, image_size=16)
    for seed in range(3):
        rng = np.random.default_rng(seed)
        ep = run_episode(cfg, env, cfg.sample(rng), NoiseLevel(), rng, render=seed == 0)
        assert ep.success, (name, seed, ep.subtask_success)
        labels = {FAMILIES[i] for i in np.unique(ep.subtask)}
        assert labels == set(cfg.subtasks)
        assert ep.action.shape == (ep.rows, 5, 5) and np.all(ep.action[-1] == 0)
    env.close()


def test_registry_has_the_twenty_two_configurations_of_six_groups():
    groups = {}
    for cfg in REGISTRY.values():
        groups.setdefault(cfg.group, []).append(cfg.name)
    assert len(REGISTRY) == 22
    assert sorted(groups) == [
        "grasp_move_place",
        "insertion",
        "pushing",
        "righting_toppling",
        "stacking",
        "tossing",
    ]
    assert len(groups["righting_toppling"]) == 5  # tests/envs/test_righting.py
    assert len(groups["grasp_move_place"]) == 4 and len(groups["pushing"]) == 3
    assert len(groups["stacking"]) == 3
    assert sorted(groups["tossing"]) == [
        "toss-battery",
        "toss-block",
        "toss-eraser",
        "toss-tennis-ball",
    ]
    assert sorted(groups["insertion"]) == ["peg-align-insert", "peg-insert-pull", "plug-insert"]
    with pytest.raises(KeyError, match="known"):
        get_config("push-piano")


NEW_CONFIGS = [
    "toss-battery",
    "toss-block",
    "toss-eraser",
    "toss-tennis-ball",
    "peg-align-insert",
    "peg-insert-pull",
    "plug-insert",
]


@pytest.mark.parametrize("name", NEW_CONFIGS)
def test_tossing_and_insertion_experts_succeed(name):
    """One seeded clean episode per tossing/insertion configuration (rendered for the first)."""
    cfg = get_config(name)
    env = TabletopEnv(cfg.asset_names, image_size=16)
    rng = np.random.default_rng(0)
    scenario = cfg.sample(rng)
    ep = run_episode(cfg, env, scenario, NoiseLevel(), rng, render=name == NEW_CONFIGS[0])
    env.close()
    assert ep.success, (name, ep.subtask_success)
    assert {FAMILIES[i] for i in np.unique(ep.subtask)} == set(cfg.subtasks)
    # The fixtures are free bodies: the expert must not drag them around.
    fixtures = [i for i, a in enumerate(cfg.assets) if a.fixture]
    moved = np.linalg.norm(ep.obj_pos[-1, fixtures] - ep.obj_pos[0, fixtures], axis=-1)
    assert np.all(moved < 0.005), moved


def test_subtask_segments_are_ordered():
    cfg = get_config("pick-place-block")
    env = TabletopEnv(cfg.asset_names)
    rng = np.random.default_rng(0)
    ep = run_episode(cfg, env, cfg.sample(rng), NoiseLevel(), rng, render=False)
    g, p = FAMILIES.index("grasping"), FAMILIES.index("placement")
    first_place = int(np.argmax(ep.subtask == p))
    assert np.all(ep.subtask[:first_place] == g) and np.all(ep.subtask[first_place:] == p)
