"""The righting/toppling group: layouts, experts, predicates, and its exclusion from control."""

import json

import h5py
import numpy as np
import pytest

from jepax.data.noise import NoiseLevel
from jepax.envs.tabletop import predicates as P
from jepax.envs.tabletop.assets import get_asset
from jepax.envs.tabletop.env import TabletopEnv
from jepax.envs.tabletop.rollout import run_episode
from jepax.envs.tabletop.rotations import quat_mul, quat_to_mat, quat_yaw
from jepax.envs.tabletop.scenarios import sample_scenarios
from jepax.envs.tabletop.tasks import EVALUATED_FAMILIES, FAMILIES, REGISTRY, get_config
from jepax.envs.tabletop.tasks.base import TABLE_HI, TABLE_LO
from jepax.envs.tabletop.tasks.righting import lying_quat
from jepax.eval.report.build import FAMILY_ORDER

CONFIGS = ["stand-up-can", "stand-up-thermos", "topple-battery", "topple-can", "topple-thermos"]
STEPS_1S = 20  # 50 ms steps


def test_the_group_is_registered_with_new_labels_appended():
    group = sorted(n for n, c in REGISTRY.items() if c.group == "righting_toppling")
    assert group == CONFIGS
    assert len(REGISTRY) == 22
    # Labels are indices into FAMILIES in every corpus: the evaluated six keep their places.
    assert FAMILIES[:6] == EVALUATED_FAMILIES
    assert FAMILIES[6:] == ("righting", "toppling")
    assert sorted(FAMILY_ORDER) == sorted(EVALUATED_FAMILIES)
    assert {get_config(n).subtasks for n in CONFIGS} == {("righting",), ("toppling",)}


@pytest.mark.parametrize("name", CONFIGS)
def test_reset_gives_a_valid_layout(name):
    cfg = get_config(name)
    a = cfg.assets[0]
    env = TabletopEnv(cfg.asset_names, image_size=16)
    for seed in range(5):
        sc = cfg.sample(np.random.default_rng(seed))
        env.set_placements(sc.placements)
        for _ in range(10):  # the object rests where it was put
            env.step(np.zeros(5))
        p, rot = env.obj_pos(0), env.obj_rot(0)
        assert np.all(p[:2] >= TABLE_LO) and np.all(p[:2] <= TABLE_HI), p
        assert abs(float(P.lowest_point_z(p, rot, a.half_extents, a.symmetry))) < 0.005
        assert np.linalg.norm(p - sc.placements[0].pos) < 0.005, "it does not move by itself"
        tilt = float(P.axis_tilt_deg(rot, a.symmetry))
        if name.startswith("stand-up"):
            assert tilt > 85, "starts lying on its side"
        else:
            assert tilt < 1, "starts upright"
            d = sc.goal["push_dir"]
            assert np.isclose(np.linalg.norm(d), 1.0)
            # The fallen object will lie inside the table region.
            end = p[:2] + d * (a.half_extents[0] + 2 * a.half_extents[2])
            assert np.all(end >= TABLE_LO) and np.all(end <= TABLE_HI)
    env.close()


@pytest.mark.parametrize("name", CONFIGS)
def test_expert_succeeds(name):
    cfg = get_config(name)
    env = TabletopEnv(cfg.asset_names, image_size=16)
    for seed in range(2):
        rng = np.random.default_rng(seed)
        ep = run_episode(cfg, env, cfg.sample(rng), NoiseLevel(), rng, render=seed == 0)
        assert ep.success, (name, seed, ep.subtask_success)
        assert {FAMILIES[i] for i in np.unique(ep.subtask)} == set(cfg.subtasks)
        assert ep.steps <= cfg.max_steps
        a = cfg.assets[0]
        rot = ep.obj_rot[-1, 0].reshape(3, 3)
        if name.startswith("stand-up"):
            assert float(P.axis_tilt_deg(rot, a.symmetry)) < 10
        else:
            assert float(P.axis_elevation_deg(rot, a.symmetry)) < 15
    env.close()


@pytest.mark.slow
@pytest.mark.parametrize("name", CONFIGS)
def test_expert_success_rate(name):
    """>= 90% clean success over 20 seeded episodes (`jepax experts` measures 50: README)."""
    cfg = get_config(name)
    env = TabletopEnv(cfg.asset_names)
    ok = []
    for i in range(20):
        rng = np.random.default_rng([0, i])
        ok.append(run_episode(cfg, env, cfg.sample(rng), NoiseLevel(), rng, render=False).success)
    env.close()
    assert np.mean(ok) >= 0.9, ok


# ------------------------------------------------------------------ predicates
def traj(rot, pos, gripper=-1.0):
    """A one-object trajectory from per-step rotations (N, 3, 3) and positions (N, 3)."""
    n = len(rot)
    return {
        "obj_pos": np.array(pos, float)[:, None],
        "obj_rot": np.array(rot, float)[:, None],
        "tcp": np.zeros((n, 3)),
        "opening": np.zeros(n),
        "contact": np.zeros((n, 1, 1), bool),
        "gripper_cmd": np.broadcast_to(np.asarray(gripper, float), (n,)).copy(),
    }


def tilted(deg: float, yaw: float = 0.3) -> np.ndarray:
    """Rotation that leans body z by `deg` from vertical (about a horizontal axis), then yaws."""
    lean = np.array([np.cos(np.radians(deg) / 2), np.sin(np.radians(deg) / 2), 0.0, 0.0])
    return quat_to_mat(quat_mul(quat_yaw(yaw), lean))


