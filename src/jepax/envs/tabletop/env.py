"""The tabletop environment: one configuration of the suite on the Sawyer arm.

Action: 5-D ``[dx, dy, dz, dyaw, gripper]`` in [-1, 1], one action per 50 ms environment step.
The first three move the mocap target of the hand by up to POS_STEP metres per step (clipped into
the workspace); dyaw moves the end-effector yaw target by up to YAW_STEP radians per step (the
rate limit), clipped to +-YAW_LIMIT because the wrist leaves its range beyond ~140 degrees; the
gripper channel is the finger position command (-1 open, +1 closed). One model row is CHUNK = 5
environment steps (250 ms): `step_chunk` applies one row's actions and is what the corpus and the
planners use.

The privileged state (`privileged_state`) follows the unified interface of `jepax.state`: object
poses read from the compiled model's bodies, the effector's hand rotation, tool-centre position
and finger opening. No velocities are exposed.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field

os.environ.setdefault("MUJOCO_GL", "egl")

import gymnasium as gym  # noqa: E402
import mujoco  # noqa: E402
import numpy as np  # noqa: E402

from jepax.data.batch import ACTION_DIM, CHUNK  # noqa: E402
from jepax.envs.tabletop.assets import Asset, get_asset  # noqa: E402
from jepax.envs.tabletop.rotations import quat_mul, quat_yaw  # noqa: E402
from jepax.envs.tabletop.scene import SUBSTEPS, cached_scene  # noqa: E402
from jepax.state.schema import NUM_SLOTS  # noqa: E402

POS_STEP = 0.015
"""Metres of hand-target motion per unit action per 50 ms step (0.3 m/s at full action)."""
YAW_STEP = 0.08
"""Radians of yaw-target motion per unit action per step (the yaw rate limit)."""
YAW_LIMIT = np.pi / 2
HAND_HOME = np.array([0.0, 0.6, 0.2])
WORKSPACE_LO = np.array([-0.32, 0.38, 0.05])
WORKSPACE_HI = np.array([0.32, 0.88, 0.35])
"""Bounds of the hand's mocap target (the hand body sits ~4.5 cm above the tool centre)."""
_HAND_QUAT = np.array([1.0, 0.0, 1.0, 0.0]) / np.sqrt(2.0)  # Meta-World's fingers-down hand


@dataclass
class Placement:
    """Initial pose of one object: position of its canonical origin and yaw about z."""

    pos: np.ndarray
    yaw: float = 0.0
    quat: np.ndarray | None = None  # overrides yaw when given (e.g. a battery lying down)

    def quaternion(self) -> np.ndarray:
        return np.asarray(self.quat, float) if self.quat is not None else quat_yaw(self.yaw)


@dataclass
class StepLog:
    """Per-environment-step physical trajectory, used by the success predicates.

    Arrays grow by one entry per step (plus the reset state at index 0):
        obj_pos (N, K, 3), obj_rot (N, K, 3, 3), tcp (N, 3), opening (N,),
        contact (N, K, K) bool (geom contact between slots), gripper_cmd (N,).
    """

    obj_pos: list = field(default_factory=list)
    obj_rot: list = field(default_factory=list)
    tcp: list = field(default_factory=list)
    opening: list = field(default_factory=list)
    contact: list = field(default_factory=list)
    gripper_cmd: list = field(default_factory=list)

    def arrays(self) -> dict[str, np.ndarray]:
        return {k: np.asarray(v) for k, v in self.__dict__.items()}


