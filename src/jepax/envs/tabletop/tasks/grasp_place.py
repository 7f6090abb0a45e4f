"""Grasp-move-place (battery, block, can, tennis ball) and stacking (battery-on-phone,
block-on-book, eraser-on-block).

Both share one pick-and-place expert: approach above the object, descend, close, lift and hold
(the grasping subtask ends after a 1 s hold), carry above the target, lower, release, retreat;
stacking adds a 2 s settle window with the gripper open. The expert replans at every tick from
the current poses: it tracks the object while approaching, corrects the carried object's offset
from the tool centre when placing, and goes back to re-grasp if the object is dropped.
"""

from __future__ import annotations

import numpy as np

from jepax.envs.tabletop import predicates
from jepax.envs.tabletop.env import Placement, TabletopEnv
from jepax.envs.tabletop.rotations import quat_to_mat, quat_yaw
from jepax.envs.tabletop.tasks.base import (
    FINGER_REACH,
    MIN_TCP_Z,
    TABLE_HI,
    TABLE_LO,
    Expert,
    Scenario,
    TaskConfig,
    Waypoint,
    footprint_radius,
    grasp_yaw,
    register,
    rest_height,
    sample_layout,
)

LIFT = 0.10
"""Lift height above the grasp (m): twice the grasp predicate's 5 cm."""
HOLD_TICKS = 5
"""Hold the lifted object this many ticks (5 x 250 ms) so the 1 s grasp window is covered."""
CLOSE_TICKS = 2
RELEASE_TICKS = 2
SETTLE_TICKS = 9
"""Stacking: > 2 s of open-gripper settling before the episode ends."""


class PickPlaceExpert(Expert):
    """Phases: 0 above, 1 descend, 2 close, 3 lift, 4 hold | 5 carry, 6 lower, 7 release,
    8 retreat, 9 settle (stacking only)."""

    def __init__(self, task, scenario, noise, place_label: str, settle: bool):
        super().__init__(task, scenario, noise)
        self.place_label = place_label
        self.settle = settle
        self.asset = task.assets[0]

    def _place_target(self, env: TabletopEnv) -> np.ndarray:
        return self.task.place_target(env, self.scenario)

    def plan(self, env: TabletopEnv) -> Waypoint | None:
        obj = env.obj_pos(0)
        tcp = env.tcp()
        grasp_label = self.task.subtasks[0]
        yaw = grasp_yaw(self.asset, env.obj_rot(0))
        grasp_z = max(obj[2], MIN_TCP_Z)
        clear_z = max(obj[2] + self.asset.half_extents[2] + FINGER_REACH + 0.03, 0.14)
        p = self.phase
        if p == 5 and obj[2] < self.memory["z0"] + 0.02:
            self.goto_phase(0)  # dropped while carrying: replan from scratch
            p = 0
        if p == 0:  # above the object
            if np.linalg.norm(tcp[:2] - obj[:2]) < 0.012 and tcp[2] > clear_z - 0.03:
                self.next_phase()
            else:
                return Waypoint(np.array([obj[0], obj[1], clear_z]), -1.0, grasp_label, yaw)
        if self.phase == 1:  # descend around it
            if np.linalg.norm(tcp - [obj[0], obj[1], grasp_z]) < 0.008 or self.phase_ticks > 8:
                self.next_phase()
                self.memory["z0"] = np.array(self.task.initial_z(self.scenario))
            else:
                return Waypoint(np.array([obj[0], obj[1], grasp_z]), -1.0, grasp_label, yaw)
        if self.phase == 2:  # close
            if self.phase_ticks >= CLOSE_TICKS:
                self.next_phase()
                self.memory["lift_xy"] = tcp[:2].copy()
                self.memory["lift_z"] = tcp[2] + LIFT
            else:
                return Waypoint(tcp, 1.0, grasp_label)
        if self.phase == 3:  # lift
            goal = np.array([*self.memory["lift_xy"], self.memory["lift_z"]])
            if np.linalg.norm(tcp - goal) < 0.01 or self.phase_ticks > 8:
                self.next_phase()
            else:
                return Waypoint(goal, 1.0, grasp_label)
        if self.phase == 4:  # hold still (the grasp predicate's 1 s window)
            if self.phase_ticks >= HOLD_TICKS:
                self.next_phase()
            else:
                return Waypoint(
                    np.array([*self.memory["lift_xy"], self.memory["lift_z"]]), 1.0, grasp_label
                )
        target = self._place_target(env)
        in_hand = obj - tcp  # replanned offset of the carried object from the tool centre
        if self.phase == 5:  # carry above the target
            goal = np.array(
                [
                    *(target[:2] - in_hand[:2]),
                    max(self.memory["lift_z"], target[2] - in_hand[2] + 0.04),
                ]
            )
            if np.linalg.norm(tcp[:2] - goal[:2]) < 0.008 or self.phase_ticks > 12:
                self.next_phase()
            else:
                return Waypoint(goal, 1.0, self.place_label)
        if self.phase == 6:  # lower onto the target
            goal = target - in_hand + [0, 0, 0.004]
            goal[2] = max(goal[2], MIN_TCP_Z)
            if np.linalg.norm(tcp - goal) < 0.006 or self.phase_ticks > 8:
                self.next_phase()
            else:
                return Waypoint(goal, 1.0, self.place_label)
        if self.phase == 7:  # release
            if self.phase_ticks >= RELEASE_TICKS:
                self.next_phase()
                self.memory["retreat"] = tcp + [0, 0, 0.08]
            else:
                return Waypoint(tcp, -1.0, self.place_label)
        if self.phase == 8:  # retreat upwards
            if self.phase_ticks >= 3:
                self.next_phase()
            else:
                return Waypoint(self.memory["retreat"], -1.0, self.place_label)
        if self.phase == 9 and self.settle:  # let the stack settle, gripper open
            if self.phase_ticks < SETTLE_TICKS:
                return Waypoint(self.memory["retreat"], -1.0, self.place_label)
        return None


