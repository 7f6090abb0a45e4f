"""Success predicates of the evaluated families (paper Table 7) and of righting / toppling.

Every predicate reads the executed physical trajectory (a `StepLog.arrays()` dict, one entry per
50 ms environment step, index 0 = the state before the first action), never a latent distance.

Arrays (N steps + 1): obj_pos (N, K, 3), obj_rot (N, K, 3, 3), tcp (N, 3), opening (N,),
contact (N, K, K), gripper_cmd (N,).
"""

from __future__ import annotations

import numpy as np

from jepax.envs.tabletop.rotations import symmetric_angle_error
from jepax.envs.tabletop.scene import ENV_DT

GRASP_LIFT = 0.05
"""Grasping: the object must stay at least this far above its initial height (m) ..."""
GRASP_WINDOW_S = 1.0
"""... over the final GRASP_WINDOW_S seconds ..."""
GRASP_MAX_SLIP = 0.01
"""... with its position relative to the tool centre moving at most this much (m)."""
STACK_SETTLE_S = 2.0
"""Stacking: support contact is checked after this long a settle window with the gripper open."""
BASE_ROT_TOL_DEG = 15.0
"""Stacking: the base may tilt or turn at most this much (modulo its symmetry)."""
REST_SPEED = 0.02
"""Placement: 'at rest' means the object moved less than this (m/s) over the last 0.25 s."""


def _steps(seconds: float) -> int:
    return max(1, round(seconds / ENV_DT))


def grasped(traj: dict, slot: int = 0) -> bool:
    """Grasping: >= 5 cm above the initial table height over the final 1 s, slip <= 1 cm."""
    n = _steps(GRASP_WINDOW_S)
    z0 = traj["obj_pos"][0, slot, 2]
    pos = traj["obj_pos"][-n:, slot]
    if len(traj["obj_pos"]) <= n:
        return False
    lifted = bool(np.all(pos[:, 2] >= z0 + GRASP_LIFT))
    rel = pos - traj["tcp"][-n:]
    slip = float(np.max(np.linalg.norm(rel - rel[0], axis=-1)))
    return lifted and slip <= GRASP_MAX_SLIP


def at_rest(traj: dict, slot: int) -> bool:
    n = _steps(0.25)
    pos = traj["obj_pos"][-n - 1 :, slot]
    if len(pos) < 2:
        return False
    return float(np.linalg.norm(pos[-1] - pos[0])) / (ENV_DT * (len(pos) - 1)) < REST_SPEED


def placed(
    traj: dict,
    target_pos: np.ndarray,
    target_rot: np.ndarray,
    pos_tol: float,
    rot_tol_deg: float,
    symmetry: str,
    slot: int = 0,
) -> bool:
    """Placement: at rest within `pos_tol` of the 3-D target, orientation modulo symmetry."""
    final = traj["obj_pos"][-1, slot]
    ok_pos = float(np.linalg.norm(final - target_pos)) <= pos_tol
    err = symmetric_angle_error(traj["obj_rot"][-1, slot], target_rot, symmetry)
    return at_rest(traj, slot) and ok_pos and err <= rot_tol_deg


def pushed(
    traj: dict,
    goal_xy: np.ndarray,
    pos_tol: float,
    rot_tol_deg: float,
    symmetry: str,
    slot: int = 0,
) -> bool:
    """Pushing: within `pos_tol` of the planar goal, turned at most rot_tol mod symmetry."""
    final = traj["obj_pos"][-1, slot, :2]
    ok_pos = float(np.linalg.norm(final - goal_xy)) <= pos_tol
    err = symmetric_angle_error(traj["obj_rot"][-1, slot], traj["obj_rot"][0, slot], symmetry)
    return ok_pos and err <= rot_tol_deg


def stacked(traj: dict, base_symmetry: str, top: int = 0, base: int = 1) -> bool:
    """Stacking: support contact top-base after a 2 s settle window with the gripper open, the
    top resting above the base, and the base's orientation preserved."""
    n = _steps(STACK_SETTLE_S)
    if len(traj["contact"]) <= n:
        return False
    settle_open = bool(np.all(np.asarray(traj["gripper_cmd"][-n:]) < 0))
    contact = bool(traj["contact"][-1, top, base])
    above = bool(traj["obj_pos"][-1, top, 2] > traj["obj_pos"][-1, base, 2])
    err = symmetric_angle_error(traj["obj_rot"][-1, base], traj["obj_rot"][0, base], base_symmetry)
    return settle_open and contact and above and err <= BASE_ROT_TOL_DEG


INSIDE_RIM_MARGIN = 0.02
"""Tossing: the object's centre may sit at most this far above the container's rim (m): an
object lying on top of a full container still counts, one balanced on a wall or held above does
not (the xy test rejects one on the wall)."""
INSERT_MIN_DEPTH_FRAC = 0.9
"""Insertion: the peg's bottom must be at least this fraction of the cavity depth inside it."""
INSERT_MAX_TILT_DEG = 3.0
"""Insertion: largest angle between the peg's axis and the hole's axis (degrees)."""