class TabletopEnv(gym.Env):
    """A MuJoCo scene of the suite with up to NUM_SLOTS objects.

    Args:
        asset_names: assets in slot order (slot 0 is the manipulated object by convention).
        image_size: side of rendered square frames (64 for CPU runs, 224 for the paper).
        camera: name of a camera in `scene.CAMERAS`.
        decimate: fraction of the arm's render-mesh triangles removed.
    """

    metadata = {"render_modes": ["rgb_array"]}

    def __init__(
        self,
        asset_names: tuple[str, ...],
        image_size: int = 64,
        camera: str = "front",
        decimate: float = 0.8,
    ):
        self.asset_names = tuple(asset_names)
        self.assets: tuple[Asset, ...] = tuple(get_asset(n) for n in self.asset_names)
        self.model = cached_scene(self.asset_names, decimate)
        self.data = mujoco.MjData(self.model)
        self.image_size = image_size
        self.camera = camera
        self._renderer: mujoco.Renderer | None = None
        self.action_space = gym.spaces.Box(-1.0, 1.0, (ACTION_DIM,), np.float32)
        self.observation_space = gym.spaces.Box(0, 255, (image_size, image_size, 3), np.uint8)
        m = self.model
        self._mocap = m.body_mocapid[m.body("mocap").id]
        self._hand = m.body("hand").id
        self._pads = (m.body("rightpad").id, m.body("leftpad").id)
        self._obj_body = [m.body(f"obj{i}").id for i in range(len(self.assets))]
        self._obj_qadr = [
            m.jnt_qposadr[m.joint(f"obj{i}_joint").id] for i in range(len(self.assets))
        ]
        self._obj_vadr = [
            m.jnt_dofadr[m.joint(f"obj{i}_joint").id] for i in range(len(self.assets))
        ]
        self._geom_slot = np.full(m.ngeom, -1)
        for i, b in enumerate(self._obj_body):
            self._geom_slot[m.body_geomadr[b] : m.body_geomadr[b] + m.body_geomnum[b]] = i
        self._home_qpos = self._settle_home()
        self.target = HAND_HOME.copy()
        self.yaw = 0.0
        self.gripper = -1.0
        self.log = StepLog()

    # ---------------------------------------------------------------- state
    def _settle_home(self) -> np.ndarray:
        """Arm joint configuration with the hand at HAND_HOME, found once by simulation."""
        d = self.data
        mujoco.mj_resetData(self.model, d)
        d.mocap_pos[self._mocap] = HAND_HOME
        d.mocap_quat[self._mocap] = _HAND_QUAT
        d.ctrl[:] = [-1.0, 1.0]
        for _ in range(600):
            mujoco.mj_step(self.model, d)
        return d.qpos.copy()

    def set_placements(self, placements: list[Placement]) -> None:
        """Reset the arm home and put object i at placements[i] (at rest)."""
        if len(placements) != len(self.assets):
            raise ValueError(f"expected {len(self.assets)} placements, got {len(placements)}")
        d = self.data
        mujoco.mj_resetData(self.model, d)
        d.qpos[:] = self._home_qpos
        for adr, pl in zip(self._obj_qadr, placements, strict=True):
            d.qpos[adr : adr + 3] = pl.pos
            d.qpos[adr + 3 : adr + 7] = pl.quaternion()
        self.target = HAND_HOME.copy()
        self.yaw = 0.0
        self.gripper = -1.0
        self._apply_targets()
        mujoco.mj_forward(self.model, d)
        self.log = StepLog()
        self._log_step()

    def _apply_targets(self) -> None:
        d = self.data
        d.mocap_pos[self._mocap] = self.target
        d.mocap_quat[self._mocap] = quat_mul(quat_yaw(self.yaw), _HAND_QUAT)
        d.ctrl[:] = [self.gripper, -self.gripper]

    def get_state(self) -> np.ndarray:
        """Full integration state (MuJoCo's mjSTATE_INTEGRATION + controller targets), (S,)."""
        spec = mujoco.mjtState.mjSTATE_INTEGRATION
        s = np.empty(mujoco.mj_stateSize(self.model, spec))
        mujoco.mj_getState(self.model, self.data, s, spec)
        return np.concatenate([s, self.target, [self.yaw, self.gripper]])

    def set_state(self, state: np.ndarray) -> None:
        """Restore a state from `get_state` exactly (the step log restarts from it)."""
        spec = mujoco.mjtState.mjSTATE_INTEGRATION
        n = mujoco.mj_stateSize(self.model, spec)
        if state.shape != (n + 5,):
            raise ValueError(f"state must have shape ({n + 5},) for this scene, got {state.shape}")
        mujoco.mj_setState(self.model, self.data, np.asarray(state[:n], float), spec)
        self.target = state[n : n + 3].copy()
        self.yaw = float(state[n + 3])
        self.gripper = float(state[n + 4])
        mujoco.mj_forward(self.model, self.data)
        self.log = StepLog()
        self._log_step()

    def pose_for_display(
        self, obj_positions: dict[int, np.ndarray], tcp: np.ndarray, settle_steps: int = 200
    ) -> None:
        """Put objects and the hand at given positions to render them (not a physical state).

        Used to render decoded (imagined) states: each listed object's free joint is moved to
        its position (orientation kept); the hand hangs from a mocap weld, so its target moves
        by the wanted tool-centre displacement and the physics settles for `settle_steps` steps
        with every object pinned in place.

        Args:
            obj_positions: slot -> (3,) position of the slot's canonical origin (m).
            tcp: (3,) wanted tool-centre position (m).
        """
        d = self.data
        pinned = [d.qpos[a : a + 7].copy() for a in self._obj_qadr]
        for slot, pos in obj_positions.items():
            pinned[slot][:3] = pos
        self.target = self.target + (np.asarray(tcp) - self.tcp())
        self._apply_targets()
        for step in range(settle_steps + 1):
            for adr, vadr, q in zip(self._obj_qadr, self._obj_vadr, pinned, strict=True):
                d.qpos[adr : adr + 7] = q
                d.qvel[vadr : vadr + 6] = 0.0
            mujoco.mj_forward(self.model, d)
            if step < settle_steps:
                mujoco.mj_step(self.model, d)

    @property
    def qpos(self) -> np.ndarray:
        return self.data.qpos.copy()

    @property
    def qvel(self) -> np.ndarray:
        return self.data.qvel.copy()

    def tcp(self) -> np.ndarray:
        """Tool-centre position: midpoint of the two finger pads (3,)."""
        return (self.data.xpos[self._pads[0]] + self.data.xpos[self._pads[1]]) / 2

    def finger_opening(self) -> float:
        """Distance between the finger pads (m)."""
        return float(np.linalg.norm(self.data.xpos[self._pads[0]] - self.data.xpos[self._pads[1]]))

    def hand_pos(self) -> np.ndarray:
        return self.data.xpos[self._hand].copy()

    def obj_pos(self, i: int) -> np.ndarray:
        return self.data.xpos[self._obj_body[i]].copy()

    def obj_rot(self, i: int) -> np.ndarray:
        return self.data.xmat[self._obj_body[i]].reshape(3, 3).copy()

    def obj_speed(self, i: int) -> float:
        adr = self._obj_vadr[i]
        return float(np.linalg.norm(self.data.qvel[adr : adr + 3]))

    def contacts(self) -> np.ndarray:
        """(K, K) bool: slot pairs whose geoms touch now."""
        k = len(self.assets)
        c = np.zeros((k, k), bool)
        for con in self.data.contact[: self.data.ncon]:
            a, b = self._geom_slot[con.geom1], self._geom_slot[con.geom2]
            if a >= 0 and b >= 0 and a != b and con.dist < 2e-3:
                c[a, b] = c[b, a] = True
        return c

    def privileged_state(self) -> dict[str, np.ndarray]:
        """Instantaneous configuration in the unified interface (no velocities).

        Returns:
            obj_pos (K, 3), obj_rot (K, 9) row-major, slot_mask (K,) bool with K = NUM_SLOTS
            (unused slots zero), ee_rot (9,), ee_pos (3,) tool centre, ee_open (1,).
        """
        pos = np.zeros((NUM_SLOTS, 3), np.float32)
        rot = np.zeros((NUM_SLOTS, 9), np.float32)
        for i, b in enumerate(self._obj_body):
            pos[i] = self.data.xpos[b]
            rot[i] = self.data.xmat[b]
        mask = np.zeros(NUM_SLOTS, bool)
        mask[: len(self.assets)] = True
        return {
            "obj_pos": pos,
            "obj_rot": rot,
            "slot_mask": mask,
            "ee_rot": self.data.xmat[self._hand].astype(np.float32).copy(),
            "ee_pos": self.tcp().astype(np.float32),
            "ee_open": np.array([self.finger_opening()], np.float32),
        }

    # ---------------------------------------------------------------- stepping
    def step(self, action):
        """One 50 ms environment step. Returns (None, 0.0, False, False, {}): the suite's
        observations are rendered per row by `render`, and success is decided by predicates."""
        # Quantize to float32 first: the corpus stores float32 actions, and replaying a stored
        # action must execute exactly the action that was recorded.
        a = np.asarray(action, dtype=np.float32).astype(np.float64)
        if a.shape != (ACTION_DIM,):
            raise ValueError(f"action must have shape ({ACTION_DIM},), got {a.shape}")
        if not np.all(np.isfinite(a)):
            raise ValueError(f"action must be finite, got {a}")
        a = np.clip(a, -1.0, 1.0)
        self.target = np.clip(self.target + a[:3] * POS_STEP, WORKSPACE_LO, WORKSPACE_HI)
        self.yaw = float(np.clip(self.yaw + a[3] * YAW_STEP, -YAW_LIMIT, YAW_LIMIT))
        self.gripper = float(a[4])
        self._apply_targets()
        mujoco.mj_step(self.model, self.data, SUBSTEPS)
        # mj_step leaves positions, contacts and cameras computed for the state *before* its
        # last integration; recompute them so frames, privileged state and predicates see the
        # current state (and a restored state renders identically).
        mujoco.mj_forward(self.model, self.data)
        self._log_step()
        return None, 0.0, False, False, {}

    def step_chunk(self, actions: np.ndarray) -> None:
        """Apply one model row: (CHUNK, 5) actions."""
        actions = np.asarray(actions)
        if actions.shape != (CHUNK, ACTION_DIM):
            raise ValueError(
                f"a chunk must have shape ({CHUNK}, {ACTION_DIM}), got {actions.shape}"
            )
        for a in actions:
            self.step(a)

    def _log_step(self) -> None:
        k = len(self.assets)
        self.log.obj_pos.append(np.array([self.obj_pos(i) for i in range(k)]))
        self.log.obj_rot.append(np.array([self.obj_rot(i) for i in range(k)]))
        self.log.tcp.append(self.tcp())
        self.log.opening.append(self.finger_opening())
        self.log.contact.append(self.contacts())
        self.log.gripper_cmd.append(self.gripper)

    # ---------------------------------------------------------------- rendering
    def render(self) -> np.ndarray:
        """The current frame, uint8 (S, S, 3)."""
        if self._renderer is None:
            self._renderer = mujoco.Renderer(self.model, self.image_size, self.image_size)
        self._renderer.update_scene(self.data, camera=self.camera)
        return self._renderer.render().copy()

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None

    def __del__(self):  # close EGL contexts deterministically: left to interpreter exit they error
        try:
            self.close()
        except Exception:  # noqa: BLE001 - interpreter shutdown may have torn mujoco down
            pass
