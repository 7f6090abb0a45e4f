"""Righting / toppling (stand-up-can, stand-up-thermos, topple-battery, topple-can, topple-thermos).

This interaction group is part of the corpus (training data) but not one of the six evaluated
control families: its subtask labels "righting" and "toppling" come after the evaluated ones in
`FAMILIES` and are left out of `EVALUATED_FAMILIES`.

**Stand-up** (a cylinder lying on its side is stood on its end). The gripper is top-down with
yaw only, so the cylinder has to turn by 90 degrees *relative to the hand*, about the pad normal.
The expert pivots it in the grasp, with the table as the fulcrum: it closes the fingers across
the cylinder next to its +z end face with a moderate grip (GRIP_FORCE per pad, about a sixth of a
full grasp: the finger actuators are position servos, so the grip force is set by commanding the
fingers GRIP_SQUEEZE beyond their contact position), then swings the held point along the circle
about the far end's bottom rim, slightly pressed onto the table (PRESS) so that the rim stays put
as the pivot, until the cylinder stands on its far (-z) end under the hand; it opens the
fingers, lifts the hand and waits with the gripper open while the object settles. The arc is
replanned every tick from the measured pose: the commanded tilt leads the measured one by at
most MAX_LEAD, a pivot that slid is re-anchored, and if the grasp is lost or the cylinder falls
back down the expert grasps it again. The cylinder can turn in the pads only because its own
contact parameters govern its pad contacts (`assets.CYLINDER_CONTACT`: torsional friction 5 mm
instead of the pads' 0.1 m, with which the grasp is rigid about the pad normal and the cylinder is
carried along the arc, or dragged, instead of turning).

**Topple** (an upright cylinder is knocked over onto its side). The closed fingers form a flat
blade whose face is held normal to the sampled push direction; the expert lowers it behind the
object with its lower edge PUSH_DEPTH below the object's top and pushes slowly and horizontally:
pushed that high the object tips about its bottom rim (the tipping force is below the sliding
friction) instead of sliding. Once the object leans PAST_TIP beyond its tipping angle it falls
by itself; the expert lifts the blade, backs off and waits until the object has come to rest
(rolling friction stops a lying cylinder within centimetres). Push direction and position are
sampled so that the fallen object lies inside the table region.

Success is decided on the executed trajectory (`predicates.upright`, `predicates.lying`):
axis within 10 degrees of vertical (righting; gripper open) or within 15 degrees of horizontal
(toppling), at rest and on the table over the final second, modulo the asset's symmetry.
"""

from __future__ import annotations

import numpy as np

from jepax.data.batch import CHUNK
from jepax.envs.tabletop import predicates
from jepax.envs.tabletop.env import WORKSPACE_HI, WORKSPACE_LO, Placement, TabletopEnv
from jepax.envs.tabletop.rotations import quat_mul, quat_yaw, wrap_angle
from jepax.envs.tabletop.scene import ENV_DT, TABLE_Z
from jepax.envs.tabletop.tasks.base import (
    FINGER_REACH,
    MIN_TCP_Z,
    TABLE_HI,
    TABLE_LO,
    Expert,
    Scenario,
    TaskConfig,
    Waypoint,
    register,
    rest_height,
)
from jepax.envs.tabletop.tasks.pushing import CLEARANCE, PAD_HALF_DEPTH, face_yaw

# ------------------------------------------------------------------ standing up
FINGERS_OPEN_DISTANCE = 0.094
"""Distance between the finger pads' centres with both finger joints at 0, i.e. fully open (m;
Meta-World's Sawyer gripper, measured)."""
PAD_THICKNESS = 0.006
"""Thickness of one finger pad (m): pad centre to its contact face is half of it."""
FINGER_KP = 400.0
"""Gain of the finger position servos (`scene.scene_xml`): grip force per metre of command
beyond the contact position (N/m); the gripper action is the servo's set-point (m)."""
GRIP_FORCE = 60.0
"""Normal force per pad of the pivoting grasp (N), about a sixth of a full grasp: it carries the
lifted end and stays firm under the collection noise on the gripper channel, while the
cylinder's 5 mm torsional friction still lets the arc turn it in the pads (measured: 5 to 390 N
all stand both cylinders up without noise; the larger forces tolerate more noise)."""
GRIP_SQUEEZE = GRIP_FORCE / FINGER_KP
CLOSE_TICKS = 6
"""At most this many ticks to close the fingers."""

