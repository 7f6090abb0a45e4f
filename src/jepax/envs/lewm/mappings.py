"""The privileged state of LeWM's four environments: how their state columns map onto jepax's
unified interface (`jepax.state.schema`), and the geometry of their objects.

One mapping per environment (`MAPPINGS`) reads an episode's columns from a column source: a
LeWM dataset file (`jepax.collect.lewm_import.Source`, `jepax import-lewm`) or a live env's
recorded states (`jepax.envs.lewm.base.ArraySource`, collection and planning), so an imported
corpus and a collected one cannot disagree. The columns each environment provides are listed in
`jepax.collect.lewm_import` (the source layout) and in the env modules (`columns()`).

Privileged state (`jepax.state.schema`; instantaneous configuration only: no velocities, no
goal or target quantities; native units of each env: Push-T and Two-Room in pixels, Cube and
Reacher in metres). A slot's position is the centre of its canonical bounding box, its
rotation the row-major 3x3 matrix of the body frame, and its geometry the pooled SDF of the
canonical shape (`jepax.state.sdf`), as for the tabletop suite.
    pusht    slot 0 = the T-block: the union of two boxes (bar 120 x 30, stem 30 x 90 px, from
             `PushT.add_tee`, scale 30, length 4) given a z half-thickness of 15 px; half-
             extents (60, 60, 15); R = rotation about z by the block angle; t = block body
             position + R (0, 60, 0) (the body origin sits at the top edge of the bar, the
             bounding-box centre 60 px along the stem), z = 0. Effector = the agent disc:
             t = (x, y, 0), R = I, opening 0.
    tworoom  effector = the agent: t = (x, y, 0), R = I, opening 0. The walls are fixed in
             LeWM's data (only agent and target positions vary by default); door slots are
             added only when the door centres of `observation` vary across the file: one box
             slot per present door (up to 3) at its centre, half-extents (5, 14, 5) px (the
             default wall half-thickness and door half-size, which the file does not record),
             rotated by 90 degrees about z when the wall is horizontal. Without varying doors
             the scene has no object slot; merge's object statistics are then undefined (NaN)
             and only the effector carries state.
    cube     slot 0 = the cube: box SDF with half-extents (0.02, 0.02, 0.02) m (`cube.xml`; the
             size variation is not randomized by LeWM's collection), R from the wxyz
             quaternion, t = block position. Effector = the pinch site: t = effector_pos,
             R = rotation about z by effector_yaw (the gripper points down throughout; only its
             yaw is free), opening = gripper_opening (fraction of full opening).
    reacher  slots 0, 1 = the arm and hand links, capsules of radius 0.01 m along their x axis:
             arm from the shoulder (origin) for 0.12 m, hand from the elbow (0.12 m along the
             arm) for 0.10 m, both at z = 0.01 (`reacher.xml`); forward kinematics from
             qpos = (shoulder, wrist): R_arm = Rz(q0), R_hand = Rz(q0 + q1), t at each capsule
             centre (0.06 and 0.05 m from its joint). Effector = the fingertip sphere 0.12 m
             along the hand from the elbow: t = finger position, R = R_hand, opening 0. When
             the file has `finger_pos`, it must agree with this kinematics (within 1 mm).
    Per row, `qpos` / `qvel` / `sim_state` keep the source's restore quantities (not privileged
    tokens): Push-T qpos = agent xy, block xy, angle, qvel = agent v, sim_state = `state` (the
    `_set_state` vector); Two-Room qpos = sim_state = agent xy; Cube and Reacher qpos, qvel
    and sim_state = qpos | qvel. Missing velocity columns give zero-width arrays.
"""

from __future__ import annotations

import functools
from pathlib import Path
from typing import Protocol

import numpy as np

from jepax.data.corpus import CorpusError
from jepax.state.schema import GEOM_DIM, NUM_SLOTS
from jepax.state.sdf import DOMAIN_SCALE, Primitive, grid_points, pool, primitives_descriptor