class GraspPlace(TaskConfig):
    """Pick the object up and place it at a target on the table."""

    group = "grasp_move_place"
    subtasks = ("grasping", "placement")
    max_steps = 400

    def __init__(self, asset_name: str):
        self.name = f"pick-place-{asset_name.replace('_', '-')}"
        self.asset_names = (asset_name,)

    def sample(self, rng: np.random.Generator) -> Scenario:
        asset = self.assets[0]
        r = footprint_radius(asset)
        for _ in range(100):
            start = rng.uniform(TABLE_LO + r, TABLE_HI - r)
            goal = rng.uniform(TABLE_LO + r, TABLE_HI - r)
            if 0.10 <= np.linalg.norm(goal - start) <= 0.25:
                break
        yaw = float(rng.uniform(-np.pi, np.pi))
        z = rest_height(asset)
        return Scenario(
            [Placement(np.array([*start, z]), yaw)],
            {"target_pos": np.array([*goal, z]), "target_rot": quat_to_mat(quat_yaw(yaw))},
        )

    def initial_z(self, scenario: Scenario) -> float:
        return float(scenario.placements[0].pos[2])

    def place_target(self, env: TabletopEnv, scenario: Scenario) -> np.ndarray:
        return scenario.goal["target_pos"]

    def make_expert(self, scenario, noise):
        return PickPlaceExpert(self, scenario, noise, place_label="placement", settle=False)

    def success(self, traj, scenario, subtask):
        a = self.assets[0]
        if subtask == "grasping":
            return predicates.grasped(traj)
        if subtask == "placement":
            return predicates.placed(
                traj,
                scenario.goal["target_pos"],
                scenario.goal["target_rot"],
                a.pos_tol,
                a.rot_tol_deg,
                a.symmetry,
            )
        raise ValueError(f"{self.name} has no subtask {subtask!r}")


class Stack(TaskConfig):
    """Put the top object (slot 0) on the base object (slot 1)."""

    group = "stacking"
    subtasks = ("stacking",)
    max_steps = 450

    def __init__(self, top: str, base: str):
        self.name = f"stack-{top}-on-{base}"
        self.asset_names = (top, base)

    def sample(self, rng):
        top, base = self.assets
        xy = sample_layout(rng, self.assets, margin=0.04)
        return Scenario(
            [
                Placement(np.array([*xy[0], rest_height(top)]), float(rng.uniform(-np.pi, np.pi))),
                Placement(np.array([*xy[1], rest_height(base)]), float(rng.uniform(-np.pi, np.pi))),
            ]
        )

    def initial_z(self, scenario):
        return float(scenario.placements[0].pos[2])

    def place_target(self, env, scenario):
        top, base = self.assets
        b = env.obj_pos(1)
        return np.array([b[0], b[1], b[2] + base.half_extents[2] + top.half_extents[2] + 0.003])

    def make_expert(self, scenario, noise):
        return PickPlaceExpert(self, scenario, noise, place_label="stacking", settle=True)

    def success(self, traj, scenario, subtask):
        if subtask != "stacking":
            raise ValueError(f"{self.name} has no subtask {subtask!r}")
        return predicates.stacked(traj, base_symmetry=self.assets[1].symmetry)


for _asset in ("battery", "block", "can", "tennis_ball"):
    register(GraspPlace(_asset))
for _top, _base in (("battery", "phone"), ("block", "book"), ("eraser", "block")):
    register(Stack(_top, _base))
