"""Success predicates on constructed trajectories: true and false cases."""

import numpy as np

from jepax.envs.tabletop import predicates as P
from jepax.envs.tabletop.rotations import quat_to_mat, quat_yaw, symmetric_angle_error

STEPS_1S = 20  # 50 ms steps


def traj(obj_pos, tcp=None, rot=None, contact=None, gripper=None):
    """Build a trajectory dict from per-step object positions (N, K, 3)."""
    obj_pos = np.asarray(obj_pos, float)
    n, k = obj_pos.shape[:2]
    return {
        "obj_pos": obj_pos,
        "obj_rot": np.broadcast_to(np.eye(3), (n, k, 3, 3)).copy() if rot is None else rot,
        "tcp": np.zeros((n, 3)) if tcp is None else np.asarray(tcp, float),
        "opening": np.zeros(n),
        "contact": np.zeros((n, k, k), bool) if contact is None else contact,
        "gripper_cmd": np.full(n, -1.0) if gripper is None else np.asarray(gripper, float),
    }


def lift_traj(height, slip=0.0):
    z = np.concatenate([np.full(10, 0.02), np.full(30, 0.02 + height)])
    pos = np.stack([np.zeros(40), np.full(40, 0.6), z], -1)[:, None]
    tcp = pos[:, 0] + [0, 0, 0.01]
    tcp[-5:, 1] += slip  # the object slips relative to the fingers at the end
    return traj(pos, tcp=tcp)


def test_grasped():
    assert P.grasped(lift_traj(0.06))
    assert not P.grasped(lift_traj(0.04)), "below the 5 cm lift"
    assert not P.grasped(lift_traj(0.06, slip=0.02)), "slipped 2 cm in the grasp"
    t = lift_traj(0.06)
    t["obj_pos"][-STEPS_1S + 3, 0, 2] = 0.03  # dips below the threshold inside the final 1 s
    assert not P.grasped(t)


def test_placed():
    target = np.array([0.1, 0.6, 0.02])
    pos = np.tile(target, (30, 1))[:, None]
    r = quat_to_mat(quat_yaw(0.4))
    rot = np.broadcast_to(r, (30, 1, 3, 3)).copy()
    assert P.placed(traj(pos, rot=rot), target, r, 0.03, 20, "none")
    assert not P.placed(traj(pos + [0.05, 0, 0], rot=rot), target, r, 0.03, 20, "none")
    wrong = quat_to_mat(quat_yaw(0.4 + np.pi))
    assert not P.placed(traj(pos, rot=rot), target, wrong, 0.03, 20, "none")
    assert P.placed(traj(pos, rot=rot), target, wrong, 0.03, 20, "z2"), "symmetric under 180 deg"
    moving = pos.copy()
    moving[:, 0, 0] += np.linspace(0, 0.02, 30)  # still sliding at the end
    moving[-1, 0] = target
    moving[-6:, 0, 0] = target[0] + np.linspace(0.01, 0.0, 6)
    assert not P.placed(traj(moving, rot=rot), target, r, 0.03, 20, "none")


def test_pushed():
    goal = np.array([0.1, 0.7])
    pos = np.zeros((20, 1, 3))
    pos[:, 0, :2] = np.linspace([0.0, 0.7], goal, 20)
    assert P.pushed(traj(pos), goal, 0.02, 20, "z2")
    assert not P.pushed(traj(pos), goal + [0.05, 0], 0.02, 20, "z2")
    rot = np.broadcast_to(np.eye(3), (20, 1, 3, 3)).copy()
    rot[-1, 0] = quat_to_mat(quat_yaw(np.radians(45)))
    assert not P.pushed(traj(pos, rot=rot), goal, 0.02, 20, "z2"), "turned 45 degrees"
    assert P.pushed(traj(pos, rot=rot), goal, 0.02, 50, "z2")


def test_stacked():
    n = 60
    pos = np.zeros((n, 2, 3))
    pos[:, 0, 2], pos[:, 1, 2] = 0.05, 0.02
    contact = np.zeros((n, 2, 2), bool)
    contact[:, 0, 1] = contact[:, 1, 0] = True
    assert P.stacked(traj(pos, contact=contact), "z2")
    assert not P.stacked(traj(pos), "z2"), "no support contact"
    grip = np.full(n, -1.0)
    grip[-10:] = 1.0
    assert not P.stacked(traj(pos, contact=contact, gripper=grip), "z2"), "still holding it"
    rot = np.broadcast_to(np.eye(3), (n, 2, 3, 3)).copy()
    rot[-1, 1] = quat_to_mat(np.array([np.cos(0.3), np.sin(0.3), 0, 0]))  # base tipped 34 deg
    assert not P.stacked(traj(pos, rot=rot, contact=contact), "z2")
    below = pos.copy()
    below[:, 0, 2] = 0.0
    assert not P.stacked(traj(below, contact=contact), "z2"), "beside/below the base"