# Geometry constants (their sources: the module docstring and `jepax.collect.lewm_import`'s).
PUSHT_TEE_SCALE = 30.0
PUSHT_TEE_LENGTH = 4.0
PUSHT_TEE_HALF_Z = 15.0
PUSHT_TEE_CENTRE = np.array([0.0, 60.0, 0.0])  # bounding-box centre in the body frame
TWOROOM_WALL_CENTER = 112.0
TWOROOM_DOOR_HALF = np.array([5.0, 14.0, 5.0])
CUBE_HALF = 0.02
CUBE_XYZ_CENTER = np.array([0.425, 0.0, 0.0])
CUBE_XYZ_SCALER = 10.0
CUBE_GRIPPER_SCALER = 3.0
REACHER_ARM = 0.12  # shoulder -> elbow (hand body offset), arm capsule length
REACHER_HAND = 0.10  # hand capsule length
REACHER_FINGER = 0.12  # elbow -> fingertip (finger body offset)
REACHER_RADIUS = 0.01
REACHER_Z = 0.01


class LeWMImportError(CorpusError):
    """A LeWM dataset file lacks a column or has one of an unexpected shape."""


class ColumnSource(Protocol):
    """Where a mapping reads an episode's columns from (a LeWM file or a live env's states).

    Attributes:
        path: what error messages name.
        rows: N, the number of rows.
        lens, offs: (E,) int64 episode lengths and offsets into the rows.
    """

    path: Path
    rows: int
    lens: np.ndarray
    offs: np.ndarray

    def has(self, name: str, width: int | None = None) -> bool:
        """Whether column `name` exists (with `width` values per row)."""
        ...

    def column(self, name: str, width: int | None, what: str) -> str:
        """The stored key of column `name`, or LeWMImportError saying what was expected."""
        ...

    def read(self, key: str, start: int, stop: int, step: int = 1) -> np.ndarray:
        """Rows start:stop:step of column `key` as (R, width)."""
        ...


# ------------------------------------------------------------------ rotations and geometry
def rot_z(theta: np.ndarray) -> np.ndarray:
    """(R,) angles -> (R, 9) row-major rotations about z."""
    c, s = np.cos(theta), np.sin(theta)
    z, o = np.zeros_like(theta), np.ones_like(theta)
    return np.stack([c, -s, z, s, c, z, z, z, o], -1)


def quat_to_rot(q: np.ndarray) -> np.ndarray:
    """(R, 4) wxyz quaternions (MuJoCo convention) -> (R, 9) row-major rotations."""
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    w, x, y, z = q[:, 0], q[:, 1], q[:, 2], q[:, 3]
    return np.stack(
        [
            1 - 2 * (y * y + z * z),
            2 * (x * y - w * z),
            2 * (x * z + w * y),
            2 * (x * y + w * z),
            1 - 2 * (x * x + z * z),
            2 * (y * z - w * x),
            2 * (x * z - w * y),
            2 * (y * z + w * x),
            1 - 2 * (x * x + y * y),
        ],
        -1,
    )


def sdf_capsule_x(p: np.ndarray, radius: float, half_length: float) -> np.ndarray:
    """Exact SDF of an origin-centred capsule whose segment spans x in [-h, h]. (N,3) -> (N,)."""
    q = p.copy()
    q[:, 0] -= np.clip(p[:, 0], -half_length, half_length)
    return np.linalg.norm(q, axis=-1) - radius


@functools.cache
def pusht_tee_geometry() -> tuple[np.ndarray, np.ndarray]:
    """(descriptor (512,), half-extents (3,)) of Push-T's T-block in its bounding-box frame."""
    s, n, hz = PUSHT_TEE_SCALE, PUSHT_TEE_LENGTH, PUSHT_TEE_HALF_Z
    c = PUSHT_TEE_CENTRE
    # body frame: bar x in [-n s/2, n s/2], y in [0, s]; stem x in [-s/2, s/2], y in [s, n s]
    bar = Primitive("box", (n * s / 2, s / 2, hz), (0.0, s / 2 - c[1], 0.0))
    stem = Primitive("box", (s / 2, (n - 1) * s / 2, hz), (0.0, (n + 1) * s / 2 - c[1], 0.0))
    half = np.array([n * s / 2, n * s / 2, hz])
    g = primitives_descriptor([bar, stem], half)
    return _frozen(g), _frozen(half.astype(np.float32))


@functools.cache
def box_geometry(hx: float, hy: float, hz: float) -> tuple[np.ndarray, np.ndarray]:
    half = np.array([hx, hy, hz])
    return _frozen(primitives_descriptor([Primitive("box", (hx, hy, hz))], half)), _frozen(
        half.astype(np.float32)
    )


