"""MJCF scene builder on Meta-World's Sawyer arm and table.

The scene is composed in code as an MJCF string that includes Meta-World 3.0.0's installed
`basic_scene.xml` (table, walls, lights) and `xyz_base.xml` (7-joint Sawyer with the two-finger
gripper and the `mocap` body) by absolute path, so no asset file is copied into this repository.
Up to NUM_SLOTS objects are added as free bodies; fixtures (carton, peg block, socket) are free
bodies too, but heavy, so that the full simulator state is (qpos, qvel) and any row of a corpus
can be restored exactly.

Rendering is made fast for software EGL (Mesa's llvmpipe renders every triangle on the CPU, so
triangle count and per-pixel work set the frame rate): shadows, multisampling and reflectance
off, and the arm's meshes decimated (cached under ``$JEPAX_CACHE``, default ~/.cache/jepax).
"""

from __future__ import annotations

import functools
import hashlib
import struct
import zipfile
from dataclasses import dataclass
from pathlib import Path

import mujoco
import numpy as np

from jepax.atomic import atomic_path, cache_dir
from jepax.envs.tabletop.assets import Asset
from jepax.state.schema import NUM_SLOTS

TIMESTEP = 0.0025
"""Physics step (s), Meta-World's."""
SUBSTEPS = 20
"""Physics steps per environment step: 20 x 2.5 ms = 50 ms."""
ENV_DT = TIMESTEP * SUBSTEPS

TABLE_Z = 0.0
"""Height of the table surface (Meta-World's table top is at z = 0)."""

ARM_MESH_REDUCTION = 0.8
"""Fraction of the arm's render-mesh triangles removed (70-80 % was measured to be the trade-off
between software-rendering speed and a silhouette that still reads as the arm)."""


def metaworld_assets_dir() -> Path:
    """The `assets/` directory of the installed metaworld package."""
    import importlib.util

    spec = importlib.util.find_spec("metaworld")
    if spec is None or spec.origin is None:
        raise ImportError("metaworld==3.0.0 is required for the tabletop suite (pip install jepax)")
    d = Path(spec.origin).parent / "assets"
    if not (d / "objects" / "assets" / "xyz_base.xml").exists():
        raise FileNotFoundError(f"metaworld assets not found under {d}; expected metaworld==3.0.0")
    return d


@dataclass(frozen=True)
class Camera:
    """A fixed camera looking at a point of the working volume."""

    name: str
    pos: tuple[float, float, float]
    lookat: tuple[float, float, float]
    fovy: float = 45.0

    def xml(self) -> str:
        p, t = np.asarray(self.pos), np.asarray(self.lookat)
        fwd = (t - p) / np.linalg.norm(t - p)
        right = np.cross(fwd, [0.0, 0.0, 1.0])
        right /= np.linalg.norm(right)
        up = np.cross(right, fwd)
        ax = " ".join(f"{v:.6f}" for v in (*right, *up))
        pos = " ".join(f"{v:.4f}" for v in p)
        return (
            f'<camera name="{self.name}" mode="fixed" pos="{pos}" xyaxes="{ax}" '
            f'fovy="{self.fovy}"/>'
        )


CAMERAS = (
    # Frontal, elevated: sees the whole working volume (x in [-0.25, 0.25], y in [0.45, 0.8]).
    Camera("front", pos=(0.0, 1.08, 0.5), lookat=(0.0, 0.62, 0.0), fovy=45.0),
    # Aimed at the working volume (objects and fingers fill more of a 64 px frame), chosen by
    # measurement (`jepax.envs.tabletop.framing`, `jepax show camera=workspace`): every asset
    # covers ~1.5x the pixels of `front` at the suite's sampled layouts (smallest footprint at
    # 64 px: block 24 -> 40 px, eraser 21 -> 30, battery 24 -> 36), and the finger pads stay in
    # frame at every step of the clean experts of every evaluated family (only the thermos
    # righting / toppling lifts, training data, leave the top edge, as they also do in `front`).
    # At 224 px `front` already gives the smallest asset (peg) 184 px (13.6 px square), so the
    # paper preset keeps `front`.
    Camera("workspace", pos=(0.0, 0.98, 0.52), lookat=(0.0, 0.64, 0.10), fovy=40.0),
    # Side view, for users who want a second view.
    Camera("side", pos=(0.75, 0.6, 0.45), lookat=(0.0, 0.62, 0.05), fovy=45.0),
)


def _inertia_box(mass: float, half: tuple[float, float, float]) -> tuple[float, float, float]:
    x, y, z = (2 * h for h in half)
    return (mass * (y * y + z * z) / 12, mass * (x * x + z * z) / 12, mass * (x * x + y * y) / 12)


def _fmt(v) -> str:
    return " ".join(f"{float(x):.6g}" for x in v)


def object_body_xml(slot: int, asset: Asset) -> str:
    """A free body for `asset` in object slot `slot`; its geoms are named obj{slot}_g{i}."""
    inertia = _inertia_box(asset.mass, asset.half_extents)
    geoms = []
    for i, part in enumerate(asset.parts):
        rgba = part.rgba or asset.rgba
        geoms.append(
            f'<geom name="obj{slot}_g{i}" type="{part.kind}" size="{_fmt(part.size)}" '
            f'pos="{_fmt(part.pos)}" rgba="{_fmt(rgba)}" friction="{_fmt(asset.friction)}" '
            f'condim="{asset.condim}" priority="{asset.priority}" solimp="0.99 0.99 0.01" '
            'solref="0.01 1" contype="1" conaffinity="1" group="1"/>'
        )
    # Park the body below the table, out of sight; reset() places it.
    return (
        f'<body name="obj{slot}" pos="{0.3 * slot - 0.9:.3f} 1.5 -0.5">'
        f'<freejoint name="obj{slot}_joint"/>'
        f'<inertial pos="0 0 0" mass="{asset.mass:.6g}" diaginertia="{_fmt(inertia)}"/>'
        + "".join(geoms)
        + "</body>"
    )