GRASP_INSET = 0.012
"""Distance of the pads' centre line from the cylinder's +z end face (m): the pads (3 cm wide)
hold the last ~2.5 cm of the cylinder, the longest lever for the swing."""
SWING_STEP = np.radians(6.0)
"""Commanded tilt added per tick (250 ms) along the arc: ~15 ticks from lying to standing."""
MAX_LEAD = np.radians(15.0)
"""The commanded tilt runs at most this far ahead of the measured one."""
PRESS = 0.003
"""The hand follows the arc this far below it (m), pressing the far end onto the table: the
extra normal force keeps the pivot from sliding away while the cylinder turns in the pads."""
PIVOT_SLIP = 0.01
"""Re-anchor the arc when the measured pivot has slid this far from it (m)."""
STAND_TILT = np.radians(88.0)
"""Measured tilt above the horizontal at which the cylinder counts as stood up."""
LOST_GRASP = 0.015
"""The grasp is lost when the tool centre is this far from where the grasp model puts it (m)."""
FALLEN_ELEVATION = np.radians(30.0)
"""After the release: an axis lower than this above the horizontal means the object fell over
again and has to be grasped anew."""
RELEASE_TICKS = 2
RETREAT = 0.08
"""Upward retreat of the open hand after a release (m)."""
SETTLE_MIN_TICKS = 5
"""Ticks with the gripper open after the retreat (> the predicates' 1 s rest window)."""
SETTLE_MAX_TICKS = 10
REST_SPEED = 0.01
"""The object counts as settled below this speed (m/s), measured over one tick."""
TICK = CHUNK * ENV_DT
"""Seconds per replanning tick (250 ms)."""

# ------------------------------------------------------------------ toppling
PUSH_DEPTH = 0.02
"""Height of the contact band below the object's top (m): the pads' lower edge sits this far
below it, so the push acts near the top and tips the object instead of sliding it."""
PUSH_STEP = 0.012
"""Advance of the blade per tick while pushing (m): 4.8 cm/s, quasi-static."""
PAST_TIP = np.radians(20.0)
"""Stop pushing once the object leans this far beyond its tipping angle atan(r / h)."""
MAX_PUSH_TICKS = 20
SAFE_LIFT = 0.06
"""Height above the push height at which the blade travels (m)."""
BACKOFF = 0.02
"""Horizontal retreat of the lifted blade from the fallen object (m)."""
FALL_MARGIN = 0.02
"""Clearance between the fallen object's far end and the table region's border (m)."""


def lying_quat(axis_yaw: float) -> np.ndarray:
    """Orientation of a cylinder lying on its side with its body z axis along
    (cos axis_yaw, sin axis_yaw, 0)."""
    about_y = np.array([np.cos(np.pi / 4), 0.0, np.sin(np.pi / 4), 0.0])  # body z -> world x
    return quat_mul(quat_yaw(axis_yaw), about_y)


def axis_yaw_grasp(u: np.ndarray) -> float:
    """Hand yaw whose fingers close across a horizontal axis u (fingers close along hand y)."""
    yaw = float(wrap_angle(np.arctan2(u[1], u[0])))
    if abs(yaw) > np.pi / 2:
        yaw = float(wrap_angle(yaw + np.pi))
    return yaw


def contact_command(diameter: float) -> float:
    """Finger set-point at which both pads just touch an object `diameter` wide (centred)."""
    return (FINGERS_OPEN_DISTANCE - PAD_THICKNESS - diameter) / 2


def settled(expert: Expert, env: TabletopEnv) -> bool:
    """Whether the object moved slower than REST_SPEED since the previous tick.

    Measured from positions, not from `env.obj_speed`: a cylinder standing on its end rests on
    a single contact point and its velocity chatters at ~1 cm/s while its pose stays put.
    """
    p = env.obj_pos(0)
    last = expert.memory.get("last_pos")
    expert.memory["last_pos"] = p
    return last is not None and float(np.linalg.norm(p - last)) < REST_SPEED * TICK