@functools.cache
def capsule_geometry(length: float, radius: float) -> tuple[np.ndarray, np.ndarray]:
    """Capsule along x, centred on its segment's midpoint."""
    half = np.array([length / 2 + radius, radius, radius])
    p = grid_points(DOMAIN_SCALE * float(half.max()))
    g = pool(sdf_capsule_x(p, radius, length / 2)).astype(np.float32)
    return _frozen(g), _frozen(half.astype(np.float32))


def _frozen(a: np.ndarray) -> np.ndarray:
    a = np.asarray(a, np.float32)
    a.setflags(write=False)
    return a


# ------------------------------------------------------------------ per-environment mappings
def _planar(xy: np.ndarray) -> np.ndarray:
    return np.concatenate([xy, np.zeros((len(xy), 1))], -1)


class EnvMapping:
    """Maps an episode's source columns onto jepax's privileged state for one environment."""

    env: str

    def __init__(self, src: ColumnSource):
        self.src = src
        self.keys: dict[str, str] = {}  # role -> stored column key

    def episode(self, e: int, f: int) -> dict[str, np.ndarray]:
        """Privileged and restore columns of episode `e`, every `f`-th row."""
        raise NotImplementedError

    def _rows(self, role: str, e: int, f: int) -> np.ndarray:
        o, n = int(self.src.offs[e]), int(self.src.lens[e])
        return self.src.read(self.keys[role], o, o + n, f).astype(np.float64)

    @staticmethod
    def _empty_slots(r: int) -> dict[str, np.ndarray]:
        return {
            "obj_pos": np.zeros((r, NUM_SLOTS, 3), np.float32),
            "obj_rot": np.zeros((r, NUM_SLOTS, 9), np.float32),
            "slot_mask": np.zeros(NUM_SLOTS, bool),
            "obj_geom": np.zeros((NUM_SLOTS, GEOM_DIM), np.float32),
            "obj_extent": np.zeros((NUM_SLOTS, 3), np.float32),
        }

    @staticmethod
    def _effector(pos: np.ndarray, rot: np.ndarray, opening: np.ndarray) -> dict:
        return {
            "ee_pos": pos.astype(np.float32),
            "ee_rot": rot.astype(np.float32),
            "ee_open": opening.reshape(-1, 1).astype(np.float32),
        }

    def asset_names(self) -> list[str]:
        raise NotImplementedError


class PushTMapping(EnvMapping):
    env = "pusht"

    def __init__(self, src: ColumnSource):
        super().__init__(src)
        if src.has("state", 7):
            self.keys["state"] = src.column(
                "state", 7, "Push-T state: agent xy, block xy, block angle, agent vxy"
            )
        elif src.has("block_pose") or src.has("pos_agent"):
            self.keys["block_pose"] = src.column("block_pose", 3, "Push-T block x, y, angle")
            self.keys["pos_agent"] = src.column("pos_agent", 2, "Push-T agent x, y")
            if src.has("vel_agent", 2):
                self.keys["vel_agent"] = src.column("vel_agent", 2, "agent velocity")
        else:
            src.column(
                "state",
                7,
                "Push-T state: agent xy, block xy, block angle, agent vxy; "
                "or 'block_pose' (N, 3) + 'pos_agent' (N, 2)",
            )

    def episode(self, e, f):
        if "state" in self.keys:
            state = self._rows("state", e, f)
            agent, block, vel = state[:, 0:2], state[:, 2:5], state[:, 5:7]
            sim = state
        else:
            agent, block = self._rows("pos_agent", e, f), self._rows("block_pose", e, f)
            vel = self._rows("vel_agent", e, f) if "vel_agent" in self.keys else agent[:, :0]
            sim = np.concatenate([agent, block, vel], -1)
        r = len(agent)
        out = self._empty_slots(r)
        rot = rot_z(block[:, 2])
        centre = rot.reshape(r, 3, 3) @ PUSHT_TEE_CENTRE
        out["obj_pos"][:, 0] = _planar(block[:, :2]) + centre
        out["obj_rot"][:, 0] = rot
        out["slot_mask"][0] = True
        out["obj_geom"][0], out["obj_extent"][0] = pusht_tee_geometry()
        out.update(self._effector(_planar(agent), rot_z(np.zeros(r)), np.zeros(r)))
        out.update(qpos=np.concatenate([agent, block], -1), qvel=vel, sim_state=sim)
        return out

    def asset_names(self):
        return ["pusht_tee"]


