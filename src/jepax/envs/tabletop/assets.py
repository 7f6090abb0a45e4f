"""The 13 assets of the tabletop suite (paper Table 6), as geometry defined in code.

Every asset is a union of MuJoCo primitives (box, cylinder, sphere) in its canonical frame. That
is deliberate: MuJoCo collides meshes by their convex hull, so concave fixtures (the carton, the
peg-hole block, the plug socket) must be built from primitives anyway, and primitives give exact
analytic signed-distance fields for the privileged state (`jepax.state.sdf`).

Canonical frame: origin at the centre of the bounding box, z up when the asset stands in its
rest pose. `half_extents` is the half-size of that bounding box (the `e` of an object token).

Symmetry declares which rotations leave the asset unchanged, for orientation predicates:
    "none"  no symmetry
    "z2"    180 degrees about z (boxes with distinct x/y sides)
    "z4"    90 degrees about z (square cross-section)
    "cube"  the 24 rotations of a cube
    "zinf"  any rotation about z (cylinders)
    "sphere" any rotation
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, field

import numpy as np

from jepax.state.sdf import Primitive, primitives_descriptor

SYMMETRIES = ("none", "z2", "z4", "cube", "zinf", "sphere")


@dataclass(frozen=True)
class Asset:
    """A rigid object of the suite.

    Attributes:
        name: registry key.
        parts: primitives whose union is the asset's geometry.
        mass: kg (explicit, because Meta-World's `inertiagrouprange` gives custom bodies none).
        friction: MuJoCo (sliding, torsional, rolling) friction.
        condim: MuJoCo contact dimensionality of the asset's geoms: 4 (sliding + torsional
            friction) or 6 (also rolling friction; without it a lying cylinder never stops
            rolling, whatever its rolling coefficient).
        priority: MuJoCo geom priority. With 1 the asset's own condim, friction and solver
            parameters govern all its contacts, including those with the gripper pads, instead
            of the element-wise maximum (the pads' torsional friction of 0.1 m would otherwise
            make every grasp rigid about the pad normal).
        rgba: default colour.
        symmetry: one of SYMMETRIES.
        pos_tol: positional tolerance (m) of placement/pushing predicates for this asset.
        rot_tol_deg: orientation tolerance (degrees) modulo symmetry.
        fixture: True for static fixtures (welded to the table, no free joint).
    """

    name: str
    parts: tuple[Primitive, ...]
    mass: float
    friction: tuple[float, float, float] = (1.0, 0.005, 0.0001)
    condim: int = 4
    priority: int = 0
    rgba: tuple[float, float, float, float] = (0.8, 0.2, 0.2, 1.0)
    symmetry: str = "none"
    pos_tol: float = 0.03
    rot_tol_deg: float = 20.0
    fixture: bool = False
    half_extents: tuple[float, float, float] = field(init=False)

    def __post_init__(self) -> None:
        if self.condim not in (1, 3, 4, 6):
            raise ValueError(f"condim must be 1, 3, 4 or 6, got {self.condim}")
        if self.symmetry not in SYMMETRIES:
            raise ValueError(f"symmetry must be one of {SYMMETRIES}, got {self.symmetry!r}")
        lo = np.min([p.aabb()[0] for p in self.parts], axis=0)
        hi = np.max([p.aabb()[1] for p in self.parts], axis=0)
        if not np.allclose(lo, -hi, atol=1e-9):
            raise ValueError(f"asset {self.name!r}: parts must be centred on the bounding box")
        object.__setattr__(self, "half_extents", tuple(float(x) for x in hi))

    @property
    def height(self) -> float:
        """Full height of the asset in its rest pose (m)."""
        return 2.0 * self.half_extents[2]


def _box(name: str, half: tuple[float, float, float], **kw) -> Asset:
    return Asset(name=name, parts=(Primitive("box", half),), **kw)


def _container(
    name: str, inner_half: tuple[float, float], wall: float, depth: float, **kw
) -> tuple[Primitive, ...]:
    """Five boxes: a floor and four walls around an open interior of `inner_half` (x, y)."""
    ix, iy = inner_half
    ox, oy = ix + wall, iy + wall
    hz = depth / 2
    floor_h = wall / 2
    return (
        Primitive("box", (ox, oy, floor_h), (0.0, 0.0, -hz + floor_h)),
        Primitive("box", (wall / 2, oy, hz), (ix + wall / 2, 0.0, 0.0)),
        Primitive("box", (wall / 2, oy, hz), (-ix - wall / 2, 0.0, 0.0)),
        Primitive("box", (ix, wall / 2, hz), (0.0, iy + wall / 2, 0.0)),
        Primitive("box", (ix, wall / 2, hz), (0.0, -iy - wall / 2, 0.0)),
    )


# Hole of the peg block: 26 mm square for a 22 mm peg (a 12 mm peg was measured to enter a
# 14 mm box-built hole to full depth). The peg must be wider than the Sawyer gripper's fully
# closed gap (~17.7 mm between the pads; the finger joints stop there), or it cannot be grasped
# at all: a 12 mm peg slips through the closed fingers.
PEG_HALF = 0.011
HOLE_HALF = 0.013
HOLE_DEPTH = 0.05
PLUG_HALF = (0.008, 0.012)
SOCKET_HALF = (0.010, 0.014)
SOCKET_DEPTH = 0.03


def _frame_with_hole(hole: tuple[float, float], outer: tuple[float, float], depth: float):
    """Four boxes around a rectangular through-cavity, plus a floor, z centred."""
    hx, hy = hole
    ox, oy = outer
    hz = depth / 2
    floor = 0.004
    return (
        Primitive("box", (ox, oy, floor / 2), (0.0, 0.0, -hz + floor / 2)),
        Primitive("box", ((ox - hx) / 2, oy, hz), ((ox + hx) / 2, 0.0, 0.0)),
        Primitive("box", ((ox - hx) / 2, oy, hz), (-(ox + hx) / 2, 0.0, 0.0)),
        Primitive("box", (hx, (oy - hy) / 2, hz), (0.0, (oy + hy) / 2, 0.0)),
        Primitive("box", (hx, (oy - hy) / 2, hz), (0.0, -(oy + hy) / 2, 0.0)),
    )


CYLINDER_CONTACT = {"friction": (1.0, 0.005, 0.002), "condim": 6, "priority": 1}
"""Contact model of the cylinders (battery, can, thermos). Rolling friction (condim 6, 2 mm)
brings a lying cylinder to rest within a few centimetres instead of rolling on for ever (with
condim 4 MuJoCo ignores the rolling coefficient). Priority 1 makes these parameters govern the
pad contacts too: torsional friction 5 mm (a patch-sized value) instead of the pads' 0.1 m, so a
light grasp lets the cylinder turn about the pad normal - what the righting expert relies on -
while a full grasp (~390 N per pad) still holds it rigidly; sliding friction with the pads is
1 (rubber on metal) instead of the pads' 2."""