CAN = get_asset("can")
R, H = CAN.half_extents[0], CAN.half_extents[2]


def resting(deg: float, n: int = 40, lift: float = 0.0):
    """A can held still at lean `deg`, its lowest point `lift` above the table."""
    rot = tilted(deg)
    c, s = np.cos(np.radians(deg)), np.sin(np.radians(deg))
    z = H * abs(c) + R * abs(s) + lift
    return np.broadcast_to(rot, (n, 3, 3)), np.tile([0.05, 0.6, z], (n, 1))


def test_axis_angles_modulo_symmetry():
    flip = tilted(180.0)
    assert P.axis_tilt_deg(np.eye(3), "zinf") == pytest.approx(0.0)
    assert P.axis_tilt_deg(flip, "zinf") == pytest.approx(180.0), "zinf: upside down is not up"
    assert P.axis_tilt_deg(flip, "cube") == pytest.approx(0.0, abs=1e-6), "any face may be up"
    assert P.axis_tilt_deg(tilted(30.0), "sphere") == 0.0
    assert P.axis_tilt_deg(tilted(7.0, yaw=2.0), "zinf") == pytest.approx(7.0)
    lying = quat_to_mat(lying_quat(1.1))
    assert P.axis_elevation_deg(lying, "zinf") == pytest.approx(0.0, abs=1e-6)
    assert P.axis_elevation_deg(tilted(80.0), "zinf") == pytest.approx(10.0)
    assert P.axis_elevation_deg(tilted(100.0), "zinf") == pytest.approx(10.0), "either end"
    # The lowest point of a lying cylinder is its side, not a bounding-box corner.
    spun = lying @ quat_to_mat(quat_yaw(0.7))  # rolled about its own axis
    low = P.lowest_point_z(np.array([0, 0, R]), spun, CAN.half_extents, "zinf")
    assert low == pytest.approx(0.0, abs=1e-9)
    assert P.lowest_point_z(np.array([0, 0, R]), spun, CAN.half_extents) < -0.005


def test_upright():
    rot, pos = resting(4.0)
    assert P.upright(traj(rot, pos), "zinf", CAN.half_extents)
    assert not P.upright(traj(*resting(14.0)), "zinf", CAN.half_extents), "leans > 10 deg"
    assert not P.upright(traj(*resting(90.0)), "zinf", CAN.half_extents), "lying"
    assert not P.upright(traj(*resting(180.0)), "zinf", CAN.half_extents), "upside down"
    held = traj(rot, pos, gripper=np.r_[np.full(30, -1.0), np.full(10, 1.0)])
    assert not P.upright(held, "zinf", CAN.half_extents), "still held in the final second"
    assert not P.upright(traj(*resting(4.0, lift=0.03)), "zinf", CAN.half_extents), "in the air"
    moving = pos.copy()
    moving[-STEPS_1S:, 0] += np.linspace(0.0, 0.03, STEPS_1S)  # sliding over the final second
    assert not P.upright(traj(rot, moving), "zinf", CAN.half_extents)
    wobble = rot.copy()
    wobble[-5] = tilted(20.0)  # fell through the limit inside the window
    assert not P.upright(traj(wobble, pos), "zinf", CAN.half_extents)
    old = traj(rot, pos)
    old["obj_rot"][: -STEPS_1S - 1] = tilted(90.0)  # lying before the window: irrelevant
    assert P.upright(old, "zinf", CAN.half_extents)
    assert not P.upright(traj(rot[:10], pos[:10]), "zinf", CAN.half_extents), "too short"


def test_lying():
    rot, pos = resting(88.0)
    assert P.lying(traj(rot, pos), "zinf", CAN.half_extents)
    assert P.lying(traj(*resting(95.0)), "zinf", CAN.half_extents), "either end first"
    assert not P.lying(traj(*resting(70.0)), "zinf", CAN.half_extents), "propped up 20 deg"
    assert not P.lying(traj(*resting(0.0)), "zinf", CAN.half_extents), "still standing"
    assert not P.lying(traj(*resting(90.0, lift=0.02)), "zinf", CAN.half_extents), "on the hand"
    rolling = pos.copy()
    rolling[-STEPS_1S:, 1] += np.linspace(0.0, 0.04, STEPS_1S)  # still rolling
    assert not P.lying(traj(rot, rolling), "zinf", CAN.half_extents)


# ------------------------------------------------------------------ control stays on six families
def test_control_scenarios_exclude_righting(smoke_corpus):
    """The smoke corpus holds topple-can; control scenarios skip it unless asked for."""
    m = json.loads((smoke_corpus / "manifest.json").read_text())
    assert "topple-can" in m["configs"]
    shard = next(s for s in m["shards"] if s["config"] == "topple-can")
    with h5py.File(smoke_corpus / shard["file"], "r") as h:
        assert json.loads(h.attrs["families"]) == list(FAMILIES)
        assert set(np.unique(h["subtask"][:])) == {FAMILIES.index("toppling")}
    for split in ("train", "val", "test"):
        sc = sample_scenarios(smoke_corpus, per_family=5, seed=0, split=split)
        assert {s.family for s in sc} <= set(EVALUATED_FAMILIES)
        assert all(s.config != "topple-can" for s in sc)
    asked = sample_scenarios(smoke_corpus, per_family=5, split="train", families=["toppling"])
    assert asked and {s.config for s in asked} == {"topple-can"}
