"""A new single-task environment written against the documented surface
(`jepax.envs.single_task.SingleTaskEnv`): the suite's defaults, the generic privileged mapping
and its errors, and a collection through the registry."""

import json
import zlib
from collections.abc import Callable

import h5py
import numpy as np
import pytest

from jepax.envs import suites
from jepax.envs.lewm.base import LeWMEnv
from jepax.envs.single_task import SingleTaskEnv, SingleTaskSuite
from jepax.envs.suites import CollectDefaults, Suite, _missing, suite_named
from jepax.errors import UsageError
from jepax.state.schema import GEOM_DIM, NUM_SLOTS


class DotEnv(SingleTaskEnv):
    """A point agent on the unit square that steers to a goal; no simulator."""

    name = "dot"
    action_dim = 2
    policies = ("expert", "random")
    RADIUS = 0.05

    def __init__(self, image_size: int = 64, seed: int = 0) -> None:
        super().__init__(image_size, seed)
        self.reset(seed)

    def reset(self, seed: int) -> None:
        rng = np.random.default_rng(seed)
        self.pos, self.goal = rng.uniform(0.1, 0.9, 2), rng.uniform(0.1, 0.9, 2)

    def step(self, action: np.ndarray) -> bool:
        self.pos = np.clip(self.pos + 0.05 * np.asarray(action, np.float64), 0.0, 1.0)
        return self.success()

    def frame(self) -> np.ndarray:
        img = np.zeros((self.image_size, self.image_size, 3), np.uint8)
        i, j = (self.pos * (self.image_size - 1)).astype(int)
        img[j, i] = 255
        return img

    def columns(self) -> dict[str, np.ndarray]:
        return {
            "obj_pos": np.zeros((NUM_SLOTS, 3)),
            "obj_rot": np.tile(np.eye(3), (NUM_SLOTS, 1, 1)),  # (K, 3, 3): any shape of K*9
            "ee_pos": np.r_[self.pos, 0.0],
            "ee_rot": np.eye(3),
            "ee_open": np.zeros(1),
            "slot_mask": np.zeros(NUM_SLOTS, bool),
            "obj_geom": np.zeros((NUM_SLOTS, GEOM_DIM)),
            "obj_extent": np.zeros((NUM_SLOTS, 3)),
            "sim_state": self.sim_state(),
        }

    def make_policy(
        self, kind: str, rng: np.random.Generator, noise: float
    ) -> Callable[[], np.ndarray]:
        if kind == "random":
            return lambda: rng.uniform(-1.0, 1.0, 2)
        return lambda: np.clip((self.goal - self.pos) / 0.05 + rng.normal(0, noise, 2), -1, 1)

    def sim_state(self) -> np.ndarray:
        return self.pos.astype(np.float64).copy()

    def restore(self, sim_state: np.ndarray) -> None:
        self.pos = np.asarray(sim_state, np.float64).reshape(2).copy()

    def set_goal(self, sim_state: np.ndarray) -> None:
        self.goal = np.asarray(sim_state, np.float64).reshape(2).copy()

    def success(self) -> bool:
        return bool(np.linalg.norm(self.pos - self.goal) < self.RADIUS)


class PositionOnlyEnv(DotEnv):
    """Records its own columns but does not say how they map to the unified interface."""

    name = "position-only"

    def columns(self) -> dict[str, np.ndarray]:
        return {"pos": self.pos.copy()}


JEPAX_SUITES = (
    SingleTaskSuite(
        name="dot",
        env_class=f"{__name__}:DotEnv",
        label="Dot",
        collect_defaults=CollectDefaults("expert", 0.1, 40, True),
    ),
)


@pytest.fixture
def dot_registered(monkeypatch):
    """`dot` registered as a module of this package would be: one line in REGISTRY."""
    monkeypatch.setitem(suites.REGISTRY, "dot", f"{__name__}:JEPAX_SUITES")
    return suite_named("dot")


