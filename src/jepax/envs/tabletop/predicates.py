"""Success predicates of the evaluated families (paper Table 7).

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
