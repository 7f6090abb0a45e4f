"""Signed-distance descriptors against analytic answers."""

import numpy as np

from jepax.envs.tabletop.assets import ASSETS, asset_descriptor
from jepax.state import sdf
from jepax.state.schema import GEOM_DIM
from jepax.state.sdf import Primitive


def test_box_sdf_analytic_points():
    half = np.array([0.02, 0.03, 0.01])
    p = np.array([[0, 0, 0], [0.05, 0, 0], [0.04, 0.05, 0], [0.01, 0, 0]])
    d = sdf.sdf_box(p, half)
    np.testing.assert_allclose(d, [-0.01, 0.03, np.hypot(0.02, 0.02), -0.01], atol=1e-12)


def test_cylinder_sdf_analytic_points():
    p = np.array([[0, 0, 0], [0.05, 0, 0], [0, 0, 0.08], [0.03, 0.04, 0.07]])
    d = sdf.sdf_cylinder(p, radius=0.02, half_height=0.05)
    np.testing.assert_allclose(d, [-0.02, 0.03, 0.03, np.hypot(0.03, 0.02)], atol=1e-12)


def test_pooling_averages_blocks():
    fine = np.arange(32**3, dtype=float)
    pooled = sdf.pool(fine)
    assert pooled.shape == (GEOM_DIM,)
    np.testing.assert_allclose(pooled[0], fine.reshape(32, 32, 32)[:4, :4, :4].mean())


def _box_mesh(half):
    v = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], float) * half
    f = np.array(
        [
            [0, 1, 3],
            [0, 3, 2],
            [4, 6, 7],
            [4, 7, 5],
            [0, 4, 5],
            [0, 5, 1],
            [2, 3, 7],
            [2, 7, 6],
            [0, 2, 6],
            [0, 6, 4],
            [1, 5, 7],
            [1, 7, 3],
        ]
    )
    return v, f


def test_mesh_descriptor_matches_analytic_box():
    half = (0.03, 0.02, 0.01)
    v, f = _box_mesh(np.array(half))
    mesh = sdf.mesh_descriptor(v, f)
    analytic = sdf.primitives_descriptor([Primitive("box", half)], half)
    np.testing.assert_allclose(mesh, analytic, atol=5e-5)


def test_every_asset_has_a_descriptor():
    assert len(ASSETS) == 13
    descriptors = {}
    for name, asset in ASSETS.items():
        g = asset_descriptor(name)
        assert g.shape == (GEOM_DIM,) and np.isfinite(g).all()
        # Pooling blurs thin shapes (a phone is thinner than a pooled cell), so check the sign
        # on the fine field: negative inside a part, positive at the sampling cube's corner.
        part = asset.parts[0]
        corner = np.full((1, 3), sdf.DOMAIN_SCALE * max(asset.half_extents) * 0.99)
        union = [
            sdf.sdf_primitive(p, q.kind, q.size, q.pos)
            for q in asset.parts
            for p in (np.asarray([part.pos]), corner)
        ]
        assert min(union) < 0 < sdf.sdf_primitive(corner, part.kind, part.size, part.pos)[0], name
        descriptors[name] = g
    # Different geometries give different descriptors.
    names = sorted(descriptors)
    for i, a in enumerate(names):
        for b in names[i + 1 :]:
            assert not np.allclose(descriptors[a], descriptors[b]), (a, b)
