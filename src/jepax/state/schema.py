"""The unified privileged-state schema (paper Section 4, Appendix F).

A scene is described by ``NUM_SLOTS`` object slots, one effector token and a learned table
token (the table token is a parameter of the physical encoder, not data). Each object token is

    [ G (8^3 average-pooled SDF of the canonical geometry) | e (half-extents, 3)
      | R (row-major flattened 3x3 rotation, 9) | t (position, 3) ]

and the effector token is ``[ R (9) | t (3) | finger opening (1) ]``. No velocities, forces or
goal-relative quantities ever enter the state. Unused slots are masked.

Shape letters used throughout jepax: B batch, T time (window rows), K object slots, D latent.
"""

from __future__ import annotations

NUM_SLOTS = 6
"""K: object slots per scene (scenes are padded to this many)."""

SDF_RES = 8
"""Side of the pooled SDF grid; the geometry descriptor has SDF_RES**3 entries."""

SDF_FINE_RES = 32
"""Side of the fine SDF grid that is average-pooled down to SDF_RES."""

GEOM_DIM = SDF_RES**3
EXTENT_DIM = 3
ROT_DIM = 9
POS_DIM = 3

OBJ_TOKEN_DIM = GEOM_DIM + EXTENT_DIM + ROT_DIM + POS_DIM  # 527
"""Width of one object token [G | e | R | t]."""

EE_TOKEN_DIM = ROT_DIM + POS_DIM + 1  # 13
"""Width of the effector token [R | t | opening]."""

POSE_TARGET_DIM = NUM_SLOTS * (ROT_DIM + POS_DIM) + EE_TOKEN_DIM  # 85
"""The Regress / Fut-* target: 6 slots x [R, t] + effector [R, t, opening]."""

# Column slices inside an object token.
GEOM_SLICE = slice(0, GEOM_DIM)
EXTENT_SLICE = slice(GEOM_DIM, GEOM_DIM + EXTENT_DIM)
ROT_SLICE = slice(GEOM_DIM + EXTENT_DIM, GEOM_DIM + EXTENT_DIM + ROT_DIM)
POS_SLICE = slice(GEOM_DIM + EXTENT_DIM + ROT_DIM, OBJ_TOKEN_DIM)
POSE_SLICE = slice(GEOM_DIM + EXTENT_DIM, OBJ_TOKEN_DIM)  # [R | t], 12 columns