def test_symmetric_angle_error():
    a = quat_to_mat(quat_yaw(0.0))
    assert symmetric_angle_error(a, quat_to_mat(quat_yaw(np.pi / 2)), "z4") < 1e-6
    assert abs(symmetric_angle_error(a, quat_to_mat(quat_yaw(np.pi / 2)), "z2") - 90) < 1e-6
    assert symmetric_angle_error(a, quat_to_mat(quat_yaw(1.0)), "zinf") < 1e-6
    tilt = quat_to_mat(np.array([np.cos(0.25), np.sin(0.25), 0, 0]))
    assert abs(symmetric_angle_error(a, tilt, "zinf") - np.degrees(0.5)) < 1e-6


def still(pos, n=30):
    """A trajectory of n steps at constant positions (K, 3)."""
    return np.tile(np.asarray(pos, float), (n, 1, 1))


CARTON = dict(container_slot=1, inner_half_xy=(0.06, 0.06), floor_z_top=-0.024, rim_z=0.03)


def test_inside_container():
    carton = [0.1, 0.6, 0.03]
    inside = [0.12, 0.58, 0.01]
    assert P.inside_container(traj(still([inside, carton])), **CARTON)
    assert not P.inside_container(traj(still([[0.2, 0.6, 0.02], carton])), **CARTON), "beside it"
    assert not P.inside_container(traj(still([[0.1, 0.6, 0.12], carton])), **CARTON), "held above"
    on_wall = [0.1 + 0.063, 0.6, 0.065]
    assert not P.inside_container(traj(still([on_wall, carton])), **CARTON), "on the rim"
    moving = still([inside, carton])
    moving[-6:, 0, 0] += np.linspace(0.0, 0.02, 6)  # still sliding at the end
    assert not P.inside_container(traj(moving), **CARTON), "not at rest"
    # In the carton's frame: a carton turned 45 degrees has its corners further out along x.
    r = quat_to_mat(quat_yaw(np.pi / 4))
    rot = np.broadcast_to(np.eye(3), (30, 2, 3, 3)).copy()
    rot[:, 1] = r
    corner = [0.1 + 0.075, 0.6, 0.01]  # outside the axis-aligned walls, inside the turned ones
    assert P.inside_container(traj(still([corner, carton]), rot=rot), **CARTON)
    assert not P.inside_container(traj(still([corner, carton])), **CARTON)


PEG_HOLE = dict(
    peg_slot=0,
    hole_slot=1,
    cavity_depth=0.046,
    cavity_top_z=0.025,
    cavity_half_xy=(0.013, 0.013),
    peg_half_length=0.04,
)


def test_inserted():
    block = [0.0, 0.6, 0.025]
    seated = [0.0, 0.6, 0.004 + 0.04]  # bottom on the cavity floor (block z - 0.021)
    assert P.inserted(traj(still([seated, block])), **PEG_HOLE)
    shallow = [0.0, 0.6, seated[2] + 0.01]  # 3.6 of 4.6 cm deep: below 90%
    assert not P.inserted(traj(still([shallow, block])), **PEG_HOLE), "not deep enough"
    grip = np.full(30, -1.0)
    grip[-1] = 1.0
    assert not P.inserted(traj(still([seated, block]), gripper=grip), **PEG_HOLE), "still held"
    beside = [0.1, 0.6, 0.04]  # standing on the table next to the block, bottom below the mouth
    assert not P.inserted(traj(still([beside, block])), **PEG_HOLE), "outside the cavity"
    rot = np.broadcast_to(np.eye(3), (30, 2, 3, 3)).copy()
    tilt = quat_to_mat(np.array([np.cos(np.radians(2.5)), np.sin(np.radians(2.5)), 0, 0]))
    rot[:, 0] = tilt  # 5 degrees about x
    assert not P.inserted(traj(still([seated, block]), rot=rot), **PEG_HOLE), "tilted 5 deg"
    rot[:, 0] = quat_to_mat(np.array([np.cos(np.radians(1)), np.sin(np.radians(1)), 0, 0]))
    assert P.inserted(traj(still([seated, block]), rot=rot), **PEG_HOLE), "2 deg is fine"
    # Upside down is the same peg (end-for-end symmetric) and still inserted.
    rot[:, 0] = quat_to_mat(np.array([0.0, 1.0, 0.0, 0.0]))
    assert P.inserted(traj(still([seated, block]), rot=rot), **PEG_HOLE)
