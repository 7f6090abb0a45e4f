"""Tossing (battery, block, eraser, tennis ball into the carton).

The object and the carton stand on the table. The expert grasps the object, lifts it clear of
the carton's rim, backs off to a run-up point on the far side of the object and then sweeps the
hand over the carton at a steady TOSS_SPEED, opening the gripper while it is still moving: the
object is released above the interior, RELEASE_LEAD before the centre (it keeps the hand's
horizontal velocity while it falls), drops in and comes to rest. The hand then retreats upwards
and waits, gripper open, until the object is at rest.

"Toss" here is a release in flight from a short height (the object's bottom ~TOSS_CLEARANCE
above the rim), not a ballistic throw: Meta-World's position-controlled gripper cannot fling an
object, and a drop during a moving sweep is what produces the characteristic dynamics (release
with horizontal velocity, fall, bounce against the walls) the world model has to learn.

The expert replans every tick from the current poses: it tracks the object while approaching,
carries it with the measured in-hand offset, times the release from the object's measured
position, and goes back to re-grasp if the object is dropped before the release point.
Success (paper Table 7): the object is inside the carton's interior, at rest, at the end of the
trajectory (`predicates.inside_container`).
"""

from __future__ import annotations

import numpy as np

from jepax.envs.tabletop import predicates
from jepax.envs.tabletop.assets import Asset, get_asset
from jepax.envs.tabletop.env import Placement, TabletopEnv
from jepax.envs.tabletop.tasks.base import (
    FINGER_REACH,
    MIN_TCP_Z,
    Expert,
    Scenario,
    TaskConfig,
    Waypoint,
    grasp_yaw,
    register,
    rest_height,
    sample_layout,
)

CONTAINER = "carton"
CONTAINER_SLOT = 1

TOSS_CLEARANCE = 0.05
"""Height of the carried object's bottom (and of the fingertips) above the rim (m)."""
RUNUP = 0.08
"""Distance from the carton's centre at which the constant-speed sweep starts (m)."""
TOSS_SPEED = 0.12
"""Speed of the hand *target* during the sweep (m/s). The hand, still catching up from the
run-up, releases the object at ~0.18-0.2 m/s (measured): fast enough to be a toss, slow enough
that the object does not bounce out over the 6 cm walls."""
RELEASE_LEAD = 0.03
"""Open the gripper when the object is this far before the carton's centre along the sweep (m):
it drifts ~TOSS_SPEED x (fall + opening time) ~ 3 cm further while it falls."""
LAYOUT_MARGIN = 0.07
"""Gap between the footprints of object and carton (m): the open fingers (~10 cm apart) must
descend around the object without touching the carton's walls."""
CLOSE_TICKS = 2
OPEN_TICKS = 2
"""Ticks (250 ms each) the gripper keeps moving along the sweep after the release command."""
RETREAT = 0.08
SETTLE_TICKS = 8
"""Wait at most this many ticks after the retreat for the object to come to rest."""
REST_SPEED = 0.01
"""The object counts as settled below this speed (m/s)."""
TICK = 0.25
"""Seconds per replanning tick (CHUNK x 50 ms)."""


def container_interior(asset: Asset) -> tuple[tuple[float, float], float, float]:
    """(inner half-size xy, floor top z, rim z) of a 5-box container, in its canonical frame.

    Read from the asset's primitives (floor first, then the +x and +y walls; see
    `assets._container`) so the predicate follows the geometry if the carton changes.
    """
    floor, wall_x, _, wall_y, _ = asset.parts
    inner_x = wall_x.pos[0] - wall_x.size[0]
    inner_y = wall_y.pos[1] - wall_y.size[1]
    floor_top = floor.pos[2] + floor.size[2]
    return (float(inner_x), float(inner_y)), float(floor_top), float(asset.half_extents[2])