class StandUpExpert(Expert):
    """Phases: 0 above the +z end, 1 descend, 2 close, 3 swing about the far end's rim,
    4 release, 5 retreat, 6 settle."""

    def __init__(self, task, scenario, noise):
        super().__init__(task, scenario, noise)
        a = task.assets[0]
        self.radius = float(a.half_extents[0])
        self.half_len = float(a.half_extents[2])
        self.grip = contact_command(2 * self.radius) + GRIP_SQUEEZE
        self.label_name = task.subtasks[0]

    def tilt(self, u: np.ndarray) -> float:
        """Elevation of the body z axis above the horizontal, in the swing plane (rad)."""
        h = self.memory["h"]
        return float(np.arctan2(u[2], u[:2] @ h[:2]))

    def arc_point(self, pivot: np.ndarray, s: float, theta: float) -> np.ndarray:
        """Grasp point (on the axis, s from the far end face) at tilt theta about `pivot`."""
        h = self.memory["h"]
        z = np.array([0.0, 0.0, 1.0])
        u = np.cos(theta) * h + np.sin(theta) * z
        n = -np.sin(theta) * h + np.cos(theta) * z
        return pivot + s * u + self.radius * n

    def pivot(self, p: np.ndarray, u: np.ndarray, theta: float) -> np.ndarray:
        """The far end's rim point the cylinder turns about, projected onto the table."""
        h = self.memory["h"]
        n = -np.sin(theta) * h + np.cos(theta) * np.array([0.0, 0.0, 1.0])
        pivot = p - self.half_len * u - self.radius * n
        pivot[2] = TABLE_Z
        return pivot

    def plan(self, env: TabletopEnv) -> Waypoint | None:
        label = self.label_name
        p, rot, tcp = env.obj_pos(0), env.obj_rot(0), env.tcp()
        u = rot[:, 2]
        r, hl = self.radius, self.half_len
        if self.phase == 3 and "h" in self.memory:
            # Grasp model: the tool centre sits at a fixed world offset from a point of the axis.
            g = tcp - self.memory["offset"]
            along = float((g - p) @ u)
            lost = np.linalg.norm(g - (p + along * u)) > LOST_GRASP or along < 0
            if lost and self.tilt(u) < STAND_TILT - np.radians(10):
                self.goto_phase(0)  # dropped: grasp it again
        if self.phase == 6 and self.phase_ticks >= SETTLE_MIN_TICKS:
            if abs(u[2]) < np.sin(FALLEN_ELEVATION):
                self.goto_phase(0)  # fell over again: start over
        if self.phase == 0:  # above the +z end, fingers open, yaw across the axis
            flat = np.array([u[0], u[1], 0.0])
            flat /= max(float(np.linalg.norm(flat)), 1e-9)
            grasp = p + (hl - GRASP_INSET) * flat
            yaw = axis_yaw_grasp(flat)
            clear_z = max(p[2] + r + FINGER_REACH + 0.03, 0.12)
            self.memory["grasp"] = np.array([grasp[0], grasp[1], MIN_TCP_Z])
            self.memory["yaw"] = np.array(yaw)
            far = np.linalg.norm(tcp[:2] - grasp[:2]) > 0.01
            if far and tcp[2] < clear_z - 0.03:  # low (a re-grasp): lift first
                return Waypoint(np.array([*env.target[:2], clear_z]), -1.0, label)
            if far or abs(env.yaw - yaw) > 0.05 or self.phase_ticks < 1:
                return Waypoint(np.array([grasp[0], grasp[1], clear_z]), -1.0, label, yaw)
            self.next_phase()
        yaw = float(self.memory["yaw"])
        if self.phase == 1:  # descend beside the cylinder
            goal = self.memory["grasp"]
            if np.linalg.norm(tcp - goal) > 0.008 and self.phase_ticks <= 8:
                return Waypoint(goal, -1.0, label, yaw)
            self.next_phase()
        if self.phase == 2:  # close quickly to contact, holding it at the pivoting grip
            touching = env.finger_opening() <= 2 * r + PAD_THICKNESS + 0.002
            if not touching and self.phase_ticks < CLOSE_TICKS:
                return Waypoint(self.memory["grasp"], self.grip, label, yaw)
            # Grasp model, fixed for the swing: offset of the tool centre from the axis point
            # it holds, the swing plane's horizontal direction (far end -> held end) and the
            # hand-target-minus-tool-centre offset.
            along = float((tcp - p) @ u)
            self.memory["offset"] = tcp - (p + along * u)
            flat = np.array([u[0], u[1], 0.0])
            self.memory["h"] = flat / max(float(np.linalg.norm(flat)), 1e-9)
            self.memory["tcp_off"] = env.target - tcp
            self.memory.pop("pivot", None)
            self.next_phase()
            return Waypoint(env.target.copy(), self.grip, label, yaw)
        if self.phase == 3:  # swing the held end up about the far end's bottom rim
            theta = self.tilt(u)
            pivot = self.pivot(p, u, theta)
            if "pivot" not in self.memory:
                g = tcp - self.memory["offset"]
                self.memory["s"] = np.array(float((g - p) @ u) + hl)
                self.memory["theta"] = np.array(theta)
                self.memory["pivot"] = pivot
            if np.linalg.norm(pivot - self.memory["pivot"]) > PIVOT_SLIP:
                self.memory["pivot"] = pivot  # the far end slid: swing about where it is now
            # The commanded tilt advances steadily but never runs far ahead of the measured one.
            target = min(float(self.memory["theta"]) + SWING_STEP, theta + MAX_LEAD, np.pi / 2)
            self.memory["theta"] = np.array(target)
            goal = self.arc_point(self.memory["pivot"], float(self.memory["s"]), target)
            goal = goal + self.memory["offset"] + self.memory["tcp_off"] - [0.0, 0.0, PRESS]
            if theta < STAND_TILT and self.phase_ticks <= 30:
                return Waypoint(goal, self.grip, label, yaw)
            self.next_phase()
            self.memory["release"] = env.target.copy()
        if self.phase == 4:  # open the fingers where the hand is
            if self.phase_ticks < RELEASE_TICKS:
                return Waypoint(self.memory["release"], -1.0, label, yaw)
            self.next_phase()
            self.memory["retreat"] = self.memory["release"] + [0.0, 0.0, RETREAT]
        if self.phase == 5:  # straight up, out of the way
            if self.phase_ticks < 3:
                return Waypoint(self.memory["retreat"], -1.0, label, yaw)
            self.next_phase()
        if self.phase == 6:  # wait, gripper open, until the object has settled
            still = settled(self, env)
            if self.phase_ticks < SETTLE_MIN_TICKS or (
                not still and self.phase_ticks < SETTLE_MAX_TICKS
            ):
                return Waypoint(self.memory["retreat"], -1.0, label, yaw)
        return None