class TwoRoomMapping(EnvMapping):
    env = "tworoom"

    def __init__(self, src: ColumnSource):
        super().__init__(src)
        for name in ("pos_agent", "proprio"):
            if src.has(name):
                self.keys["agent"] = src.column(name, 2, "Two-Room agent x, y")
                break
        else:
            if src.has("observation", 10):
                self.keys["agent_obs"] = src.column("observation", 10, "Two-Room state")
            else:
                src.column(
                    "pos_agent",
                    2,
                    "Two-Room agent x, y; or 'proprio' (N, 2) or 'observation' (N, 10)",
                )
        self.doors_vary = False
        if src.has("observation", 10):
            self.keys["observation"] = src.column("observation", 10, "Two-Room state")
            doors = src.read(self.keys["observation"], 0, src.rows)[:, 4:10]
            used = np.concatenate(
                [doors[o : o + n] for o, n in zip(src.offs, src.lens, strict=True)]
            )
            self.doors_vary = bool(len(used)) and bool(np.any(used != used[:1]))

    def episode(self, e, f):
        if "agent" in self.keys:
            agent = self._rows("agent", e, f)
        else:
            agent = self._rows("agent_obs", e, f)[:, :2]
        r = len(agent)
        out = self._empty_slots(r)
        if self.doors_vary:
            doors = self._rows("observation", e, f)[0, 4:10].reshape(3, 2)
            geom, ext = box_geometry(*map(float, TWOROOM_DOOR_HALF))
            for i, (x, y) in enumerate(doors):
                if x == 0 and y == 0:
                    continue  # absent door
                horizontal = y == TWOROOM_WALL_CENTER and x != TWOROOM_WALL_CENTER
                out["obj_pos"][:, i] = (x, y, 0.0)
                out["obj_rot"][:, i] = rot_z(np.full(r, np.pi / 2 if horizontal else 0.0))
                out["slot_mask"][i] = True
                out["obj_geom"][i], out["obj_extent"][i] = geom, ext
        out.update(self._effector(_planar(agent), rot_z(np.zeros(r)), np.zeros(r)))
        out.update(qpos=agent, qvel=agent[:, :0], sim_state=agent)
        return out

    def asset_names(self):
        return ["tworoom_door"] * 3 if self.doors_vary else []


class CubeMapping(EnvMapping):
    env = "cube"
    NAMES = {
        "block_pos": ("privileged/block_0_pos", 3, "cube position (m)"),
        "block_quat": ("privileged/block_0_quat", 4, "cube orientation, wxyz quaternion"),
        "ee_pos": ("proprio/effector_pos", 3, "gripper pinch-site position (m)"),
        "ee_yaw": ("proprio/effector_yaw", 1, "gripper yaw (rad)"),
        "ee_open": ("proprio/gripper_opening", 1, "gripper opening in [0, 1]"),
    }

    def __init__(self, src: ColumnSource):
        super().__init__(src)
        present = [r for r, (n, w, _) in self.NAMES.items() if src.has(n)]
        if len(present) == len(self.NAMES) or not src.has("observation", 28):
            for role, (name, width, what) in self.NAMES.items():
                self.keys[role] = src.column(name, width, what)
        else:
            self.keys["observation"] = src.column(
                "observation", 28, "OGBench single-cube state observation"
            )
        for name in ("qpos", "qvel"):
            if src.has(name):
                self.keys[name] = src.column(name, None, f"simulator {name}")

    def episode(self, e, f):
        if "observation" in self.keys:
            ob = self._rows("observation", e, f)
            ee_pos = ob[:, 12:15] / CUBE_XYZ_SCALER + CUBE_XYZ_CENTER
            ee_yaw = np.arctan2(ob[:, 16], ob[:, 15])
            ee_open = ob[:, 17] / CUBE_GRIPPER_SCALER
            block_pos = ob[:, 19:22] / CUBE_XYZ_SCALER + CUBE_XYZ_CENTER
            quat = ob[:, 22:26]
        else:
            ee_pos, block_pos = self._rows("ee_pos", e, f), self._rows("block_pos", e, f)
            ee_yaw, ee_open = self._rows("ee_yaw", e, f)[:, 0], self._rows("ee_open", e, f)
            quat = self._rows("block_quat", e, f)
        norms = np.linalg.norm(quat, axis=-1)
        if np.any(~np.isfinite(norms)) or np.any(norms < 1e-6):
            raise LeWMImportError(
                f"{self.src.path}: episode {e}: cube quaternion of zero or non-finite norm "
                "(expected unit wxyz quaternions)"
            )
        r = len(ee_pos)
        out = self._empty_slots(r)
        out["obj_pos"][:, 0] = block_pos
        out["obj_rot"][:, 0] = quat_to_rot(quat)
        out["slot_mask"][0] = True
        out["obj_geom"][0], out["obj_extent"][0] = box_geometry(CUBE_HALF, CUBE_HALF, CUBE_HALF)
        out.update(self._effector(ee_pos, rot_z(ee_yaw), ee_open))
        qpos = self._rows("qpos", e, f) if "qpos" in self.keys else ee_pos[:, :0]
        qvel = self._rows("qvel", e, f) if "qvel" in self.keys else ee_pos[:, :0]
        out.update(qpos=qpos, qvel=qvel, sim_state=np.concatenate([qpos, qvel], -1))
        return out

    def asset_names(self):
        return ["ogbench_cube"]


