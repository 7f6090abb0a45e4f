"""Peg / plug insertion (peg-align-insert, peg-insert-pull, plug-insert).

The hole fixtures (`peg_block`: a 26 mm square cavity 46 mm deep; `socket`: a 20 x 28 mm cavity
26 mm deep) are heavy free bodies built from boxes (MuJoCo collides meshes by their convex hull).
The configurations:

* ``peg-align-insert``: the 22 mm square, 8 cm long peg stands upright on the table at a random
  yaw; the block has another random yaw. The expert grasps the peg, lifts it, turns it so its
  faces line up with the cavity's (modulo the peg's 90-degree symmetry), centres it over the
  cavity and inserts it vertically to the floor, then lets go.
* ``peg-insert-pull``: the peg starts *seated in a first block* and must go into a second one.
  The expert pulls it straight out (the "pull": extracting a close-fitting peg along its axis
  without dragging the block), carries it over, aligns and inserts it as above. This reading
  keeps the paper's statement that the peg configurations contribute only to the insertion family
  (one subtask, ``insertion``, ending with the peg inserted), while adding the extraction
  dynamics that plain insertion lacks. (The alternative reading, insert and then pull out again,
  would end every episode with the peg *outside* the cavity, so the insertion predicate at
  termination could never hold.)
* ``plug-insert``: the 16 x 24 mm plug stands on the table; it goes into the socket (modulo its
  180-degree symmetry; only ~8 degrees of yaw clearance, so the alignment is closed-loop). It is
  grasped across its 24 mm side: the 16 mm side is narrower than the closed gripper's gap.

The expert replans every tick from the measured poses: the alignment acts on the peg's *bottom*
point and measured yaw (so any slip or tilt in the grasp is corrected), the hand target is moved
by the remaining error (which also cancels the hand's sag under the weld), and the downward
correction per tick is bounded so a jammed peg is pushed gently, never hard enough to drag the
fixture. The grasp is placed high on the peg, with the fingertips kept FINGER_CLEAR above every
fixture, so the fingers never touch a fixture even at full depth.

Success (paper Table 7, `predicates.inserted`): insertion depth >= 90% of the cavity depth, axis
tilt <= 3 degrees, gripper open at termination.
"""

from __future__ import annotations

import numpy as np

from jepax.envs.tabletop import predicates
from jepax.envs.tabletop.assets import Asset, get_asset
from jepax.envs.tabletop.env import YAW_LIMIT, Placement, TabletopEnv
from jepax.envs.tabletop.rotations import mat_yaw
from jepax.envs.tabletop.tasks.base import (
    FINGER_REACH,
    Expert,
    Scenario,
    TaskConfig,
    Waypoint,
    register,
    rest_height,
    sample_layout,
)

PEG_SLOT = 0
HOLE_SLOT = 1
"""Slot of the target fixture; peg-insert-pull's source block is slot 2."""

GRASP_OVERLAP = 0.028
"""How far the fingertips reach down the peg from its top (m): the pads hold this much of it."""
FINGER_CLEAR = 0.006
"""Lowest fingertip height above any fixture's top (m): the fingers never touch a fixture, so the
peg can go to full depth while held."""
LIFT_CLEAR = 0.03
"""Carry height of the peg's bottom above the fixtures' tops (m)."""
PRE_INSERT = 0.006
"""Pause with the peg's bottom this far above the cavity's mouth to finish aligning (m)."""
INSERT_GAP = 0.002
"""Release with the peg's bottom this far above the cavity floor (m): it drops the rest."""
ALIGN_TOL = 0.0012
"""Lateral error of the peg's bottom from the cavity axis tolerated before descending (m)."""
YAW_TOL = np.radians(2.0)
"""Yaw error tolerated before descending (the plug has ~8 degrees of clearance)."""
PULL_STEP = 0.008
"""Upward hand motion per tick (m) while the peg is still in a cavity: a fast pull drags the
block along by friction, a slow, centred one does not."""
MAX_DESCENT = 0.01
"""Largest downward correction of the hand target per tick while inserting (m): bounds the
force on a jammed peg, so the fixture is not pushed."""
LAYOUT_MARGIN = 0.05
"""Gap between footprints (m): room for the open fingers around the peg."""
SOURCE_YAW_JITTER = np.radians(5.0)
"""peg-insert-pull: the seated peg's yaw differs from its block's by up to this much."""
CLOSE_TICKS = 2
OPEN_TICKS = 2
RETREAT = 0.06
SETTLE_TICKS = 2