class TossExpert(Expert):
    """Phases: 0 above, 1 descend, 2 close, 3 lift, 4 run-up, 5 sweep, 6 release (still moving),
    7 retreat, 8 settle."""

    def __init__(self, task, scenario, noise):
        super().__init__(task, scenario, noise)
        self.asset = task.assets[0]
        self.carton = task.assets[CONTAINER_SLOT]

    def plan(self, env: TabletopEnv) -> Waypoint | None:
        obj, tcp = env.obj_pos(0), env.tcp()
        half_z = self.asset.half_extents[2]
        carton = env.obj_pos(CONTAINER_SLOT)
        rim = carton[2] + self.carton.half_extents[2]
        # Carry height: object bottom and fingertips TOSS_CLEARANCE above the rim.
        carry_z = rim + TOSS_CLEARANCE + max(FINGER_REACH, half_z + float(self.memory.get("dz", 0)))
        yaw = grasp_yaw(self.asset, env.obj_rot(0))
        grasp_z = max(obj[2], MIN_TCP_Z)
        clear_z = max(obj[2] + half_z + FINGER_REACH + 0.03, 0.14)
        label = "tossing"
        if 3 <= self.phase <= 5 and np.linalg.norm(obj - tcp) > 0.04:
            self.goto_phase(0)  # dropped before the release point: grasp it again
        if self.phase == 0:  # above the object
            if np.linalg.norm(tcp[:2] - obj[:2]) < 0.012 and tcp[2] > clear_z - 0.03:
                self.next_phase()
            else:
                return Waypoint(np.array([obj[0], obj[1], clear_z]), -1.0, label, yaw)
        if self.phase == 1:  # descend around it
            if np.linalg.norm(tcp - [obj[0], obj[1], grasp_z]) < 0.008 or self.phase_ticks > 8:
                self.next_phase()
            else:
                return Waypoint(np.array([obj[0], obj[1], grasp_z]), -1.0, label, yaw)
        if self.phase == 2:  # close
            if self.phase_ticks >= CLOSE_TICKS:
                self.next_phase()
                self.memory["lift_xy"] = tcp[:2].copy()
            else:
                return Waypoint(tcp, 1.0, label)
        # In-hand offset, replanned: tool centre above the object's centre by dz.
        self.memory["dz"] = np.array(tcp[2] - obj[2])
        if self.phase == 3:  # lift straight up, clear of the rim
            goal = np.array([*self.memory["lift_xy"], carry_z])
            if tcp[2] > carry_z - 0.01 or self.phase_ticks > 8:
                self.next_phase()
                direction = carton[:2] - obj[:2]
                self.memory["dir"] = direction / max(float(np.linalg.norm(direction)), 1e-9)
            else:
                return Waypoint(goal, 1.0, label)
        direction = self.memory.get("dir", np.array([1.0, 0.0]))
        in_hand = obj[:2] - tcp[:2]
        if self.phase == 4:  # to the run-up point (between object and carton), full speed
            start = carton[:2] - direction * RUNUP - in_hand
            if np.linalg.norm(tcp[:2] - start) < 0.01 or self.phase_ticks > 12:
                self.next_phase()
            else:
                return Waypoint(np.array([*start, carry_z]), 1.0, label)
        step = direction * TOSS_SPEED * TICK
        if self.phase == 5:  # constant-speed sweep over the carton
            # Where the object will be at the end of this tick, measured along the sweep.
            ahead = float((obj[:2] + step - carton[:2]) @ direction)
            if ahead >= -RELEASE_LEAD or self.phase_ticks > 12:
                self.next_phase()
            else:
                return Waypoint(np.array([*(env.target[:2] + step), carry_z]), 1.0, label)
        if self.phase == 6:  # release while still moving
            if self.phase_ticks >= OPEN_TICKS:
                self.next_phase()
                self.memory["retreat"] = np.array([*tcp[:2], tcp[2] + RETREAT])
            else:
                return Waypoint(np.array([*(env.target[:2] + step), carry_z]), -1.0, label)
        if self.phase == 7:  # straight up, out of the way
            if self.phase_ticks >= 3:
                self.next_phase()
            else:
                return Waypoint(self.memory["retreat"], -1.0, label)
        if self.phase == 8:  # wait, gripper open, until the object has settled
            if env.obj_speed(0) > REST_SPEED and self.phase_ticks < SETTLE_TICKS:
                return Waypoint(self.memory["retreat"], -1.0, label)
            # One more tick so the rest window of the predicate sees a still object.
            if self.phase_ticks < 2:
                return Waypoint(self.memory["retreat"], -1.0, label)
        return None


class Toss(TaskConfig):
    """Toss the object (slot 0) into the carton (slot 1)."""

    group = "tossing"
    subtasks = ("tossing",)
    max_steps = 400

    def __init__(self, asset_name: str):
        self.name = f"toss-{asset_name.replace('_', '-')}"
        self.asset_names = (asset_name, CONTAINER)
        self.interior = container_interior(get_asset(CONTAINER))

    def sample(self, rng: np.random.Generator) -> Scenario:
        obj, carton = self.assets
        xy = sample_layout(rng, self.assets, margin=LAYOUT_MARGIN)
        return Scenario(
            [
                Placement(np.array([*xy[0], rest_height(obj)]), float(rng.uniform(-np.pi, np.pi))),
                Placement(
                    np.array([*xy[1], rest_height(carton)]), float(rng.uniform(-np.pi, np.pi))
                ),
            ]
        )

    def make_expert(self, scenario, noise):
        return TossExpert(self, scenario, noise)

    def success(self, traj, scenario, subtask):
        if subtask != "tossing":
            raise ValueError(f"{self.name} has no subtask {subtask!r}")
        inner, floor_top, rim = self.interior
        return predicates.inside_container(traj, CONTAINER_SLOT, inner, floor_top, rim)


for _asset in ("battery", "block", "eraser", "tennis_ball"):
    register(Toss(_asset))