def scene_xml(assets: tuple[Asset, ...]) -> str:
    """Compose the MJCF of a scene holding `assets` in slots 0..len-1."""
    if len(assets) > NUM_SLOTS:
        raise ValueError(f"a scene holds at most {NUM_SLOTS} objects, got {len(assets)}")
    root = metaworld_assets_dir()
    xyz = root / "sawyer_xyz"
    bodies = "".join(object_body_xml(i, a) for i, a in enumerate(assets))
    cams = "".join(c.xml() for c in CAMERAS)
    return f"""
<mujoco model="jepax_tabletop">
  <compiler angle="radian" meshdir="{xyz}" texturedir="{xyz}"/>
  <include file="{root / "scene" / "basic_scene.xml"}"/>
  <include file="{root / "objects" / "assets" / "xyz_base_dependencies.xml"}"/>
  <option timestep="{TIMESTEP}"/>
  <visual><quality shadowsize="0" offsamples="0"/><global offwidth="640" offheight="640"/></visual>
  <worldbody>
    <include file="{root / "objects" / "assets" / "xyz_base.xml"}"/>
    {cams}
    {bodies}
  </worldbody>
  <actuator>
    <position ctrllimited="true" ctrlrange="-1 1" joint="r_close" kp="400" user="1"/>
    <position ctrllimited="true" ctrlrange="-1 1" joint="l_close" kp="400" user="1"/>
  </actuator>
  <equality>
    <weld body1="mocap" body2="hand" relpose="0 0 0 1 0 0 0" torquescale="5" solref="0.02 1"/>
  </equality>
</mujoco>
"""


def _read_stl(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """Vertices (V, 3) and faces (F, 3) of a binary STL, with duplicate vertices merged."""
    raw = path.read_bytes()
    (n,) = struct.unpack_from("<I", raw, 80)
    if len(raw) < 84 + 50 * n:
        raise ValueError(f"{path}: truncated binary STL ({len(raw)} bytes for {n} triangles)")
    rec = np.frombuffer(
        raw,
        dtype=np.dtype([("n", "<f4", 3), ("v", "<f4", (3, 3)), ("a", "<u2")]),
        count=n,
        offset=84,
    )
    tri = rec["v"].reshape(-1, 3)
    verts, inverse = np.unique(tri, axis=0, return_inverse=True)
    return verts.astype(np.float64), inverse.reshape(-1, 3).astype(np.int32)


def _decimated_mesh(path: Path, reduction: float) -> tuple[np.ndarray, np.ndarray]:
    """Decimated (vertices, faces) of an STL, cached on disk by content hash.

    The cache is shared by every process on the machine (two collect workers on a cold cache
    build the same entry at once): each writer saves under its own temporary name and renames
    (`jepax.atomic`), and an entry that cannot be read (truncated by a full disk, say) is
    rebuilt rather than trusted.
    """
    import fast_simplification

    digest = hashlib.sha1(path.read_bytes()).hexdigest()[:16]
    f = cache_dir("meshes") / f"{path.stem}-{digest}-{reduction:.2f}.npz"
    if f.exists():
        try:
            with np.load(f) as z:
                v, faces = z["v"], z["f"]
            if v.ndim == 2 and v.shape[1] == 3 and faces.ndim == 2 and faces.shape[1] == 3:
                return v, faces
        except (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile):
            pass  # a corrupt entry: rebuild it below
    v, faces = _read_stl(path)
    if len(faces) > 500:
        v, faces = fast_simplification.simplify(v, faces, target_reduction=reduction)
    with atomic_path(f) as tmp:
        np.savez(tmp, v=v, f=faces)
    return v, faces


def compile_scene(
    assets: tuple[Asset, ...], decimate: float = ARM_MESH_REDUCTION
) -> mujoco.MjModel:
    """Compile a scene; arm meshes are decimated by `decimate` (0 keeps them whole)."""
    spec = mujoco.MjSpec.from_string(scene_xml(assets))
    if decimate > 0:
        meshdir = metaworld_assets_dir() / "sawyer_xyz"
        for mesh in spec.meshes:
            if "xyz_base" not in mesh.file:
                continue
            v, f = _decimated_mesh((meshdir / mesh.file).resolve(), decimate)
            mesh.file = ""
            mesh.uservert = v.astype(np.float32).reshape(-1).tolist()
            mesh.userface = f.astype(np.int32).reshape(-1).tolist()
    model = spec.compile()
    model.mat_reflectance[:] = 0.0
    model.vis.quality.shadowsize = 0
    model.vis.quality.offsamples = 0
    return model


@functools.cache
def cached_scene(asset_names: tuple[str, ...], decimate: float = ARM_MESH_REDUCTION):
    """Compiled model for a tuple of asset names (one per configuration, compiled once)."""
    from jepax.envs.tabletop.assets import get_asset

    return compile_scene(tuple(get_asset(n) for n in asset_names), decimate)