ASSETS: dict[str, Asset] = {
    a.name: a
    for a in (
        # A D-cell-sized battery standing on its end.
        Asset(
            "battery",
            (Primitive("cylinder", (0.017, 0.03)),),
            mass=0.14,
            rgba=(0.15, 0.15, 0.15, 1.0),
            symmetry="zinf",
            **CYLINDER_CONTACT,
            pos_tol=0.03,
        ),
        _box(
            "block",
            (0.02, 0.02, 0.02),
            mass=0.1,
            rgba=(0.85, 0.25, 0.2, 1.0),
            symmetry="cube",
            pos_tol=0.03,
        ),
        # A full 7 cm can; a light (empty) can gets squeezed out of the stiff gripper.
        Asset(
            "can",
            (Primitive("cylinder", (0.024, 0.04)),),
            mass=0.3,
            rgba=(0.75, 0.75, 0.8, 1.0),
            symmetry="zinf",
            **CYLINDER_CONTACT,
            pos_tol=0.035,
        ),
        Asset(
            "tennis_ball",
            (Primitive("sphere", (0.032,)),),
            mass=0.058,
            friction=(1.0, 0.005, 0.001),
            rgba=(0.8, 0.9, 0.2, 1.0),
            symmetry="sphere",
            pos_tol=0.035,
        ),
        _box(
            "book",
            (0.07, 0.05, 0.015),
            mass=0.3,
            rgba=(0.2, 0.35, 0.7, 1.0),
            symmetry="z2",
            pos_tol=0.04,
            rot_tol_deg=25.0,
        ),
        _box(
            "eraser",
            (0.03, 0.015, 0.01),
            mass=0.03,
            rgba=(0.95, 0.6, 0.7, 1.0),
            symmetry="z2",
            pos_tol=0.03,
            rot_tol_deg=30.0,
        ),
        _box(
            "phone",
            (0.04, 0.075, 0.005),
            mass=0.18,
            rgba=(0.1, 0.1, 0.12, 1.0),
            symmetry="z2",
            pos_tol=0.04,
        ),
        Asset(
            "thermos",
            (Primitive("cylinder", (0.033, 0.09)),),
            mass=0.35,
            rgba=(0.2, 0.55, 0.45, 1.0),
            symmetry="zinf",
            **CYLINDER_CONTACT,
            pos_tol=0.04,
        ),
        Asset(
            "carton",
            _container("carton", (0.06, 0.06), 0.006, 0.06),
            mass=0.5,
            rgba=(0.7, 0.55, 0.35, 1.0),
            symmetry="z4",
            pos_tol=0.05,
            fixture=True,
        ),
        _box(
            "peg",
            (PEG_HALF, PEG_HALF, 0.04),
            mass=0.05,
            rgba=(0.3, 0.6, 0.3, 1.0),
            symmetry="z4",
            pos_tol=0.01,
        ),
        _box(
            "plug",
            (PLUG_HALF[0], PLUG_HALF[1], 0.03),
            mass=0.05,
            rgba=(0.9, 0.9, 0.9, 1.0),
            symmetry="z2",
            pos_tol=0.01,
        ),
        Asset(
            "peg_block",
            _frame_with_hole((HOLE_HALF, HOLE_HALF), (0.04, 0.04), HOLE_DEPTH),
            mass=1.0,
            rgba=(0.55, 0.35, 0.2, 1.0),
            symmetry="z4",
            fixture=True,
        ),
        Asset(
            "socket",
            _frame_with_hole(SOCKET_HALF, (0.035, 0.04), SOCKET_DEPTH),
            mass=1.0,
            rgba=(0.85, 0.85, 0.75, 1.0),
            symmetry="z2",
            fixture=True,
        ),
    )
}


def get_asset(name: str) -> Asset:
    """Look an asset up by name, with an error that lists the known ones."""
    try:
        return ASSETS[name]
    except KeyError:
        raise KeyError(f"unknown asset {name!r}; known assets: {sorted(ASSETS)}") from None


@functools.cache
def asset_descriptor(asset_name: str) -> np.ndarray:
    """Cached pooled SDF descriptor (G,) of a registered asset (read-only array)."""
    asset = get_asset(asset_name)
    g = primitives_descriptor(asset.parts, asset.half_extents)
    g.setflags(write=False)
    return g
