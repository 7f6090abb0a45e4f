"""Signed-distance geometry descriptors G (paper Appendix F).

The descriptor of an asset is its signed distance field (metres, negative inside) sampled on a
SDF_FINE_RES^3 grid of cell centres over a cube around the canonical frame's origin, then
average-pooled to SDF_RES^3 and flattened x-major. The cube's half-side is
`DOMAIN_SCALE * max(half_extents)`, so the descriptor keeps aspect ratio and the metric size
enters through both G and the extents e.

Primitives (box, cylinder, sphere) have exact analytic fields. A union of primitives takes the
minimum, which is exact outside the union (what pooling mostly sees) and a bound inside. Meshes
(for user assets) go through libigl's signed distance. The tabletop assets' descriptors are cached
per asset (`jepax.envs.tabletop.assets.asset_descriptor`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from jepax.state.schema import SDF_FINE_RES, SDF_RES

DOMAIN_SCALE = 1.25
"""Half-side of the sampling cube, as a multiple of the asset's largest half-extent."""


@dataclass(frozen=True)
class Primitive:
    """One primitive of an object's shape (MuJoCo's box, cylinder, sphere), in the object's
    canonical frame (the tabletop assets, `jepax.envs.tabletop.assets`, are unions of them).

    Attributes:
        kind: "box" | "cylinder" | "sphere".
        size: MuJoCo size: box half-sizes (3), cylinder (radius, half-height), sphere (radius,).
        pos: position of the primitive's centre in the asset frame (3).
        rgba: colour; None uses the asset's colour.
    """

    kind: str
    size: tuple[float, ...]
    pos: tuple[float, float, float] = (0.0, 0.0, 0.0)
    rgba: tuple[float, float, float, float] | None = None

    def __post_init__(self) -> None:
        expected = {"box": 3, "cylinder": 2, "sphere": 1}
        if self.kind not in expected:
            raise ValueError(f"primitive kind must be one of {sorted(expected)}, got {self.kind!r}")
        if len(self.size) != expected[self.kind]:
            raise ValueError(
                f"{self.kind} size needs {expected[self.kind]} numbers, got {len(self.size)}"
            )

    def aabb(self) -> tuple[np.ndarray, np.ndarray]:
        """Axis-aligned bounds (lo, hi) of the primitive in the asset frame."""
        if self.kind == "box":
            half = np.asarray(self.size)
        elif self.kind == "cylinder":
            r, h = self.size
            half = np.array([r, r, h])
        else:
            half = np.full(3, self.size[0])
        p = np.asarray(self.pos)
        return p - half, p + half


def grid_points(half_side: float, res: int = SDF_FINE_RES) -> np.ndarray:
    """Cell-centre sample points of a cube [-half_side, half_side]^3.

    Returns:
        (res^3, 3) points, x-major (index = (ix * res + iy) * res + iz).
    """
    c = (np.arange(res) + 0.5) / res * 2.0 * half_side - half_side
    gx, gy, gz = np.meshgrid(c, c, c, indexing="ij")
    return np.stack([gx, gy, gz], axis=-1).reshape(-1, 3)


def sdf_box(p: np.ndarray, half: np.ndarray) -> np.ndarray:
    """Exact SDF of an origin-centred box with half-sizes `half`. p: (N, 3) -> (N,)."""
    q = np.abs(p) - half
    outside = np.linalg.norm(np.maximum(q, 0.0), axis=-1)
    inside = np.minimum(q.max(axis=-1), 0.0)
    return outside + inside


def sdf_cylinder(p: np.ndarray, radius: float, half_height: float) -> np.ndarray:
    """Exact SDF of a z-axis cylinder centred at the origin. p: (N, 3) -> (N,)."""
    d = np.stack([np.linalg.norm(p[:, :2], axis=-1) - radius, np.abs(p[:, 2]) - half_height], -1)
    outside = np.linalg.norm(np.maximum(d, 0.0), axis=-1)
    inside = np.minimum(d.max(axis=-1), 0.0)
    return outside + inside


def sdf_sphere(p: np.ndarray, radius: float) -> np.ndarray:
    """Exact SDF of an origin-centred sphere. p: (N, 3) -> (N,)."""
    return np.linalg.norm(p, axis=-1) - radius


def sdf_primitive(p: np.ndarray, kind: str, size, pos) -> np.ndarray:
    """SDF of one primitive (MuJoCo size convention) centred at `pos`, axis-aligned."""
    q = p - np.asarray(pos, dtype=np.float64)
    if kind == "box":
        return sdf_box(q, np.asarray(size, dtype=np.float64))
    if kind == "cylinder":
        return sdf_cylinder(q, size[0], size[1])
    if kind == "sphere":
        return sdf_sphere(q, size[0])
    raise ValueError(f"no analytic SDF for primitive kind {kind!r}")


def pool(fine: np.ndarray, res: int = SDF_RES) -> np.ndarray:
    """Average-pool a flattened x-major fine grid (n^3,) to (res^3,)."""
    n = round(len(fine) ** (1 / 3))
    if n**3 != len(fine) or n % res:
        raise ValueError(f"fine grid of {len(fine)} values is not a cube divisible by {res}")
    f = n // res
    g = fine.reshape(res, f, res, f, res, f)
    return g.mean(axis=(1, 3, 5)).reshape(-1)


def primitives_descriptor(parts, half_extents) -> np.ndarray:
    """Pooled SDF descriptor (SDF_RES^3,) float32 of a union of primitives.

    Args:
        parts: iterable of `Primitive`s (or objects with their `kind`, `size`, `pos`).
        half_extents: (3,) bounding-box half-sizes, which set the sampling cube.
    """
    half_side = DOMAIN_SCALE * float(np.max(half_extents))
    p = grid_points(half_side)
    d = np.min([sdf_primitive(p, part.kind, part.size, part.pos) for part in parts], axis=0)
    return pool(d).astype(np.float32)


def mesh_descriptor(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Pooled SDF descriptor of a closed triangle mesh in its canonical frame (libigl).

    The mesh is re-centred on its bounding box, matching the primitive convention.

    Args:
        vertices: (V, 3) float.
        faces: (F, 3) int.
    """
    import igl  # libigl; imported lazily because only user meshes need it

    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    lo, hi = v.min(axis=0), v.max(axis=0)
    v = v - (lo + hi) / 2
    half_side = DOMAIN_SCALE * float(np.max((hi - lo) / 2))
    p = grid_points(half_side)
    d = igl.signed_distance(p, v, f)[0]
    return pool(np.asarray(d)).astype(np.float32)