class ToppleExpert(Expert):
    """Phases: 0 lift and travel above the approach point, 1 descend behind the object,
    2 push near its top, 3 lift and back off, 4 settle."""

    def __init__(self, task, scenario, noise):
        super().__init__(task, scenario, noise)
        a = task.assets[0]
        self.radius = float(a.half_extents[0])
        self.half_len = float(a.half_extents[2])
        self.tip = float(np.arctan2(self.radius, self.half_len))
        self.label_name = task.subtasks[0]

    def plan(self, env: TabletopEnv) -> Waypoint | None:
        label = self.label_name
        d = np.asarray(self.scenario.goal["push_dir"], float)
        d = d / np.linalg.norm(d)
        p, rot, tcp = env.obj_pos(0), env.obj_rot(0), env.tcp()
        lean = float(np.arccos(np.clip(abs(rot[2, 2]), -1.0, 1.0)))
        yaw = face_yaw(d)
        top = 2 * self.half_len
        push_z = max(top - PUSH_DEPTH + FINGER_REACH, MIN_TCP_Z)
        safe_z = push_z + SAFE_LIFT
        if self.phase < 3 and lean > self.tip + PAST_TIP:
            self.goto_phase(3)  # it falls by itself from here
        if self.phase < 2 or "tcp_off" not in self.memory:
            self.memory["tcp_off"] = env.target - tcp
        off = self.memory["tcp_off"]
        approach = p[:2] - d * (self.radius + PAD_HALF_DEPTH + CLEARANCE)
        if self.phase == 0:  # up to the travel height, then over the approach point
            if tcp[2] < safe_z - 0.01 and np.linalg.norm(tcp[:2] - approach) > 0.01:
                return Waypoint(np.array([*env.target[:2], safe_z]), 1.0, label, yaw)
            close = np.linalg.norm(tcp[:2] - approach) < 0.006 and abs(env.yaw - yaw) < 0.05
            if not close or self.phase_ticks < 1:
                return Waypoint(np.array([*approach, safe_z]) + off, 1.0, label, yaw)
            self.next_phase()
        if self.phase == 1:  # lower the blade behind the object
            if tcp[2] > push_z + 0.006 and self.phase_ticks <= 8:
                return Waypoint(np.array([*approach, push_z]) + off, 1.0, label, yaw)
            self.next_phase()
            self.memory["push_xy"] = env.target[:2].copy()
        if self.phase == 2:  # slow horizontal push near the top
            if self.phase_ticks < MAX_PUSH_TICKS:
                self.memory["push_xy"] = self.memory["push_xy"] + d * PUSH_STEP
                return Waypoint(np.array([*self.memory["push_xy"], push_z]), 1.0, label, yaw)
            self.next_phase()
        if self.phase == 3:  # lift clear of the falling object, then back off above it
            if self.phase_ticks == 0:
                self.memory["back"] = env.target + [0.0, 0.0, SAFE_LIFT]
            if self.phase_ticks < 2:
                return Waypoint(self.memory["back"], 1.0, label, yaw)
            self.memory["back"] = np.array([*(env.target[:2] - d * BACKOFF), env.target[2]])
            self.next_phase()
        if self.phase == 4:  # wait until the object has come to rest
            still = settled(self, env)
            if self.phase_ticks < SETTLE_MIN_TICKS or (
                not still and self.phase_ticks < SETTLE_MAX_TICKS
            ):
                return Waypoint(self.memory["back"], 1.0, label, yaw)
        return None