def test_a_suite_gives_name_env_label_and_policy_the_rest_defaults():
    (s,) = JEPAX_SUITES
    assert s.corpus_config == s.corpus_group == "dot"
    assert s.seed_key == zlib.crc32(b"dot")
    assert s.report_order == 10 and s.control_defaults.planner == "cem"
    assert not _missing(s) and isinstance(s, Suite)
    assert s.action_dim == 2 and s.policies == ("expert", "random")
    assert s.collect_defaults.policy in s.policies


def test_the_default_privileged_episode_reads_the_unified_interface():
    env = DotEnv(image_size=16, seed=1)
    policy = env.make_policy("expert", np.random.default_rng(0), 0.0)
    states = [env.columns()]
    for _ in range(4):
        env.step(policy())
        states.append(env.columns())
    p = JEPAX_SUITES[0].privileged(states)
    assert p["obj_pos"].shape == (5, NUM_SLOTS, 3) and p["obj_rot"].shape == (5, NUM_SLOTS, 9)
    assert p["ee_pos"].shape == (5, 3) and p["ee_rot"].shape == (5, 9)
    assert p["ee_open"].shape == (5, 1) and p["ee_pos"].dtype == np.float32
    assert p["slot_mask"].dtype == bool and p["obj_geom"].shape == (NUM_SLOTS, GEOM_DIM)
    assert p["sim_state"].shape == (5, 2) and p["sim_state"].dtype == np.float64
    assert np.array_equal(p["qpos"], p["sim_state"]) and p["qvel"].shape == (5, 0)
    assert np.allclose(p["ee_pos"][-1, :2], env.pos)
    env.restore(p["sim_state"][0])  # a recorded row restores the state it was recorded in
    assert np.allclose(np.r_[env.pos, 0.0], p["ee_pos"][0])


def test_an_env_without_a_mapping_fails_naming_what_is_missing():
    env = PositionOnlyEnv(image_size=16)
    with pytest.raises(UsageError) as e:
        PositionOnlyEnv.privileged_episode([env.columns()])
    msg = str(e.value)
    assert "\n" not in msg and msg.startswith("PositionOnlyEnv.columns() lacks obj_pos, obj_rot")
    assert "override privileged_episode" in msg

    bad = {**DotEnv(image_size=16).columns(), "ee_pos": np.zeros(2)}
    with pytest.raises(UsageError, match=r"\['ee_pos'\] has shape \(2,\), expected \(3,\)"):
        DotEnv.privileged_episode([bad])


def test_lewm_mappings_are_only_for_lewm_envs():
    class NotLeWM(LeWMEnv):
        name = "dot"

    with pytest.raises(UsageError, match="LeWM has no column mapping named 'dot'.*SingleTaskEnv"):
        NotLeWM.privileged_episode([{}])


def test_an_env_missing_a_method_of_the_surface_is_not_constructible():
    class NoGoal(DotEnv):
        set_goal = SingleTaskEnv.set_goal  # the abstract declaration again

    with pytest.raises(TypeError, match="set_goal"):
        NoGoal()


def test_a_registered_new_env_collects_with_its_defaults(dot_registered, tmp_path):
    from jepax.collect.single_task import LeWMCollectConfig, collect_lewm, episode_seed

    out = collect_lewm(
        LeWMCollectConfig(
            suite="dot",
            out=str(tmp_path / "dot"),
            episodes=3,
            frameskip=2,
            image_size=16,
            workers=1,
            episodes_per_shard=3,
        ),
        suites.suite_named("dot"),
        log=lambda *_: None,
    )
    m = json.loads((out / "manifest.json").read_text())
    assert m["suite"] == "dot" and m["configs"] == ["dot"]
    assert suites.suite_of(m) is dot_registered
    (shard,) = sorted((out / "shards").iterdir())
    assert shard.name.startswith("dot__expert__0000")
    with h5py.File(shard, "r") as h:
        assert h.attrs["group"] == "dot" and h.attrs["config"] == "dot"
        assert h["ee_pos"].shape[1:] == (3,) and h["sim_state"].shape[1:] == (2,)
    key = zlib.crc32(b"dot")
    assert dot_registered.seed_key == key
    assert episode_seed(0, dot_registered.seed_key, 1) == int(
        np.random.SeedSequence([0, key, 1]).generate_state(1)[0]
    )
