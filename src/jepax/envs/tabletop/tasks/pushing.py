"""Planar pushing (block, book, eraser).

The expert pushes with the closed fingers, whose broad face it turns towards the push direction,
through the object's centre along the line to the goal. At every tick it recomputes the line
from the current pose; if the object has drifted off the line (or the fingers ended up beside
it) it lifts, goes back behind the object and descends again.
"""

from __future__ import annotations

import numpy as np

from jepax.envs.tabletop import predicates
from jepax.envs.tabletop.env import YAW_LIMIT, Placement, TabletopEnv
from jepax.envs.tabletop.rotations import wrap_angle
from jepax.envs.tabletop.tasks.base import (
    MIN_TCP_Z,
    TABLE_HI,
    TABLE_LO,
    Expert,
    Scenario,
    TaskConfig,
    Waypoint,
    footprint_radius,
    register,
    rest_height,
)

PAD_HALF_DEPTH = 0.004
"""Half-thickness of the closed finger pair seen from the push direction (m)."""
PUSH_STEP = 0.03
"""How far ahead of the contact point each push segment aims (m)."""
REALIGN = 0.012
"""Lateral offset from the push line (m) beyond which the expert re-approaches."""


def support_distance(half_extents, obj_rot: np.ndarray, direction: np.ndarray) -> float:
    """Distance from the centre to the object's boundary along a planar direction (box hull)."""
    d = np.array([direction[0], direction[1], 0.0])
    local = obj_rot.T @ d
    return float(np.sum(np.abs(local) * np.asarray(half_extents)))


def facing_side(half_extents, obj_rot: np.ndarray, towards: np.ndarray):
    """The box side whose outward normal is closest to planar direction `towards`.

    Returns:
        (normal (2,), half-extent of the box along that normal).
    """
    best = None
    for axis in (0, 1):
        for sign in (1.0, -1.0):
            n = sign * obj_rot[:2, axis]
            n = n / max(np.linalg.norm(n), 1e-9)
            score = float(n @ towards)
            if best is None or score > best[0]:
                best = (score, n, float(half_extents[axis]))
    return best[1], best[2]


class PushExpert(Expert):
    """Phases: 0 above the start of the push line, 1 descend, 2 push, 3 retreat."""

    def plan(self, env: TabletopEnv) -> Waypoint | None:
        asset = self.task.assets[0]
        obj, tcp = env.obj_pos(0), env.tcp()
        goal = self.scenario.goal["goal_xy"]
        delta = goal - obj[:2]
        dist = float(np.linalg.norm(delta))
        if self.phase < 3 and dist < 0.008:
            self.goto_phase(3)
            self.memory["retreat"] = tcp + [0, 0, 0.06]
        if self.phase == 3:
            return None if self.phase_ticks >= 2 else Waypoint(self.memory["retreat"], 1.0,
                                                                "pushing")
        u = delta / max(dist, 1e-9)
        reach = support_distance(asset.half_extents, env.obj_rot(0), u) + PAD_HALF_DEPTH + 0.006
        behind = obj[:2] - u * reach
        push_z = max(MIN_TCP_Z, asset.half_extents[2] * 0.8 + 0.042)
        # Broad finger face (normal = hand y axis (-sin yaw, cos yaw)) towards u.
        yaw = float(wrap_angle(np.arctan2(u[1], u[0]) - np.pi / 2))
        if abs(yaw) > YAW_LIMIT:
            yaw = float(wrap_angle(yaw + np.pi))
        rel = tcp[:2] - obj[:2]
        lateral = abs(rel[0] * u[1] - rel[1] * u[0])
        along = float(rel @ u)
        if self.phase == 2 and (lateral > REALIGN or along > -reach * 0.5):
            self.goto_phase(0)  # off the line: re-approach from behind
        if self.phase == 0:
            above = np.array([*behind, push_z + 0.07])
            if np.linalg.norm(tcp[:2] - behind) < 0.008 and abs(env.yaw - yaw) < 0.1:
                self.next_phase()
            else:
                return Waypoint(above, 1.0, "pushing", yaw)
        if self.phase == 1:
            low = np.array([*behind, push_z])
            if abs(tcp[2] - push_z) < 0.008 or self.phase_ticks > 6:
                self.next_phase()
            else:
                return Waypoint(low, 1.0, "pushing", yaw)
        step = min(dist, PUSH_STEP)
        return Waypoint(np.array([*(behind + u * step), push_z]), 1.0, "pushing", yaw)


class Push(TaskConfig):
    """Push the object to a planar goal without turning it over."""

    group = "pushing"
    subtasks = ("pushing",)
    max_steps = 400

    def __init__(self, asset_name: str):
        self.name = f"push-{asset_name}"
        self.asset_names = (asset_name,)

    def sample(self, rng: np.random.Generator) -> Scenario:
        a = self.assets[0]
        r = footprint_radius(a)
        lo, hi = TABLE_LO + r + 0.02, TABLE_HI - r - 0.02
        for _ in range(200):
            start = rng.uniform(lo, hi)
            ang = rng.uniform(-np.pi, np.pi)
            goal = start + rng.uniform(0.08, 0.14) * np.array([np.cos(ang), np.sin(ang)])
            if np.all(goal >= lo) and np.all(goal <= hi):
                break
        return Scenario(
            [Placement(np.array([*start, rest_height(a)]), float(rng.uniform(-np.pi, np.pi)))],
            {"goal_xy": goal},
        )

    def make_expert(self, scenario, noise):
        return PushExpert(self, scenario, noise)

    def success(self, traj, scenario, subtask):
        if subtask != "pushing":
            raise ValueError(f"{self.name} has no subtask {subtask!r}")
        a = self.assets[0]
        return predicates.pushed(traj, scenario.goal["goal_xy"], a.pos_tol, a.rot_tol_deg,
                                 a.symmetry)


for _asset in ("block", "book", "eraser"):
    register(Push(_asset))
