"""LeWM's goal-offset control protocol on the tabletop suite (``scenarios.protocol=goal_offset``).

LeWM evaluates a planner from a random row of a held-out episode towards the frame `offset` steps
later (25 env steps = one planning horizon), with a budget of twice the offset. On the tabletop
suite the start is a seeded random row inside an evaluated family's segment (one the expert
completed), the goal the row ``goal_offset`` chunks later in the same segment, the budget
``2 * goal_offset`` chunks. Success is read off the manipulated object (slot 0), not off the
whole subtask's predicate, since the goal row is usually mid-subtask:

- position: within its asset's tolerance (``Asset.pos_tol``) of its goal-row position (planar for
  pushing, whose predicate is planar; 3-D otherwise);
- orientation: within ``Asset.rot_tol_deg`` of the goal-row orientation, modulo the asset's
  symmetry, for the families whose predicate checks orientation (pushing, placement, insertion,
  stacking);
- grasping: when the goal row holds the object lifted (>= GRASP_LIFT above its resting height),
  it must be lifted and held instead: >= GRASP_LIFT above rest, having moved at most
  GRASP_MAX_SLIP relative to the tool centre over the last chunk.

A start from which the object already satisfies its goal condition is never drawn (nothing is
left to do, and a planner that does nothing would "succeed").
"""

from __future__ import annotations

import numpy as np

from jepax.data.batch import CHUNK
from jepax.envs.tabletop.assets import Asset
from jepax.envs.tabletop.predicates import GRASP_LIFT, GRASP_MAX_SLIP
from jepax.envs.tabletop.rotations import symmetric_angle_error
from jepax.envs.tabletop.tasks.base import rest_height

ORIENTED_FAMILIES = ("pushing", "placement", "insertion", "stacking")
"""Families whose predicate checks the object's orientation: so does their goal-offset test."""
PLANAR_FAMILIES = ("pushing",)
"""Families whose position test is planar (x, y)."""


def goal_lifted(goal_pos: np.ndarray, asset: Asset) -> bool:
    """Whether the goal row holds the object at least GRASP_LIFT above its resting height."""
    return bool(goal_pos[2] >= rest_height(asset) + GRASP_LIFT)


def pose_reached(
    pos: np.ndarray,
    rot: np.ndarray,
    goal_pos: np.ndarray,
    goal_rot: np.ndarray,
    asset: Asset,
    family: str,
) -> bool:
    """The object's pose (pos (3,), rot (3, 3)) is within tolerance of the goal row's."""
    d = (pos - goal_pos)[:2] if family in PLANAR_FAMILIES else pos - goal_pos
    if float(np.linalg.norm(d)) > asset.pos_tol:
        return False
    if family in ORIENTED_FAMILIES:
        return symmetric_angle_error(rot, goal_rot, asset.symmetry) <= asset.rot_tol_deg
    return True


def already_reached(
    pos: np.ndarray,
    rot: np.ndarray,
    goal_pos: np.ndarray,
    goal_rot: np.ndarray,
    asset: Asset,
    family: str,
) -> bool:
    """Whether a start row (object pose pos, rot) already satisfies the goal: such starts are not
    drawn. Grasping towards a lifted goal: the object is lifted already."""
    if family == "grasping" and goal_lifted(goal_pos, asset):
        return bool(pos[2] >= rest_height(asset) + GRASP_LIFT)
    return pose_reached(pos, rot, goal_pos, goal_rot, asset, family)


def offset_success(traj: dict, goal: dict, asset: Asset, family: str, slot: int = 0) -> bool:
    """The goal-offset success test on an executed trajectory (a `StepLog.arrays()` dict), at
    its last step.

    Args:
        traj: obj_pos (N, K, 3), obj_rot (N, K, 3, 3), tcp (N, 3), ...
        goal: obj_pos (3,) and obj_rot (3, 3) of the object at the goal row.
        asset: the object's asset (tolerances, symmetry, resting height).
        family: the evaluated family of the segment.
    """
    pos, rot = traj["obj_pos"][-1, slot], traj["obj_rot"][-1, slot]
    if family == "grasping" and goal_lifted(goal["obj_pos"], asset):
        window = traj["obj_pos"][-CHUNK - 1 :, slot]
        if len(window) < 2 or np.any(window[:, 2] < rest_height(asset) + GRASP_LIFT):
            return False
        rel = window - traj["tcp"][-CHUNK - 1 :]
        return float(np.max(np.linalg.norm(rel - rel[0], axis=-1))) <= GRASP_MAX_SLIP
    return pose_reached(pos, rot, goal["obj_pos"], goal["obj_rot"], asset, family)