MIN_GRASP_WIDTH = 0.02
"""Narrowest object width the fingers can hold: their joints stop with ~17.7 mm between the pads."""
CLOSED_CENTRE = 0.005
"""Offset of the closed fingers' centre from the hand centre along the hand's +y axis (m,
measured): the left finger's joint range (3 cm) is shorter than the right finger's (4 cm), and on
objects as narrow as the peg and the plug both fingers end at their joint stops (the soft contacts
give), so the object is pushed to that centre. The expert offsets the open hand by it, so the
fingers close on the peg without pushing it (a seated peg would otherwise drag its block)."""

YAW_PERIOD = {"z4": np.pi / 2, "z2": np.pi, "none": 2 * np.pi}
"""Period of the peg's planar symmetry: how far apart equivalent alignments are."""


def cavity(asset: Asset) -> tuple[tuple[float, float], float, float]:
    """(cavity half-size xy, floor top z, cavity top z) of a box-built hole fixture.

    Read from its primitives (floor first, then the +x and +y walls; `assets._frame_with_hole`)
    in the fixture's canonical frame, so the predicate follows the geometry.
    """
    floor, wall_x, _, wall_y, _ = asset.parts
    half = (float(wall_x.pos[0] - wall_x.size[0]), float(wall_y.pos[1] - wall_y.size[1]))
    return half, float(floor.pos[2] + floor.size[2]), float(asset.half_extents[2])


def close_yaw(asset: Asset, obj_rot: np.ndarray) -> float:
    """Hand yaw that closes the fingers across the object's narrowest graspable side.

    Like `base.grasp_yaw`, but a side narrower than MIN_GRASP_WIDTH is skipped (the plug's 16 mm
    side would pass through the closed fingers). At yaw y the fingers close along
    (-sin y, cos y), so closing along the object's y axis means y = object yaw.
    """
    obj_yaw = mat_yaw(obj_rot)
    hx, hy = asset.half_extents[:2]
    sides = [(2 * hy, obj_yaw), (2 * hx, obj_yaw + np.pi / 2)]  # (width, closing yaw)
    graspable = [s for s in sides if s[0] >= MIN_GRASP_WIDTH] or sides
    _, yaw = min(graspable)
    return float(np.clip(wrap_period(yaw, YAW_PERIOD[asset.symmetry]), -YAW_LIMIT, YAW_LIMIT))


def wrap_period(a: float, period: float) -> float:
    """`a` wrapped to [-period/2, period/2)."""
    return float((a + period / 2) % period - period / 2)