def _local(traj: dict, frame_slot: int, step: int = -1) -> tuple[np.ndarray, np.ndarray]:
    """World-from-body rotation (3, 3) and position (3,) of slot `frame_slot` at `step`."""
    return traj["obj_rot"][step, frame_slot], traj["obj_pos"][step, frame_slot]


def inside_container(
    traj: dict,
    container_slot: int,
    inner_half_xy: tuple[float, float],
    floor_z_top: float,
    rim_z: float,
    slot: int = 0,
    rim_margin: float = INSIDE_RIM_MARGIN,
) -> bool:
    """Tossing: at the end of the trajectory the object is at rest inside the container.

    The object's centre, expressed in the container's frame, lies within the inner walls
    (|x| <= inner_half_x, |y| <= inner_half_y), above the floor's top face and at most
    `rim_margin` above the rim. Heights are in the container's canonical frame (origin at the
    centre of its bounding box), so a container that was pushed or tilted is handled too.
    """
    rot, origin = _local(traj, container_slot)
    p = rot.T @ (traj["obj_pos"][-1, slot] - origin)
    within = abs(p[0]) <= inner_half_xy[0] and abs(p[1]) <= inner_half_xy[1]
    between = floor_z_top < p[2] <= rim_z + rim_margin
    return bool(within and between and at_rest(traj, slot))


def inserted(
    traj: dict,
    peg_slot: int,
    hole_slot: int,
    cavity_depth: float,
    cavity_top_z: float,
    cavity_half_xy: tuple[float, float],
    peg_half_length: float,
    min_depth_frac: float = INSERT_MIN_DEPTH_FRAC,
    max_tilt_deg: float = INSERT_MAX_TILT_DEG,
) -> bool:
    """Insertion: depth >= 90% of the cavity depth, tilt <= 3 degrees, gripper open at the end.

    Everything is measured in the hole fixture's frame at the last step: the peg's bottom point
    (its centre minus `peg_half_length` along its own z axis) must lie at least
    `min_depth_frac * cavity_depth` below the cavity's top face (`cavity_top_z`, in the
    fixture's canonical frame) and within the cavity's cross-section (`cavity_half_xy`; without
    this a peg standing on the table beside the fixture would count as deep), the angle between
    the peg's z axis and the fixture's z axis must be at most `max_tilt_deg`, and the last
    gripper command must be "open" (< 0): the peg stays in by itself.
    """
    rot_h, p_h = _local(traj, hole_slot)
    rot_p, p_p = _local(traj, peg_slot)
    axis = rot_h.T @ rot_p[:, 2]  # the peg's axis in the hole's frame
    bottom = rot_h.T @ (p_p - p_h) - axis * peg_half_length
    if axis[2] < 0:  # the peg is symmetric end for end: its lower end is the bottom
        bottom = rot_h.T @ (p_p - p_h) + axis * peg_half_length
    depth = cavity_top_z - bottom[2]
    in_section = abs(bottom[0]) <= cavity_half_xy[0] and abs(bottom[1]) <= cavity_half_xy[1]
    tilt = float(np.degrees(np.arccos(np.clip(abs(axis[2]), -1.0, 1.0))))
    gripper_open = float(traj["gripper_cmd"][-1]) < 0
    return bool(
        in_section
        and depth >= min_depth_frac * cavity_depth
        and tilt <= max_tilt_deg
        and gripper_open
    )


# ------------------------------------------------------------------ righting / toppling
UPRIGHT_MAX_TILT_DEG = 10.0
"""Righting: the object's axis may lean at most this far from vertical (degrees) ..."""
LYING_MAX_ELEVATION_DEG = 15.0
"""Toppling: the object's axis may rise at most this far above the horizontal (degrees) ..."""
REST_WINDOW_S = 1.0
"""... at every step of the final REST_WINDOW_S seconds, while the object is at rest:"""
REST_DRIFT = 0.01
"""its centre stays within this distance (m) of its final position over the window ..."""
REST_TURN_DEG = 5.0
"""... and its axis turns by at most this much (degrees) over the window."""
ON_TABLE_TOL = 0.01
"""The object's lowest point is at most this far above the table (m): it rests on the table, not
on the fingers or on another object."""


def _axes_up(rot: np.ndarray, symmetry: str) -> np.ndarray:
    """Cosines between world z and the body z axis under each symmetry element, (..., G).

    The body z axis is the axis an upright asset stands on (`assets` canonical frame). For the
    z-symmetric groups (none, z2, z4, zinf) every element fixes body z, so only its direction
    counts; for "cube" any of the six face normals may point up; a sphere has no axis.
    """
    rot = np.asarray(rot, float)
    if symmetry == "cube":
        # The six face normals +-x, +-y, +-z of the body, expressed in the world.
        z = np.concatenate([rot[..., 2, :], -rot[..., 2, :]], axis=-1)
        return z
    return rot[..., 2, 2][..., None]


