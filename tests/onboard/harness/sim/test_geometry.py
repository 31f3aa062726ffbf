"""Ray casting against the analytic primitives, hand-worked cases (local frames, metres)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from onboard.harness.sim.geometry import (
    Material,
    Primitive,
    cull_boxes,
    hit_distances,
    intersect,
    outward_normal,
    rotate,
)

MAT = Material("test", np.zeros((4, 4, 3), np.float32), 0.01, 0.5)


def prim(kind, size, R=None, t=(0.0, 0.0, 0.0)):
    return Primitive(kind, np.array(size, float), np.eye(3) if R is None else R, np.array(t, float), MAT, 0)


def cast(p, o, d):
    d = np.asarray(d, float).reshape(3, -1)
    d = d / np.linalg.norm(d, axis=0)
    return hit_distances(p, np.asarray(o, float).reshape(3, 1), d)


def test_box_entry_exit_and_inside():
    box = prim("box", (1.0, 0.5, 0.25))
    t_in, t_out = cast(box, (-3.0, 0.0, 0.0), (1, 0, 0))
    assert (t_in[0], t_out[0]) == pytest.approx((2.0, 4.0))
    t_in, t_out = cast(box, (0.0, 0.0, 0.0), (0, 0, 1))  # from inside: the first surface ahead, no exit beyond
    assert t_in[0] == pytest.approx(0.25) and math.isinf(t_out[0])
    t_in, _ = cast(box, (-3.0, 0.6, 0.0), (1, 0, 0))  # passes beside
    assert math.isinf(t_in[0])
    n = outward_normal(box, np.array([[-1.0, 0.2, 0.1], [0.3, 0.5, -0.1], [0.2, -0.1, 0.25]]).T)
    assert np.allclose(n.T, [[-1, 0, 0], [0, 1, 0], [0, 0, 1]])


def test_cylinder_side_and_cap():
    cyl = prim("cylinder", (0.5, 0.5, 1.0))  # radius 0.5, half height 1 along local z
    t_in, t_out = cast(cyl, (-2.0, 0.0, 0.3), (1, 0, 0))
    assert (t_in[0], t_out[0]) == pytest.approx((1.5, 2.5))
    t_in, t_out = cast(cyl, (0.1, 0.0, -3.0), (0, 0, 1))
    assert (t_in[0], t_out[0]) == pytest.approx((2.0, 4.0))
    # oblique: enters through the side, leaves through the top cap
    d = np.array([1.0, 0.0, 1.0]) / math.sqrt(2)
    t_in, t_out = cast(cyl, (-1.0, 0.0, 0.0), d)
    assert t_in[0] == pytest.approx(0.5 * math.sqrt(2)) and t_out[0] == pytest.approx(math.sqrt(2))
    n = outward_normal(cyl, np.array([[0.0, 0.5, 0.2], [0.1, 0.1, -1.0]]).T)
    assert np.allclose(n.T, [[0, 1, 0], [0, 0, -1]])


def test_ellipsoid_and_its_normal():
    ell = prim("ellipsoid", (2.0, 1.0, 0.5))
    t_in, t_out = cast(ell, (0.0, -3.0, 0.0), (0, 1, 0))
    assert (t_in[0], t_out[0]) == pytest.approx((2.0, 4.0))
    p = np.array([[math.sqrt(2), math.sqrt(0.5), 0.0]]).T  # on the surface: x^2/4 + y^2 = 1
    n = outward_normal(ell, p)[:, 0]
    g = np.array([p[0, 0] / 4, p[1, 0], 0.0])
    assert np.allclose(n, g / np.linalg.norm(g))


def test_annulus_hole_and_tread():
    tire = prim("annulus", (0.33, 0.18, 0.10))
    t_in, t_out = cast(tire, (0.0, 0.0, -1.0), (0, 0, 1))  # straight down the hole: a miss
    assert math.isinf(t_in[0])
    t_in, t_out = cast(tire, (0.25, 0.0, -1.0), (0, 0, 1))  # through the rubber
    assert (t_in[0], t_out[0]) == pytest.approx((0.9, 1.1))
    t_in, t_out = cast(tire, (-1.0, 0.0, 0.0), (1, 0, 0))  # across: outer wall, exits into the hole
    assert (t_in[0], t_out[0]) == pytest.approx((1 - 0.33, 1 - 0.18))
    n = outward_normal(tire, np.array([[0.33, 0.0, 0.0], [0.18, 0.0, 0.0]]).T)
    assert np.allclose(n.T, [[1, 0, 0], [-1, 0, 0]])  # the tread faces out, the inner wall faces the axis


def test_world_rays_through_a_rotated_primitive():
    R = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])  # 90 deg about z
    box = prim("box", (1.0, 0.2, 0.2), R=R, t=(5.0, 0.0, 0.0))  # long axis now along world y
    hit = intersect(box, np.zeros(3), np.array([[1.0], [0.0], [0.0]]))
    assert hit.t_in[0] == pytest.approx(4.8) and hit.t_out[0] == pytest.approx(5.2)
    assert np.allclose(R @ hit.n_in[:, 0], [-1, 0, 0])  # the face towards the origin
    v = np.random.default_rng(0).normal(size=(3, 7)).astype(np.float32)
    assert np.allclose(rotate(R, v), R @ v, atol=1e-6)


@pytest.mark.parametrize(
    "kind, size",
    [
        ("cylinder", (0.025, 0.025, 2.0)),
        ("box", (0.6, 0.02, 0.02)),
        ("annulus", (0.332, 0.308, 0.012)),
        ("box", (0.3, 0.3, 0.2)),
    ],
)
def test_cull_boxes_contain_the_solid(kind, size):
    p = prim(kind, size)
    boxes = cull_boxes(kind, p.size, p.half_extent)
    long_thin = max(p.half_extent) > 3 * sorted(p.half_extent)[1] or kind == "annulus"
    assert (len(boxes) > 1) == long_thin
    # every surface point of the solid lies in some culling box
    rng = np.random.default_rng(1)
    o = rng.uniform(-3, 3, (3, 4000))
    d = -o / np.linalg.norm(o, axis=0) + rng.normal(0, 0.2, (3, 4000))
    d /= np.linalg.norm(d, axis=0)
    t_in, _ = hit_distances(p, o, d)
    ok = np.isfinite(t_in)
    pts = o[:, ok] + d[:, ok] * t_in[ok]
    inside = np.zeros(pts.shape[1], bool)
    for c, h in boxes:
        inside |= (np.abs(pts - c[:, None]) <= h[:, None] + 1e-6).all(axis=0)
    assert ok.sum() > 50 and inside.all()