class InsertExpert(Expert):
    """Phases: 0 above, 1 descend, 2 close, 3 lift (pull out), 4 carry and align, 5 lower to the
    mouth, 6 insert, 7 release, 8 retreat, 9 settle."""

    def __init__(self, task, scenario, noise):
        super().__init__(task, scenario, noise)
        self.peg = task.assets[PEG_SLOT]
        self.half_len = self.peg.half_extents[2]
        self.period = YAW_PERIOD[self.peg.symmetry]
        self.fixtures = [i for i, a in enumerate(task.assets) if a.fixture]

    def peg_bottom(self, env: TabletopEnv) -> np.ndarray:
        """The peg's lower end point (world), along its own axis."""
        axis = env.obj_rot(PEG_SLOT)[:, 2]
        axis = axis if axis[2] >= 0 else -axis
        return env.obj_pos(PEG_SLOT) - axis * self.half_len

    def fixture_top(self, env: TabletopEnv) -> float:
        return max(env.obj_pos(i)[2] + self.task.assets[i].half_extents[2] for i in self.fixtures)

    def seated_in(self, env: TabletopEnv, bottom: np.ndarray) -> int | None:
        """Slot of the fixture whose cavity holds the peg's bottom, or None."""
        half_xy, _, cavity_top = self.task.cavity
        for i in self.fixtures:
            local = env.obj_rot(i).T @ (bottom - env.obj_pos(i))
            if (
                abs(local[0]) <= half_xy[0]
                and abs(local[1]) <= half_xy[1]
                and local[2] < cavity_top
            ):
                return i
        return None

    def aligned_yaw(self, env: TabletopEnv) -> tuple[float, float]:
        """Hand yaw target that lines the peg's faces up with the cavity's, and the yaw error."""
        err = wrap_period(
            mat_yaw(env.obj_rot(HOLE_SLOT)) - mat_yaw(env.obj_rot(PEG_SLOT)), self.period
        )
        yaw = env.yaw + err
        # An equivalent alignment one period away keeps the wrist in its range.
        if yaw > YAW_LIMIT:
            yaw -= self.period
        elif yaw < -YAW_LIMIT:
            yaw += self.period
        return yaw, err

    def plan(self, env: TabletopEnv) -> Waypoint | None:
        peg, tcp = env.obj_pos(PEG_SLOT), env.tcp()
        label = "insertion"
        top = self.fixture_top(env)
        peg_top = peg[2] + self.half_len
        fingertip = max(peg_top - GRASP_OVERLAP, top + FINGER_CLEAR)
        grasp_z = fingertip + FINGER_REACH
        if 3 <= self.phase <= 6 and np.linalg.norm(peg[:2] - tcp[:2]) > 0.02:
            self.goto_phase(0)  # lost the peg: grasp it again
        if self.phase <= 1:
            yaw = close_yaw(self.peg, env.obj_rot(PEG_SLOT))
            # Put the hand where the fingers will meet around the peg (see CLOSED_CENTRE).
            grasp_xy = peg[:2] - CLOSED_CENTRE * np.array([-np.sin(yaw), np.cos(yaw)])
        if self.phase == 0:  # above the peg
            above = np.array([*grasp_xy, grasp_z + 0.04])
            if np.linalg.norm(tcp - above) < 0.01 and abs(env.yaw - yaw) < 0.03:
                self.next_phase()
            else:
                return Waypoint(above, -1.0, label, yaw)
        if self.phase == 1:  # descend around it
            goal = np.array([*grasp_xy, grasp_z])
            if np.linalg.norm(tcp - goal) < 0.004 or self.phase_ticks > 8:
                self.next_phase()
            else:
                return Waypoint(goal, -1.0, label, yaw)
        if self.phase == 2:  # close
            if self.phase_ticks >= CLOSE_TICKS:
                self.next_phase()
                self.memory["lift_xy"] = env.target[:2].copy()
            else:
                return Waypoint(env.target.copy(), 1.0, label)

        bottom = self.peg_bottom(env)
        hole = env.obj_pos(HOLE_SLOT)
        _, floor_top, cavity_top = self.task.cavity
        mouth_z = hole[2] + cavity_top  # the fixture stays upright: its z axis is world z
        floor_z = hole[2] + floor_top
        carry_bottom = top + LIFT_CLEAR

        def target(bottom_goal: np.ndarray, max_down: float | None = None) -> np.ndarray:
            """Hand target that moves the peg's bottom to `bottom_goal` (remaining-error step)."""
            step = bottom_goal - bottom
            if max_down is not None:
                step[2] = max(step[2], -max_down)
            return env.target + step

        if self.phase == 3:  # lift straight up (for a seated peg: pull it out along its axis)
            goal = np.array([*self.memory["lift_xy"], env.target[2] + carry_bottom - bottom[2]])
            seated = self.seated_in(env, bottom)
            if seated is not None:
                # Pull slowly, keeping the peg centred on the cavity's axis so it does not rub.
                centre = env.obj_pos(seated)[:2]
                goal[:2] = env.target[:2] + centre - bottom[:2]
                goal[2] = min(goal[2], env.target[2] + PULL_STEP)
            if bottom[2] > carry_bottom - 0.005 or self.phase_ticks > 16:
                self.next_phase()
            else:
                return Waypoint(goal, 1.0, label)
        yaw, yaw_err = self.aligned_yaw(env)
        lateral = float(np.linalg.norm(bottom[:2] - hole[:2]))
        if self.phase == 4:  # carry over the cavity and align
            if (lateral < ALIGN_TOL and abs(yaw_err) < YAW_TOL and self.phase_ticks > 1) or (
                self.phase_ticks > 20
            ):
                self.next_phase()
            else:
                return Waypoint(target(np.array([*hole[:2], carry_bottom])), 1.0, label, yaw)
        if self.phase == 5:  # lower to the cavity's mouth, still aligning
            goal = np.array([*hole[:2], mouth_z + PRE_INSERT])
            if (abs(bottom[2] - goal[2]) < 0.002 and lateral < ALIGN_TOL) or self.phase_ticks > 8:
                self.next_phase()
            else:
                return Waypoint(target(goal, MAX_DESCENT), 1.0, label, yaw)
        if self.phase == 6:  # insert vertically to the floor
            goal = np.array([*hole[:2], floor_z + INSERT_GAP])
            if bottom[2] < goal[2] + 0.002 or self.phase_ticks > 10:
                self.next_phase()
            else:
                return Waypoint(target(goal, MAX_DESCENT), 1.0, label, yaw)
        if self.phase == 7:  # let go; the peg drops the last millimetres
            if self.phase_ticks >= OPEN_TICKS:
                self.next_phase()
                self.memory["retreat"] = env.target + [0.0, 0.0, RETREAT]
            else:
                return Waypoint(env.target.copy(), -1.0, label)
        if self.phase == 8:  # straight up, clear of the peg
            if self.phase_ticks >= 3:
                self.next_phase()
            else:
                return Waypoint(self.memory["retreat"], -1.0, label)
        if self.phase == 9 and self.phase_ticks < SETTLE_TICKS:
            return Waypoint(self.memory["retreat"], -1.0, label)
        return None


