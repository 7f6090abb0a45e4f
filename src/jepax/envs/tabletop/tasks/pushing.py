"""Planar pushing (block, book, eraser).

The expert pushes quasi-statically with the closed fingers, whose broad flat face it holds
parallel to one side of the object *as that side was oriented initially*. Pushing a side with a
flat face makes the object turn until the side lies flush with the face, so holding the face at
the initial orientation (and shifting the contact off-centre in proportion to the yaw error)
steers the object back to its initial yaw while it translates. The push direction stays within
MAX_SLIP of the side's normal so the contact sticks; when the goal lies too far off that normal the
expert finishes the component along it and then re-approaches another side. It replans from the
current poses every tick, and if the fingers drift off the planned contact line it lifts, goes
back behind the object and descends again.
"""

from __future__ import annotations

import numpy as np

from jepax.envs.tabletop import predicates
from jepax.envs.tabletop.env import YAW_LIMIT, Placement, TabletopEnv
from jepax.envs.tabletop.rotations import mat_yaw, wrap_angle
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

PAD_HALF_DEPTH = 0.018
"""Half-depth of the closed finger pair along the hand y axis (claw centre 15 mm off the tool
centre plus its 3 mm half-thickness), i.e. tool centre to the broad pushing face (m)."""
PAD_HALF_WIDTH = 0.015
"""Half-width of the broad finger face along the hand x axis (m)."""
CLEARANCE = 0.015
"""Gap between the finger face and the object's hull where the fingers descend (m)."""
PUSH_STEP = 0.015
"""How far ahead of the contact point each push segment aims: slow, quasi-static pushing (m)."""
SLOW_STEP = 0.008
"""Push step once the object is within SLOW_RADIUS of the goal (m)."""
SLOW_RADIUS = 0.03
MAX_SLIP = np.radians(25.0)
"""Largest angle between the push direction and the contacted side's normal: inside the friction
cone the object moves with the flat finger face instead of sliding along it."""
SWITCH_COS = np.cos(np.pi / 2 - MAX_SLIP + np.radians(5.0))
"""Change the pushed side once the goal lies more than this angle off its normal: the goal is then
within MAX_SLIP of the adjacent side's normal, so that side is pushed straight to the goal (no
ping-pong between two sides)."""
ROT_GAIN = 0.05
"""Lateral contact offset per radian of yaw error (m/rad): pushing off-centre turns the object back
towards its initial yaw."""
REALIGN = 0.012
"""Lateral drift of the fingers from the planned contact line (m) beyond which they re-approach."""
STOP_FRAC = 0.3
"""Stop once the object is within this fraction of the asset's pos_tol of the goal."""
BACKOFF = 0.012
"""Horizontal retreat from the object before the fingers lift (m): lifting while pressed against
it drags it up by friction and tips it over."""
SAFE_LIFT = 0.06
"""Height above the push height at which the fingers travel over the object (m)."""

YAW_PERIOD = {"cube": np.pi / 2, "z4": np.pi / 2, "z2": np.pi, "none": 2 * np.pi}
"""Period of the planar yaw symmetry; other symmetries (zinf, sphere) need no yaw control."""


def support_distance(half_extents, obj_rot: np.ndarray, direction: np.ndarray) -> float:
    """Distance from the centre to the object's boundary along a planar direction (box hull)."""
    d = np.array([direction[0], direction[1], 0.0])
    local = obj_rot.T @ d
    return float(np.sum(np.abs(local) * np.asarray(half_extents)))


def rot2(v: np.ndarray, angle: float) -> np.ndarray:
    """Planar vector `v` rotated by `angle` (rad)."""
    c, s = np.cos(angle), np.sin(angle)
    return np.array([c * v[0] - s * v[1], s * v[0] + c * v[1]])


def face_yaw(normal: np.ndarray) -> float:
    """Hand yaw whose broad finger face (normal = hand y axis (-sin yaw, cos yaw)) faces `normal`.

    Both claws are alike, so the face may point either way; pick the yaw inside the wrist range.
    """
    yaw = float(wrap_angle(np.arctan2(normal[1], normal[0]) - np.pi / 2))
    if abs(yaw) > YAW_LIMIT:
        yaw = float(wrap_angle(yaw + np.pi))
    return yaw