def _inside(xy: np.ndarray, margin: float) -> bool:
    return bool(np.all(xy >= TABLE_LO + margin) and np.all(xy <= TABLE_HI - margin))


class StandUp(TaskConfig):
    """Stand a cylinder lying on its side upright on its end (+z up: "upright" is judged modulo
    the declared symmetry, rotations about the body axis, so the cylinder must not end upside
    down). The layout leaves room on the table for the cylinder where it will stand."""

    group = "righting_toppling"
    subtasks = ("righting",)
    max_steps = 400

    def __init__(self, asset_name: str):
        self.name = f"stand-up-{asset_name}"
        self.asset_names = (asset_name,)

    def sample(self, rng: np.random.Generator) -> Scenario:
        a = self.assets[0]
        r, hl = a.half_extents[0], a.half_extents[2]
        for _ in range(500):
            ang = float(rng.uniform(-np.pi, np.pi))
            u = np.array([np.cos(ang), np.sin(ang)])
            c = rng.uniform(TABLE_LO, TABLE_HI)
            stand = c - (hl + r) * u  # where it ends up standing (on its -z end)
            ends = (c + hl * u, c - hl * u)
            if _inside(stand, r) and all(_inside(e, r) for e in ends):
                break
        else:
            raise RuntimeError(f"{self.name}: no layout found")
        pos = np.array([c[0], c[1], r + 1e-4])
        return Scenario([Placement(pos, quat=lying_quat(ang))])

    def make_expert(self, scenario, noise):
        return StandUpExpert(self, scenario, noise)

    def success(self, traj, scenario, subtask):
        if subtask != "righting":
            raise ValueError(f"{self.name} has no subtask {subtask!r}")
        a = self.assets[0]
        return predicates.upright(traj, a.symmetry, a.half_extents)


class Topple(TaskConfig):
    """Knock an upright cylinder over onto its side, in the direction goal["push_dir"] (a unit
    planar vector, sampled so that the fallen cylinder lies inside the table region)."""

    group = "righting_toppling"
    subtasks = ("toppling",)
    max_steps = 300

    def __init__(self, asset_name: str):
        self.name = f"topple-{asset_name}"
        self.asset_names = (asset_name,)

    def sample(self, rng: np.random.Generator) -> Scenario:
        a = self.assets[0]
        r, hl = a.half_extents[0], a.half_extents[2]
        reach = PAD_HALF_DEPTH + CLEARANCE + 0.01  # the blade behind the object
        for _ in range(500):
            c = rng.uniform(TABLE_LO + r, TABLE_HI - r)
            ang = float(rng.uniform(-np.pi, np.pi))
            d = np.array([np.cos(ang), np.sin(ang)])
            fallen_end = c + d * (r + 2 * hl + FALL_MARGIN)
            behind = c - d * (r + reach)
            in_ws = np.all(behind >= WORKSPACE_LO[:2]) and np.all(behind <= WORKSPACE_HI[:2])
            if _inside(fallen_end, r) and in_ws:
                break
        else:
            raise RuntimeError(f"{self.name}: no layout found")
        pos = np.array([c[0], c[1], rest_height(a)])
        return Scenario([Placement(pos, float(rng.uniform(-np.pi, np.pi)))], {"push_dir": d})

    def make_expert(self, scenario, noise):
        return ToppleExpert(self, scenario, noise)

    def success(self, traj, scenario, subtask):
        if subtask != "toppling":
            raise ValueError(f"{self.name} has no subtask {subtask!r}")
        a = self.assets[0]
        return predicates.lying(traj, a.symmetry, a.half_extents)


for _asset in ("can", "thermos"):
    register(StandUp(_asset))
for _asset in ("battery", "can", "thermos"):
    register(Topple(_asset))