class Insert(TaskConfig):
    """Insert the peg (slot 0) into the hole fixture (slot 1), optionally pulling it out of a
    source fixture (slot 2) first."""

    group = "insertion"
    subtasks = ("insertion",)
    max_steps = 400

    def __init__(self, name: str, peg: str, hole: str, from_hole: bool = False):
        self.name = name
        self.from_hole = from_hole
        self.asset_names = (peg, hole, hole) if from_hole else (peg, hole)
        self.cavity = cavity(get_asset(hole))

    def sample(self, rng: np.random.Generator) -> Scenario:
        peg, hole = self.assets[:2]
        yaws = rng.uniform(-np.pi, np.pi, len(self.assets))
        if not self.from_hole:
            xy = sample_layout(rng, self.assets, margin=LAYOUT_MARGIN)
            return Scenario(
                [
                    Placement(np.array([*p, rest_height(a)]), y)
                    for p, a, y in zip(xy, self.assets, yaws, strict=True)
                ]
            )
        xy = sample_layout(rng, self.assets[1:], margin=LAYOUT_MARGIN)
        # The peg sits on the source block's cavity floor, roughly aligned with the cavity.
        _, floor_top, _ = self.cavity
        z = rest_height(hole) + floor_top + peg.half_extents[2] + 1e-4
        peg_yaw = yaws[2] + rng.uniform(-SOURCE_YAW_JITTER, SOURCE_YAW_JITTER)
        return Scenario(
            [
                Placement(np.array([*xy[1], z]), peg_yaw),
                Placement(np.array([*xy[0], rest_height(hole)]), yaws[1]),
                Placement(np.array([*xy[1], rest_height(hole)]), yaws[2]),
            ]
        )

    def make_expert(self, scenario, noise):
        return InsertExpert(self, scenario, noise)

    def success(self, traj, scenario, subtask):
        if subtask != "insertion":
            raise ValueError(f"{self.name} has no subtask {subtask!r}")
        half_xy, floor_top, cavity_top = self.cavity
        return predicates.inserted(
            traj,
            PEG_SLOT,
            HOLE_SLOT,
            cavity_depth=cavity_top - floor_top,
            cavity_top_z=cavity_top,
            cavity_half_xy=half_xy,
            peg_half_length=self.assets[PEG_SLOT].half_extents[2],
        )


register(Insert("peg-align-insert", "peg", "peg_block"))
register(Insert("peg-insert-pull", "peg", "peg_block", from_hole=True))
register(Insert("plug-insert", "plug", "socket"))