def axis_tilt_deg(rot: np.ndarray, symmetry: str) -> np.ndarray:
    """Angle (degrees) between world z and the asset's upright axis, modulo its symmetry.

    Args:
        rot: (..., 3, 3) world-from-body rotations.
        symmetry: one of `assets.SYMMETRIES` ("sphere": always 0).
    """
    if symmetry == "sphere":
        return np.zeros(np.shape(rot)[:-2])
    c = np.clip(_axes_up(rot, symmetry).max(axis=-1), -1.0, 1.0)
    return np.degrees(np.arccos(c))


def axis_elevation_deg(rot: np.ndarray, symmetry: str) -> np.ndarray:
    """Angle (degrees) between the asset's axis and the horizontal plane, modulo symmetry.

    0 for an axis lying flat, 90 for one pointing straight up or down (a lying cylinder may lie
    either way round). For "cube" the flattest face normal counts; a sphere is always 0.
    """
    if symmetry == "sphere":
        return np.zeros(np.shape(rot)[:-2])
    s = np.clip(np.abs(_axes_up(rot, symmetry)).min(axis=-1), 0.0, 1.0)
    return np.degrees(np.arcsin(s))


def lowest_point_z(
    pos: np.ndarray, rot: np.ndarray, half_extents, symmetry: str = "none"
) -> np.ndarray:
    """Height of the object's lowest point (m), (...,), from its bounding box.

    The hull is a box of `half_extents`, except for the rotationally symmetric shapes: a
    cylinder of radius half_extents[0] for "zinf" and a ball for "sphere".
    """
    half = np.asarray(half_extents, float)
    rz = np.asarray(rot)[..., 2, :]  # world-z components of the body axes
    z = np.asarray(pos)[..., 2]
    if symmetry == "sphere":
        return z - half[0]
    if symmetry == "zinf":
        c = np.abs(rz[..., 2])
        return z - half[2] * c - half[0] * np.sqrt(np.clip(1.0 - c * c, 0.0, 1.0))
    return z - np.sum(np.abs(rz) * half, axis=-1)


def _rest_window(traj: dict, slot: int, window_s: float):
    """(positions, rotations) of `slot` over the final window, or None if the trajectory is
    shorter than the window."""
    n = _steps(window_s)
    if len(traj["obj_pos"]) <= n:
        return None
    return traj["obj_pos"][-n - 1 :, slot], traj["obj_rot"][-n - 1 :, slot]


def _resting(pos: np.ndarray, rot: np.ndarray, half_extents, symmetry: str, table_z: float):
    drift = float(np.max(np.linalg.norm(pos - pos[-1], axis=-1)))
    turn = float(np.degrees(np.arccos(np.clip(np.min(rot[:, :, 2] @ rot[-1, :, 2]), -1, 1))))
    low = float(lowest_point_z(pos[-1], rot[-1], half_extents, symmetry)) - table_z
    return drift <= REST_DRIFT and turn <= REST_TURN_DEG and low <= ON_TABLE_TOL


def upright(
    traj: dict,
    symmetry: str,
    half_extents,
    max_tilt_deg: float = UPRIGHT_MAX_TILT_DEG,
    window_s: float = REST_WINDOW_S,
    table_z: float = 0.0,
    slot: int = 0,
) -> bool:
    """Righting: the object stands by itself on the table at the end of the trajectory.

    Over the final `window_s` seconds: its axis stays within `max_tilt_deg` of vertical (modulo
    its symmetry) at every step, it is at rest (centre within REST_DRIFT of its final position,
    axis turning at most REST_TURN_DEG), its lowest point is on the table, and the gripper is
    commanded open throughout (it is not being held up).
    """
    w = _rest_window(traj, slot, window_s)
    if w is None:
        return False
    pos, rot = w
    n = len(pos) - 1
    released = bool(np.all(np.asarray(traj["gripper_cmd"][-n:]) < 0))
    tilted = bool(np.all(axis_tilt_deg(rot, symmetry) <= max_tilt_deg))
    return released and tilted and _resting(pos, rot, half_extents, symmetry, table_z)


def lying(
    traj: dict,
    symmetry: str,
    half_extents,
    max_elevation_deg: float = LYING_MAX_ELEVATION_DEG,
    window_s: float = REST_WINDOW_S,
    table_z: float = 0.0,
    slot: int = 0,
) -> bool:
    """Toppling: the object lies on its side on the table at the end of the trajectory.

    Over the final `window_s` seconds its axis stays within `max_elevation_deg` of the
    horizontal (modulo its symmetry) at every step, it is at rest and its lowest point is on the
    table (not propped on the fingers).
    """
    w = _rest_window(traj, slot, window_s)
    if w is None:
        return False
    pos, rot = w
    flat = bool(np.all(axis_elevation_deg(rot, symmetry) <= max_elevation_deg))
    return flat and _resting(pos, rot, half_extents, symmetry, table_z)
