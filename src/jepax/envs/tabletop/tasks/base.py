"""Configurations of the suite: the registry, scenarios and the waypoint-expert machinery.

A configuration (one row of paper Table 6, e.g. ``push-book``) fixes its assets (slot 0 is the
manipulated object), samples randomized initial layouts and goals, provides a scripted waypoint
expert that replans from the current state, labels every step with its subtask (the six evaluated
families grasping, stacking, insertion, placement, pushing, tossing, and righting / toppling,
which are training data only) and decides success of each
subtask from the executed physical trajectory.

Adding an interaction group means adding a module under `tasks/` that defines `TaskConfig`
subclasses and calls `register` - nothing in the framework changes.
"""

from __future__ import annotations

import abc
from dataclasses import dataclass, field

import numpy as np

from jepax.data.batch import ACTION_DIM, CHUNK
from jepax.data.noise import ExpertNoise
from jepax.envs.tabletop.assets import Asset, get_asset
from jepax.envs.tabletop.env import (
    POS_STEP,
    WORKSPACE_HI,
    WORKSPACE_LO,
    YAW_LIMIT,
    YAW_STEP,
    Placement,
    TabletopEnv,
)
from jepax.envs.tabletop.rotations import wrap_angle

EVALUATED_FAMILIES = ("grasping", "stacking", "insertion", "placement", "pushing", "tossing")
"""The six evaluated families: the subtasks control is evaluated on (scenario sampling, report)."""
FAMILIES = (*EVALUATED_FAMILIES, "righting", "toppling")
"""Every subtask label annotated within episodes; the corpus stores indices into this tuple, so
labels are only ever appended. "righting" and "toppling" (the righting/toppling group) are in the
corpus as training data but are not evaluated families."""

TABLE_LO = np.array([-0.2, 0.5])
TABLE_HI = np.array([0.2, 0.76])
"""Planar region where objects and goals are sampled (x, y)."""

FINGER_REACH = 0.045
"""The finger pads extend this far below the tool centre (m)."""
MIN_TCP_Z = 0.048
"""Lowest tool-centre height the experts command (fingertips just above the table)."""


@dataclass
class Scenario:
    """One sampled episode setup.

    Attributes:
        placements: initial pose of each slot's object.
        goal: task-specific goal quantities (e.g. "target_pos" (3,), "target_rot" (3, 3)).
    """

    placements: list[Placement]
    goal: dict[str, np.ndarray] = field(default_factory=dict)


@dataclass
class Waypoint:
    """Target of the current replan segment: tool-centre position, yaw, gripper, subtask."""

    pos: np.ndarray
    gripper: float
    label: str
    yaw: float | None = None  # None keeps the current yaw target


class Expert(abc.ABC):
    """Waypoint expert that replans every CHUNK steps from the current simulator state.

    Subclasses implement `plan`, called at each replanning tick, which advances their phase
    machine and returns the waypoint to track until the next tick. Noise (if any) displaces the
    waypoint for the whole segment and perturbs every action.
    """

    gain = 0.5

    def __init__(self, task: TaskConfig, scenario: Scenario, noise: ExpertNoise):
        self.task = task
        self.scenario = scenario
        self.noise = noise
        self.t = 0
        self.phase = 0
        self.phase_ticks = 0
        self.done = False
        self.memory: dict[str, np.ndarray] = {}
        self.wp: Waypoint | None = None

    @abc.abstractmethod
    def plan(self, env: TabletopEnv) -> Waypoint | None:
        """Return the next segment's waypoint, or None when the task is finished."""

    def next_phase(self) -> None:
        self.phase += 1
        self.phase_ticks = 0

    def goto_phase(self, phase: int) -> None:
        self.phase = phase
        self.phase_ticks = 0

    @property
    def label(self) -> str:
        return self.wp.label if self.wp is not None else self.task.subtasks[0]

    def act(self, env: TabletopEnv) -> np.ndarray:
        """The (noisy) action for this step, (5,)."""
        if self.t % CHUNK == 0:
            wp = self.plan(env)
            self.phase_ticks += 1
            if wp is None:
                self.done = True
                wp = Waypoint(env.tcp(), env.gripper, self.label)
            self.wp = wp
            self.noise.new_segment()
        self.t += 1
        target = np.clip(self.wp.pos + self.noise.offset, WORKSPACE_LO - [1, 1, 0.05], WORKSPACE_HI)
        a = np.zeros(ACTION_DIM)
        # Track the commanded hand target (not the measured tool centre): the mocap target then
        # converges to the waypoint without overshoot, and the hand follows through the weld.
        a[:3] = np.clip(self.gain * (target - env.target) / POS_STEP, -1.0, 1.0)
        if self.wp.yaw is not None:
            a[3] = np.clip((self.wp.yaw - env.yaw) / YAW_STEP, -1.0, 1.0)
        a[4] = self.wp.gripper
        return self.noise.perturb(a)


