"""Small rotation helpers (quaternions are MuJoCo's w, x, y, z)."""

from __future__ import annotations

import mujoco
import numpy as np


def quat_yaw(yaw: float) -> np.ndarray:
    """Quaternion of a rotation by `yaw` radians about world z."""
    return np.array([np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2)])


def quat_mul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    out = np.empty(4)
    mujoco.mju_mulQuat(out, np.asarray(a, float), np.asarray(b, float))
    return out


def quat_to_mat(q: np.ndarray) -> np.ndarray:
    m = np.empty(9)
    mujoco.mju_quat2Mat(m, np.asarray(q, float))
    return m.reshape(3, 3)


def mat_yaw(r: np.ndarray) -> float:
    """Yaw (rotation about z) of the x axis of rotation matrix `r` (3, 3)."""
    return float(np.arctan2(r[1, 0], r[0, 0]))


def wrap_angle(a):
    """Wrap angles to (-pi, pi]."""
    return (np.asarray(a) + np.pi) % (2 * np.pi) - np.pi


def symmetric_angle_error(r_a: np.ndarray, r_b: np.ndarray, symmetry: str) -> float:
    """Smallest rotation angle (degrees) between two orientations modulo an asset's symmetry.

    Args:
        r_a, r_b: (3, 3) rotation matrices (world from body).
        symmetry: one of `assets.SYMMETRIES`.
    """
    if symmetry == "sphere":
        return 0.0
    if symmetry == "zinf":
        # Only the body z axis matters.
        c = float(np.clip(r_a[:, 2] @ r_b[:, 2], -1.0, 1.0))
        return float(np.degrees(np.arccos(c)))
    group = _SYMMETRY_GROUPS[symmetry]
    best = np.pi
    for g in group:
        rel = r_a.T @ r_b @ g
        c = np.clip((np.trace(rel) - 1.0) / 2.0, -1.0, 1.0)
        best = min(best, float(np.arccos(c)))
    return float(np.degrees(best))


def _rz(k: int) -> np.ndarray:
    c, s = np.cos(k * np.pi / 2), np.sin(k * np.pi / 2)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]]).round(12)


def _cube_group() -> list[np.ndarray]:
    mats = []
    import itertools

    for perm in itertools.permutations(range(3)):
        for signs in itertools.product((1, -1), repeat=3):
            m = np.zeros((3, 3))
            for i, (p, s) in enumerate(zip(perm, signs, strict=True)):
                m[i, p] = s
            if np.isclose(np.linalg.det(m), 1.0):
                mats.append(m)
    return mats


_SYMMETRY_GROUPS = {
    "none": [np.eye(3)],
    "z2": [np.eye(3), _rz(2)],
    "z4": [_rz(k) for k in range(4)],
    "cube": _cube_group(),
}
