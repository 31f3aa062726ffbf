"""Vectorised ray casting against the simulator's analytic primitives.

Objects are unions of primitives (box, finite cylinder, ellipsoid, annulus = a thick ring such as
a tire), each in its own local frame (``R`` = world_R_local, ``t`` = world position of the local
origin; world is NED, metres). Ray batches are planar: directions ``(3, N)``, origins ``(3,)`` or
``(3, N)`` (planar layout keeps numpy's inner loops long).

The casting is split in two so that callers pay for normals only where a ray wins:
:func:`hit_distances` gives, per ray in the primitive's local frame, the entry distance ``t_in``
and exit distance ``t_out`` (``inf`` on a miss; ``t_out`` is ``inf`` too when the ray starts
inside the solid, whose first surface ahead is then ``t_in``), and :func:`outward_normal` gives
the local outward normal at local surface points. :func:`intersect` does both for world rays.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

EPS_T = 1e-3  # hits nearer than this along a ray are ignored (self-intersection)
INF = np.float32(np.inf)


@dataclass
class Material:
    """Optical and acoustic surface properties.

    texture: (H, W, 3) float32 linear RGB albedo, tiled over the surface coordinates.
    texel_m: metres per texel of the texture.
    reflectivity: acoustic backscatter strength (0..1).
    mesh_cell_m / mesh_wire_m: > 0 makes the surface a see-through wire mesh (cell pitch, wire width).
    """

    name: str
    texture: np.ndarray
    texel_m: float
    reflectivity: float
    mesh_cell_m: float = 0.0
    mesh_wire_m: float = 0.0
    shininess: float = 0.0

    @property
    def is_mesh(self) -> bool:
        return self.mesh_cell_m > 0.0


@dataclass
class Primitive:
    """One analytic solid in the world.

    kind: "box" (size = half extents), "cylinder" (size = (r, r, half height), axis local z),
    "ellipsoid" (size = semi-axes), "annulus" (size = (outer r, inner r, half height), axis local z;
    normals are rounded like a torus so a ring reads as a tire).
    """

    kind: str
    size: np.ndarray
    R: np.ndarray  # world_R_local
    t: np.ndarray  # world position of the local origin
    material: Material
    obj: int  # index of the object it belongs to
    bound_r: float = field(init=False)
    half_extent: np.ndarray = field(init=False)  # local axis-aligned half extents (bounding box), m
    cull_boxes: np.ndarray = field(
        init=False
    )  # (K, 2, 3) local (centre, half extent) boxes whose union holds the solid

    def __post_init__(self) -> None:
        self.size = np.asarray(self.size, dtype=np.float64)
        self.R = np.asarray(self.R, dtype=np.float64)
        self.t = np.asarray(self.t, dtype=np.float64)
        s = self.size
        if self.kind in ("box", "ellipsoid"):
            self.half_extent = s.copy()
        elif self.kind == "cylinder":
            self.half_extent = np.array([s[0], s[0], s[2]])
        elif self.kind == "annulus":
            self.half_extent = np.array([s[0], s[0], s[2]])
        else:
            raise ValueError(f"unknown primitive kind {self.kind!r}")
        self.bound_r = float(s.max()) if self.kind == "ellipsoid" else float(np.linalg.norm(self.half_extent))
        self.cull_boxes = cull_boxes(self.kind, s, self.half_extent)


MAX_CULL_BOXES = 16


def cull_boxes(kind: str, size: np.ndarray, half_extent: np.ndarray) -> np.ndarray:
    """Local boxes (K, 2, 3) = (centre, half extent) whose union contains the solid, for image-space culling.

    A long thin solid (a pipe, a ladder rail, a frame bar) is cut into segments along its long
    axis and a thin ring into sectors, so that the pixels a renderer tests follow the solid's
    image instead of filling its whole bounding rectangle.
    """
    he = np.asarray(half_extent, dtype=np.float64)
    if kind == "annulus" and size[0] - size[1] < 0.35 * size[0]:
        r_out, r_in, hz = size
        n = 8
        out = []
        for k in range(n):
            a = np.linspace(2 * np.pi * k / n, 2 * np.pi * (k + 1) / n, 9)
            pts = np.concatenate(
                [
                    np.stack([r_out * np.cos(a), r_out * np.sin(a)], axis=1),
                    np.stack([r_in * np.cos(a), r_in * np.sin(a)], axis=1),
                ]
            )
            lo, hi = pts.min(axis=0), pts.max(axis=0)
            # the chord between samples bulges outward by at most r (1 - cos(step / 2))
            pad = r_out * (1 - np.cos(np.pi / n / 8)) + 1e-4
            c = np.array([(lo[0] + hi[0]) / 2, (lo[1] + hi[1]) / 2, 0.0])
            h = np.array([(hi[0] - lo[0]) / 2 + pad, (hi[1] - lo[1]) / 2 + pad, hz])
            out.append((c, h))
        return np.array(out)
    order = np.argsort(he)
    long_ax, second = order[2], he[order[1]]
    ratio = he[long_ax] / max(second, 1e-9)
    if ratio < 3.0:
        return np.array([(np.zeros(3), he)])
    n = int(min(MAX_CULL_BOXES, np.ceil(ratio / 1.5)))
    seg = he[long_ax] / n
    out = []
    for k in range(n):
        c = np.zeros(3)
        c[long_ax] = -he[long_ax] + (2 * k + 1) * seg
        h = he.copy()
        h[long_ax] = seg
        out.append((c, h))
    return np.array(out)


@dataclass
class Hit:
    """Per-ray intersection with one primitive; normals are local-frame outward normals, planar (3, N)."""

    t_in: np.ndarray
    t_out: np.ndarray
    n_in: np.ndarray
    n_out: np.ndarray


def rotate(R: np.ndarray, v: np.ndarray) -> np.ndarray:
    """``R @ v`` for a 3x3 matrix and planar vectors ``v`` (3, ...), row by row.

    Much faster than ``np.matmul`` for long float32 batches (no BLAS call with k = 3) and it works
    on any trailing shape, e.g. (3, h, w) image slices, without copying them first.
    """
    Rf = R.astype(v.dtype, copy=False)
    out = np.empty(v.shape, dtype=v.dtype)
    for i in range(3):
        np.multiply(v[0], Rf[i, 0], out=out[i])
        out[i] += v[1] * Rf[i, 1]
        out[i] += v[2] * Rf[i, 2]
    return out


def to_local(prim: Primitive, origin: np.ndarray, dirs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """World rays -> primitive-local rays: origin (3, 1) or (3, N), directions (3, N)."""
    o = np.asarray(origin, dtype=np.float64)
    if o.ndim == 1:
        o_l = (prim.R.T @ (o - prim.t)).astype(dirs.dtype)[:, None]
    else:
        o_l = rotate(prim.R.T, (o - prim.t[:, None]).astype(dirs.dtype))
    return o_l, rotate(prim.R.T, dirs)


def _safe(d: np.ndarray) -> np.ndarray:
    return np.where(np.abs(d) < 1e-12, np.where(d < 0, -1e-12, 1e-12), d)


def _slab(o: np.ndarray, d: np.ndarray, h: float) -> tuple[np.ndarray, np.ndarray]:
    inv = 1.0 / _safe(d)
    ta = (-h - o) * inv
    tb = (h - o) * inv
    return np.minimum(ta, tb), np.maximum(ta, tb)


def _quad_cyl(o: np.ndarray, d: np.ndarray, r: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Entry/exit of the infinite cylinder x^2 + y^2 = r^2; ``ok`` False where the ray misses."""
    a = d[0] * d[0] + d[1] * d[1]
    b = 2.0 * (o[0] * d[0] + o[1] * d[1])
    c = o[0] * o[0] + o[1] * o[1] - r * r
    parallel = a < 1e-12
    a_s = np.where(parallel, 1.0, a)
    disc = b * b - 4.0 * a_s * c
    ok = np.where(parallel, c <= 0.0, disc >= 0.0)
    sq = np.sqrt(np.maximum(disc, 0.0))
    inv2a = 0.5 / a_s
    t0 = np.where(parallel, -np.inf, (-b - sq) * inv2a)
    t1 = np.where(parallel, np.inf, (-b + sq) * inv2a)
    return t0, t1, ok