def reacher_kinematics(qpos: np.ndarray) -> dict[str, np.ndarray]:
    """DMC reacher forward kinematics. qpos (R, 2) = (shoulder, wrist) -> positions, angles."""
    a1 = qpos[:, 0]
    a2 = qpos[:, 0] + qpos[:, 1]
    d1 = np.stack([np.cos(a1), np.sin(a1)], -1)
    d2 = np.stack([np.cos(a2), np.sin(a2)], -1)
    elbow = REACHER_ARM * d1
    z = np.full((len(qpos), 1), REACHER_Z)
    return {
        "arm_angle": a1,
        "hand_angle": a2,
        "arm_centre": np.concatenate([REACHER_ARM / 2 * d1, z], -1),
        "hand_centre": np.concatenate([elbow + REACHER_HAND / 2 * d2, z], -1),
        "finger": np.concatenate([elbow + REACHER_FINGER * d2, z], -1),
    }


class ReacherMapping(EnvMapping):
    env = "reacher"
    FINGER_TOL = 1e-3

    def __init__(self, src: ColumnSource):
        super().__init__(src)
        if src.has("qpos") or not src.has("observation", 6):
            self.keys["qpos"] = src.column(
                "qpos", 2, "DMC reacher joint angles (shoulder, wrist); or 'observation' (N, 6)"
            )
            if src.has("qvel"):
                self.keys["qvel"] = src.column("qvel", 2, "DMC reacher joint velocities")
        else:
            self.keys["observation"] = src.column("observation", 6, "DMC reacher observation")
        if src.has("finger_pos"):
            self.keys["finger_pos"] = src.column("finger_pos", 2, "fingertip x, y (m)")

    def episode(self, e, f):
        if "observation" in self.keys:
            ob = self._rows("observation", e, f)
            qpos, qvel = ob[:, 0:2], ob[:, 4:6]
        else:
            qpos = self._rows("qpos", e, f)
            qvel = self._rows("qvel", e, f) if "qvel" in self.keys else qpos[:, :0]
        k = reacher_kinematics(qpos)
        if "finger_pos" in self.keys:
            err = np.abs(self._rows("finger_pos", e, f) - k["finger"][:, :2]).max()
            if err > self.FINGER_TOL:
                raise LeWMImportError(
                    f"{self.src.path}: episode {e}: 'finger_pos' differs from the DMC reacher "
                    f"kinematics of 'qpos' by {err:.4f} m (expected < {self.FINGER_TOL}); is "
                    "qpos (shoulder, wrist) of the stock reacher.xml?"
                )
        r = len(qpos)
        out = self._empty_slots(r)
        for i, (name, length) in enumerate((("arm", REACHER_ARM), ("hand", REACHER_HAND))):
            out["obj_pos"][:, i] = k[f"{name}_centre"]
            out["obj_rot"][:, i] = rot_z(k[f"{name}_angle"])
            out["slot_mask"][i] = True
            out["obj_geom"][i], out["obj_extent"][i] = capsule_geometry(length, REACHER_RADIUS)
        out.update(self._effector(k["finger"], rot_z(k["hand_angle"]), np.zeros(r)))
        out.update(qpos=qpos, qvel=qvel, sim_state=np.concatenate([qpos, qvel], -1))
        return out

    def asset_names(self):
        return ["reacher_arm", "reacher_hand"]


MAPPINGS: dict[str, type[EnvMapping]] = {
    "pusht": PushTMapping,
    "tworoom": TwoRoomMapping,
    "cube": CubeMapping,
    "reacher": ReacherMapping,
}