class TaskConfig(abc.ABC):
    """One object-task configuration of the suite."""

    name: str
    group: str
    asset_names: tuple[str, ...]
    subtasks: tuple[str, ...]
    max_steps: int = 300

    @property
    def assets(self) -> tuple[Asset, ...]:
        return tuple(get_asset(n) for n in self.asset_names)

    @abc.abstractmethod
    def sample(self, rng: np.random.Generator) -> Scenario:
        """Draw a randomized initial layout and goal."""

    @abc.abstractmethod
    def make_expert(self, scenario: Scenario, noise: ExpertNoise) -> Expert:
        """The scripted expert for `scenario`."""

    @abc.abstractmethod
    def success(self, traj: dict, scenario: Scenario, subtask: str) -> bool:
        """Predicate of `subtask` on a trajectory that ends where the subtask ends."""


REGISTRY: dict[str, TaskConfig] = {}


def register(cfg: TaskConfig) -> TaskConfig:
    if cfg.name in REGISTRY:
        raise ValueError(f"configuration {cfg.name!r} registered twice")
    bad = [s for s in cfg.subtasks if s not in FAMILIES]
    if bad:
        raise ValueError(f"{cfg.name}: unknown subtask labels {bad}; families are {FAMILIES}")
    REGISTRY[cfg.name] = cfg
    return cfg


def get_config(name: str) -> TaskConfig:
    from jepax.envs.tabletop import tasks  # noqa: F401  (imports every group module)

    try:
        return REGISTRY[name]
    except KeyError:
        raise KeyError(f"unknown configuration {name!r}; known: {sorted(REGISTRY)}") from None


# ------------------------------------------------------------------ sampling helpers
def footprint_radius(asset: Asset) -> float:
    return float(np.hypot(asset.half_extents[0], asset.half_extents[1]))


def rest_height(asset: Asset) -> float:
    """z of the canonical origin when the asset rests upright on the table."""
    return asset.half_extents[2] + 1e-4


def sample_layout(
    rng: np.random.Generator, assets: tuple[Asset, ...], margin: float = 0.03, tries: int = 200
) -> list[np.ndarray]:
    """Non-overlapping planar positions (x, y) for `assets` inside TABLE_LO..TABLE_HI."""
    for _ in range(tries):
        pts: list[np.ndarray] = []
        for a in assets:
            r = footprint_radius(a)
            p = rng.uniform(TABLE_LO + r, TABLE_HI - r)
            if all(
                np.linalg.norm(p - q) > r + footprint_radius(b) + margin
                for q, b in zip(pts, assets, strict=False)
            ):
                pts.append(p)
            else:
                break
        if len(pts) == len(assets):
            return pts
    raise RuntimeError(f"could not place {[a.name for a in assets]} without overlap")


def grasp_yaw(asset: Asset, obj_rot: np.ndarray) -> float:
    """Gripper yaw that closes the fingers across the asset's narrow horizontal side.

    The fingers close along world y at yaw 0, i.e. along the hand's y axis rotated by yaw.
    """
    if asset.symmetry in ("zinf", "sphere"):
        return 0.0
    obj_yaw = float(np.arctan2(obj_rot[1, 0], obj_rot[0, 0]))
    hx, hy = asset.half_extents[:2]
    # Close along the object's shorter planar axis.
    yaw = obj_yaw if hx >= hy else obj_yaw + np.pi / 2
    period = np.pi / 2 if asset.symmetry in ("z4", "cube") else np.pi
    yaw = (yaw + period / 2) % period - period / 2
    return float(np.clip(wrap_angle(yaw), -YAW_LIMIT, YAW_LIMIT))