class PushExpert(Expert):
    """Phases: 0 lift, 1 travel above the approach point, 2 descend, 3 push, 4 retreat."""

    def yaw_error(self, env: TabletopEnv) -> float:
        """Object yaw minus its initial yaw, wrapped to the asset's symmetry period (rad)."""
        period = YAW_PERIOD.get(self.task.assets[0].symmetry)
        if period is None:
            return 0.0
        if "yaw0" not in self.memory:
            self.memory["yaw0"] = np.array(mat_yaw(env.obj_rot(0)))
        e = mat_yaw(env.obj_rot(0)) - float(self.memory["yaw0"])
        return float((e + period / 2) % period - period / 2)

    def choose_side(self, rot: np.ndarray, delta: np.ndarray) -> tuple[int, float]:
        """Body axis and sign of the side whose outward normal best opposes the goal direction
        (the fingers push on the side facing away from the goal)."""
        best = max(
            ((axis, sign) for axis in (0, 1) for sign in (1.0, -1.0)),
            key=lambda s: -s[1] * float(rot[:2, s[0]] @ delta) / np.linalg.norm(rot[:2, s[0]]),
        )
        return best

    def plan(self, env: TabletopEnv) -> Waypoint | None:
        asset = self.task.assets[0]
        half = np.asarray(asset.half_extents)
        obj, rot, tcp = env.obj_pos(0), env.obj_rot(0), env.tcp()
        goal = self.scenario.goal["goal_xy"]
        delta = goal - obj[:2]
        dist = float(np.linalg.norm(delta))
        err = self.yaw_error(env)
        away = tcp[:2] - obj[:2]
        away = away / max(float(np.linalg.norm(away)), 1e-9)
        low = tcp[2] < MIN_TCP_Z + 0.02
        if self.phase < 4 and dist < STOP_FRAC * asset.pos_tol:
            self.goto_phase(4)
            self.memory["retreat"] = env.target + [*(away * BACKOFF), 0.0]
        if self.phase == 4:
            if self.phase_ticks == 0:
                return Waypoint(self.memory["retreat"], 1.0, "pushing")
            if self.phase_ticks <= 2:
                return Waypoint(self.memory["retreat"] + [0, 0, SAFE_LIFT], 1.0, "pushing")
            return None

        # Which side to push: keep the current one while the goal stays roughly ahead of it.
        side = self.memory.get("side")
        if side is not None:
            n = -side[1] * rot[:2, int(side[0])]
            n = n / np.linalg.norm(n)
            if float(n @ delta) < SWITCH_COS * dist:
                side = None
        if side is None:
            axis, sign = self.choose_side(rot, delta)
            side = np.array([axis, sign])
            self.memory["side"] = side
            if self.phase >= 2:
                self.goto_phase(0)  # a new side needs a new approach
        axis, sign = int(side[0]), float(side[1])
        # n: push direction normal to the side (into the object), in the current pose and in the
        # initial pose (where the finger face is held).
        n = -sign * rot[:2, axis]
        n = n / np.linalg.norm(n)
        n_des = rot2(n, -err)
        t = np.array([-n[1], n[0]])
        # Push direction: towards the goal but at most MAX_SLIP off the side's normal.
        u = delta / max(dist, 1e-9)
        ang = float(np.arctan2(n[0] * u[1] - n[1] * u[0], n @ u))
        d = rot2(n, float(np.clip(ang, -MAX_SLIP, MAX_SLIP)))

        # Contact point on the side: off-centre by ROT_GAIN * err (positive err, i.e. turned
        # counter-clockwise, needs a clockwise torque: contact to the left of the push direction).
        # Keep at least half of the finger face on the side.
        side_half = float(half[1 - axis])
        max_off = max(0.0, side_half - 0.5 * PAD_HALF_WIDTH)
        offset = float(np.clip(ROT_GAIN * err, -max_off, max_off))
        contact = obj[:2] - n * (float(half[axis]) + PAD_HALF_DEPTH) + t * offset
        approach = obj[:2] - n * (support_distance(half, rot, n) + PAD_HALF_DEPTH + CLEARANCE)
        approach = approach + t * offset
        yaw = face_yaw(n_des)
        push_z = MIN_TCP_Z + 0.002
        safe_z = push_z + SAFE_LIFT

        # The tool centre sits a few mm from the commanded hand target (depending on yaw); correct
        # waypoints by the offset measured in free space so the fingers land where planned.
        if self.phase < 3 or "tcp_off" not in self.memory:
            self.memory["tcp_off"] = env.target - tcp
        off = self.memory["tcp_off"]

        if self.phase == 3:
            rel = tcp[:2] - obj[:2]
            lateral = float(rel @ t) - offset
            along = float(rel @ n)
            if abs(lateral) > REALIGN or along > -float(half[axis]) * 0.5:
                self.goto_phase(0)  # off the line: re-approach from behind
        if self.phase == 0:
            if self.phase_ticks == 0 and low:
                self.memory["lift_xy"] = env.target[:2] + away * BACKOFF
                return Waypoint(np.array([*self.memory["lift_xy"], env.target[2]]), 1.0, "pushing")
            if tcp[2] < safe_z - 0.01 and np.linalg.norm(tcp[:2] - approach) > 0.01:
                # Turn the hand only once it is above the object, not while lifting beside it.
                xy = self.memory.get("lift_xy", env.target[:2])
                return Waypoint(np.array([*xy, safe_z]), 1.0, "pushing")
            self.memory.pop("lift_xy", None)
            self.next_phase()
        if self.phase == 1:
            close = np.linalg.norm(tcp[:2] - approach) < 0.005 and abs(env.yaw - yaw) < 0.05
            if not close or self.phase_ticks < 1:
                return Waypoint(np.array([*approach, safe_z]) + off, 1.0, "pushing", yaw)
            self.next_phase()
        if self.phase == 2:
            if tcp[2] > push_z + 0.006 and self.phase_ticks <= 8:
                return Waypoint(np.array([*approach, push_z]) + off, 1.0, "pushing", yaw)
            self.next_phase()
        step = SLOW_STEP if dist < SLOW_RADIUS else PUSH_STEP
        step = min(step, max(float(delta @ d), 0.0) + 0.003)
        return Waypoint(np.array([*(contact + d * step), push_z]) + off, 1.0, "pushing", yaw)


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
        return predicates.pushed(
            traj, scenario.goal["goal_xy"], a.pos_tol, a.rot_tol_deg, a.symmetry
        )


for _asset in ("block", "book", "eraser"):
    register(Push(_asset))