def _finish(t0: np.ndarray, t1: np.ndarray, hit: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
    ok = (t1 > EPS_T) & (t1 >= t0)
    if hit is not None:
        ok &= hit
    ahead = t0 > EPS_T
    t_in = np.where(ok, np.where(ahead, t0, t1), np.inf)
    # inside the solid: the entry is behind us, the first surface ahead is the exit
    t_out = np.where(ok & ahead, t1, np.inf)
    return t_in, t_out


def hit_distances(prim: Primitive, o: np.ndarray, d: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(t_in, t_out) of local rays: origin ``o`` (3,) / (3, 1) / (3, N), directions ``d`` (3, N)."""
    s = prim.size
    o = o.reshape(3, -1) if o.ndim == 1 else o
    if prim.kind == "box":
        h = s.astype(d.dtype)
        t0, t1 = _slab(o[0], d[0], h[0])
        for k in (1, 2):
            a, b = _slab(o[k], d[k], h[k])
            t0 = np.maximum(t0, a)
            t1 = np.minimum(t1, b)
        return _finish(t0, t1, None)
    if prim.kind == "cylinder":
        ts0, ts1, ok = _quad_cyl(o, d, s[0])
        tz0, tz1 = _slab(o[2], d[2], s[2])
        return _finish(np.maximum(ts0, tz0), np.minimum(ts1, tz1), ok)
    if prim.kind == "ellipsoid":
        sc = (1.0 / s).astype(d.dtype)[:, None]
        os_ = o * sc
        ds_ = d * sc
        a = (ds_ * ds_).sum(axis=0)
        b = 2.0 * (os_ * ds_).sum(axis=0)
        c = (os_ * os_).sum(axis=0) - 1.0
        disc = b * b - 4.0 * a * c
        sq = np.sqrt(np.maximum(disc, 0.0))
        inv2a = 0.5 / a
        return _finish((-b - sq) * inv2a, (-b + sq) * inv2a, disc >= 0.0)
    # annulus: the outer cylinder slab minus the inner hole
    r_out, r_in, hz = s
    a0, a1, ok_o = _quad_cyl(o, d, r_out)
    tz0, tz1 = _slab(o[2], d[2], hz)
    A0 = np.maximum(a0, tz0)
    A1 = np.minimum(a1, tz1)
    ok = ok_o & (A1 >= A0)
    b0, b1, ok_i = _quad_cyl(o, d, r_in)
    b0 = np.where(ok_i, b0, np.inf)
    b1 = np.where(ok_i, b1, -np.inf)
    start = np.maximum(A0, EPS_T)
    in_hole = (b0 < start) & (start < b1)
    entry = np.where(in_hole, b1, start)
    entry_ok = ok & (entry <= A1) & (A1 > EPS_T)
    t_in = np.where(entry_ok, entry, np.inf)
    exit_ = np.where((b0 > entry) & (b0 < A1), b0, A1)
    t_out = np.where(entry_ok, exit_, np.inf)
    return t_in, t_out


def outward_normal(prim: Primitive, p: np.ndarray) -> np.ndarray:
    """Local outward unit normals at local surface points ``p`` (3, N)."""
    s = prim.size
    n = np.zeros_like(p)
    if prim.kind == "box":
        q = np.abs(p) / s.astype(p.dtype)[:, None]
        ax = q.argmax(axis=0)
        idx = np.arange(p.shape[1])
        n[ax, idx] = np.sign(p[ax, idx])
        return n
    if prim.kind == "cylinder":
        r, hz = s[0], s[2]
        side = np.hypot(p[0], p[1]) * (1.0 / r) >= np.abs(p[2]) * (1.0 / hz)
        inv = 1.0 / max(r, 1e-9)
        n[0] = np.where(side, p[0] * inv, 0.0)
        n[1] = np.where(side, p[1] * inv, 0.0)
        n[2] = np.where(side, 0.0, np.sign(p[2]))
        return n
    if prim.kind == "ellipsoid":
        g = p * (1.0 / (s * s)).astype(p.dtype)[:, None]
        return g / np.maximum(np.sqrt((g * g).sum(axis=0)), 1e-12)[None, :]
    return _torus_normal(p, s[0], s[1])


def _torus_normal(p: np.ndarray, r_out: float, r_in: float) -> np.ndarray:
    """Normal of the torus that the annulus stands for: rounded tread and sidewalls."""
    rho = np.maximum(np.hypot(p[0], p[1]), 1e-9)
    r_mid = 0.5 * (r_out + r_in)
    tube = 0.5 * (r_out - r_in)
    n = np.empty_like(p)
    radial = (rho - r_mid) / tube
    n[0] = radial * p[0] / rho
    n[1] = radial * p[1] / rho
    n[2] = p[2] / max(tube, 1e-9)
    return n / np.maximum(np.sqrt((n * n).sum(axis=0)), 1e-12)[None, :]


def _at(o: np.ndarray, d: np.ndarray, t: np.ndarray) -> np.ndarray:
    return o + d * np.where(np.isfinite(t), t, 0.0)[None, :]


def intersect(prim: Primitive, origin: np.ndarray, dirs: np.ndarray) -> Hit:
    """Intersect world rays (directions (3, N)) with one primitive; normals local, outward."""
    o, d = to_local(prim, origin, dirs)
    t_in, t_out = hit_distances(prim, o, d)
    return Hit(t_in, t_out, outward_normal(prim, _at(o, d, t_in)), outward_normal(prim, _at(o, d, t_out)))


def surface_uv(prim: Primitive, p: np.ndarray, n: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Surface coordinates (metres) of local points ``p`` (3, N) with local normals ``n``, for texturing."""
    s = prim.size
    if prim.kind == "box":
        ax = np.abs(n).argmax(axis=0)
        u = np.where(ax == 0, p[1], p[0])
        v = np.where(ax == 2, p[1], p[2])
        return u, v
    ang = np.arctan2(p[1], p[0])
    if prim.kind == "cylinder":
        cap = np.abs(n[2]) > 0.5
        u = np.where(cap, p[0], ang * s[0])
        v = np.where(cap, p[1], p[2])
        return u, v
    if prim.kind == "ellipsoid":
        return ang * (0.5 * (s[0] + s[1])), p[2]
    rho = np.hypot(p[0], p[1])
    cap = np.abs(np.abs(p[2]) - s[2]) < 2e-3
    u = ang * (0.5 * (s[0] + s[1]))
    v = np.where(cap, rho, p[2] + (s[2] + s[0]))
    return u, v


def mesh_coverage(prim: Primitive, u: np.ndarray, v: np.ndarray, footprint_m: np.ndarray) -> np.ndarray:
    """Fraction of a pixel covered by wire (anti-aliased) for a see-through mesh surface."""
    m = prim.material
    cell, wire = m.mesh_cell_m, m.mesh_wire_m
    fp = np.maximum(footprint_m, 1e-4)

    def line(c):
        q = c * (1.0 / cell)
        e = np.abs(q - np.round(q)) * cell  # distance to the nearest wire centre line
        overlap = np.minimum(e + 0.5 * fp, 0.5 * wire) - np.maximum(e - 0.5 * fp, -0.5 * wire)
        return np.clip(overlap / fp, 0.0, 1.0)

    cu = line(u)
    cv = line(v)
    return 1.0 - (1.0 - cu) * (1.0 - cv)
