"""The simulated world: the pool or tank, the objects on its floor, and ray casting against both.

World frame: local NED, origin at the pool centre on the water surface (z = 0), floor at
``z = depth``. Everything is static; the vehicle moves through it (``trajectory.py``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from onboard.harness.sim.catalog import CLASSES, centre_height, class_size, material
from onboard.harness.sim.geometry import Material, Primitive, hit_distances, outward_normal, to_local
from onboard.harness.sim.scenario import ObjectSpec, Scenario
from onboard.harness.sim.textures import floor_texture, wall_texture
from onboard.frames import rot_z

FLOOR, WALL, SURFACE = 0, 1, 2

# acoustic backscatter strength of the pool surfaces
FLOOR_REFLECTIVITY = {"tiles": 0.10, "concrete": 0.16, "sand": 0.2}
WALL_REFLECTIVITY = {"tiles": 0.16, "concrete": 0.2, "steel": 0.3}


@dataclass(frozen=True)
class TruthObject:
    """Ground truth of one object: world NED centre, extent (along its x, y, height), yaw."""

    id: int
    class_id: int
    class_name: str
    position: tuple[float, float, float]
    size: tuple[float, float, float]
    yaw_rad: float
    compact: bool
    scored: bool = True  # False: a distractor the map score ignores (ObjectSpec.excluded_from_score)

    def as_dict(self) -> dict:
        return {
            "id": self.id,
            "class_id": self.class_id,
            "class_name": self.class_name,
            "position_ned_m": list(self.position),
            "size_m": list(self.size),
            "yaw_rad": self.yaw_rad,
            "scored": self.scored,
        }


BIG_M = 1.0e4  # stand-in for "never" along a ray, metres (finite so that it interpolates)
SEAM_MARGIN_M = 0.5  # extrapolated surface coordinates are kept this far past their surface's edge


@dataclass
class PoolMaps:
    """Per-ray pool fields (see :meth:`World.pool_maps`); vectors planar (3, N) or (2, N), world NED."""

    t: np.ndarray  # distance to the first pool surface, m
    kind: np.ndarray  # FLOOR, WALL, SURFACE (int8)
    normal: np.ndarray  # (3, N) normal of the first surface, pointing into the water
    point: np.ndarray  # (3, N) first hit point
    z_wall: np.ndarray  # depth of the wall crossing, m (> pool depth: floor first; < 0: surface first)
    floor_uv: np.ndarray  # (2, N) floor-plane crossing (east, north), m, extrapolated past the walls
    wall_uv: np.ndarray  # (2, N) wall crossing (along the wall, depth), m


@dataclass
class PoolHit:
    t: np.ndarray
    kind: np.ndarray  # FLOOR, WALL, SURFACE
    normal: np.ndarray  # world, pointing into the water
    u: np.ndarray  # surface coordinates for texturing, metres
    v: np.ndarray


class World:
    """Pool geometry, object primitives, ground truth."""

    def __init__(self, scenario: Scenario) -> None:
        self.scenario = scenario
        pool = scenario.pool
        self.depth = pool.depth_m
        self.shape = pool.shape
        self.half_l = pool.length_m / 2
        self.half_w = pool.width_m / 2
        self.radius = pool.diameter_m / 2
        self.floor_kind = pool.floor
        self.wall_kind = pool.wall
        self.floor_tex, self.floor_texel = floor_texture(pool.floor, pool.lane_lines)
        self.wall_tex, self.wall_texel = wall_texture(pool.wall)
        self.floor_reflectivity = FLOOR_REFLECTIVITY[pool.floor]
        self.wall_reflectivity = WALL_REFLECTIVITY[pool.wall]
        self.objects: list[TruthObject] = []
        self.primitives: list[Primitive] = []
        for i, spec in enumerate(scenario.objects):
            self._add_object(i, spec)
        self.opaque = [p for p in self.primitives if not p.material.is_mesh]
        self.meshes = [p for p in self.primitives if p.material.is_mesh]

    # --- objects --------------------------------------------------------------------------------

    def _add_object(self, index: int, spec: ObjectSpec) -> None:
        cls = CLASSES[spec.cls]
        yaw = math.radians(spec.yaw_deg)
        n, e = spec.north_m, spec.east_m
        if spec.lean_against_wall:
            n, e, yaw = self._against_wall(n, e)
        R_obj = rot_z(yaw)
        origin = np.array([n, e, self.depth])
        for ps in cls.build(spec.scale, self.depth):
            self.primitives.append(
                Primitive(
                    kind=ps.kind,
                    size=np.array(ps.size),
                    R=R_obj @ ps.R,
                    t=origin + R_obj @ np.array(ps.t, dtype=float),
                    material=material(ps.material),
                    obj=index,
                )
            )
        size = class_size(spec.cls, spec.scale, self.depth)
        centre = (n, e, self.depth - centre_height(spec.cls, spec.scale, self.depth))
        self.objects.append(
            TruthObject(
                index, cls.class_id, cls.name, centre, size, yaw, cls.compact, scored=not spec.excluded_from_score
            )
        )

    def _against_wall(self, n: float, e: float) -> tuple[float, float, float]:
        """Snap a position to 0.12 m from the nearest wall, object x axis facing the wall."""
        gap = 0.12
        if self.shape == "circle":
            a = math.atan2(e, n)
            r = self.radius - gap
            return r * math.cos(a), r * math.sin(a), a
        cands = [
            (self.half_l - n, (self.half_l - gap, e, 0.0)),
            (n + self.half_l, (-self.half_l + gap, e, math.pi)),
            (self.half_w - e, (n, self.half_w - gap, math.pi / 2)),
            (e + self.half_w, (n, -self.half_w + gap, -math.pi / 2)),
        ]
        return min(cands, key=lambda c: c[0])[1]

    # --- pool -----------------------------------------------------------------------------------

    def inside(self, p: np.ndarray) -> bool:
        if not (0.0 < p[2] < self.depth):
            return False
        if self.shape == "circle":
            return math.hypot(p[0], p[1]) < self.radius
        return abs(p[0]) < self.half_l and abs(p[1]) < self.half_w

    def pool_hit(self, origin: np.ndarray, dirs: np.ndarray) -> PoolHit:
        """First pool surface (floor, wall, water surface) along rays starting inside the pool.

        ``origin`` (3,) or (3, N), ``dirs`` (3, N) unit vectors, world NED. ``u, v`` are the
        surface coordinates of the surface hit (floor: east, north; wall: along the wall, depth).
        """
        m = self.pool_maps(origin, dirs)
        floor = m.kind == FLOOR
        u = np.where(floor, m.floor_uv[0], m.wall_uv[0])
        v = np.where(floor, m.floor_uv[1], m.wall_uv[1])
        return PoolHit(m.t, m.kind, m.normal, u, v)

    def pool_maps(self, origin: np.ndarray, dirs: np.ndarray) -> PoolMaps:
        """Pool hits plus the smooth per-ray fields an image-space renderer interpolates.

        Besides the first hit, every ray gets the floor-plane coordinates of its (possibly
        extrapolated) floor-plane crossing and the coordinates and depth of its wall crossing.
        These are continuous over an image, so they can be shaded on a coarse grid and
        interpolated; the kind of surface follows from the wall crossing's depth alone
        (below the floor: the floor is hit first; above the surface: the surface is).
        """
        o = np.asarray(origin)
        if o.ndim == 1:
            ox, oy, oz = (float(o[0]), float(o[1]), float(o[2]))
        else:
            ox, oy, oz = o[0], o[1], o[2]
        dx, dy, dz = dirs[0], dirs[1], dirs[2]
        ft = dirs.dtype.type
        big = ft(BIG_M)
        with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
            dz_dn = np.maximum(dz, ft(1e-3))  # the floor plane is crossed by every ray, extrapolated upwards
            t_fplane = (ft(self.depth) - oz) / dz_dn
            t_floor = np.where(dz > 1e-9, t_fplane, big)
            t_surf = np.where(dz < -1e-9, -oz / np.minimum(dz, ft(-1e-9)), big)
            if self.shape == "rectangle":
                tx = np.where(
                    dx > 1e-9, (ft(self.half_l) - ox) / dx, np.where(dx < -1e-9, (ft(-self.half_l) - ox) / dx, big)
                )
                ty = np.where(
                    dy > 1e-9, (ft(self.half_w) - oy) / dy, np.where(dy < -1e-9, (ft(-self.half_w) - oy) / dy, big)
                )
                t_wall = np.minimum(np.minimum(tx, ty), big)
                on_x = tx <= ty
            else:
                a = dx * dx + dy * dy
                b = 2 * (ox * dx + oy * dy)
                c = ox * ox + oy * oy - self.radius**2
                disc = np.maximum(b * b - 4 * a * c, 0.0)
                t_wall = np.where(a > 1e-12, (-b + np.sqrt(disc)) / (2 * np.maximum(a, 1e-12)), big)
                t_wall = np.minimum(t_wall, big)
        t = np.minimum(np.minimum(t_floor, t_surf), t_wall)
        kind = np.full(t.shape, WALL, dtype=np.int8)
        kind[t == t_floor] = FLOOR
        kind[t == t_surf] = SURFACE
        wx = ox + dx * t_wall
        wy = oy + dy * t_wall
        wz = np.clip(oz + dz * t_wall, -BIG_M, BIG_M)
        n = t.size
        normal = np.zeros((3, n), dtype=dirs.dtype)
        normal[2] = np.where(kind == FLOOR, -1.0, np.where(kind == SURFACE, 1.0, 0.0))
        wall = kind == WALL
        if self.shape == "rectangle":
            normal[0] = np.where(wall & on_x, -np.sign(dx), 0.0)
            normal[1] = np.where(wall & ~on_x, -np.sign(dy), 0.0)
            along = np.where(on_x, wy, wx)
        else:
            normal[0] = np.where(wall, -wx / self.radius, 0.0)
            normal[1] = np.where(wall, -wy / self.radius, 0.0)
            along = self._circle_along(wx, wy, float(np.mean(dx)), float(np.mean(dy)))
        # extrapolations matter only next to the seams they continue: clamp them near the pool
        ext = self.radius if self.shape == "circle" else max(self.half_l, self.half_w)
        fx = np.clip(ox + dx * t_fplane, -ext - SEAM_MARGIN_M, ext + SEAM_MARGIN_M)
        fy = np.clip(oy + dy * t_fplane, -ext - SEAM_MARGIN_M, ext + SEAM_MARGIN_M)
        wz = np.clip(wz, -SEAM_MARGIN_M, self.depth + SEAM_MARGIN_M)
        point = np.stack([ox + dx * t, oy + dy * t, oz + dz * t])
        floor_uv = np.stack([fy, fx])
        wall_uv = np.stack([along, wz])
        return PoolMaps(t, kind, normal, point, wz, floor_uv, wall_uv)

    def pool_first(self, origin: np.ndarray, dirs: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Lean first pool hit for one origin (3,) and rays (3, N): (t m, kind, |cos| of the incidence angle)."""
        ox, oy, oz = (float(v) for v in origin)
        dx, dy, dz = dirs[0], dirs[1], dirs[2]
        ft = dirs.dtype.type
        big = ft(BIG_M)
        adz = np.abs(dz)
        with np.errstate(divide="ignore", invalid="ignore"):
            t_floor = np.where(dz > 1e-9, (ft(self.depth) - oz) / np.maximum(dz, ft(1e-9)), big)
            t_surf = np.where(dz < -1e-9, -oz / np.minimum(dz, ft(-1e-9)), big)
            if self.shape == "rectangle":
                adx, ady = np.maximum(np.abs(dx), ft(1e-9)), np.maximum(np.abs(dy), ft(1e-9))
                tx = (ft(self.half_l) - np.sign(dx) * ox) / adx
                ty = (ft(self.half_w) - np.sign(dy) * oy) / ady
                t_wall = np.minimum(np.minimum(tx, ty), big)
                cos_wall = np.where(tx <= ty, adx, ady)
            else:
                a = dx * dx + dy * dy
                b = 2 * (ox * dx + oy * dy)
                c = ox * ox + oy * oy - self.radius**2
                disc = np.maximum(b * b - 4 * a * c, 0.0)
                t_wall = np.minimum(np.where(a > 1e-12, (-b + np.sqrt(disc)) / (2 * np.maximum(a, 1e-12)), big), big)
                cos_wall = np.abs((ox + dx * t_wall) * dx + (oy + dy * t_wall) * dy) * ft(1.0 / self.radius)
        t = np.minimum(np.minimum(t_floor, t_surf), t_wall)
        kind = np.full(t.shape, WALL, dtype=np.int8)
        flat = t == t_floor
        kind[flat] = FLOOR
        kind[t == t_surf] = SURFACE
        cos_i = np.where(kind == WALL, cos_wall, adz)
        return t, kind, cos_i

    def _circle_along(self, wx: np.ndarray, wy: np.ndarray, look_x: float, look_y: float) -> np.ndarray:
        """Arc length along a circular wall, with the angle's branch cut behind the viewer.

        The arc is scaled so the circumference holds a whole number of wall-texture periods,
        which makes the texture seamless whichever branch a view uses.
        """
        ref = math.atan2(look_y, look_x)
        ang = np.arctan2(wy, wx) - ref
        ang = (ang + math.pi) % (2 * math.pi) - math.pi + ref
        period = self.wall_tex.shape[1] * self.wall_texel
        n_periods = max(1, round(2 * math.pi * self.radius / period))
        return ang * (n_periods * period / (2 * math.pi))

    # --- generic casting ------------------------------------------------------------------------

    def cast(
        self, origin: np.ndarray, dirs: np.ndarray, *, include_mesh: bool = False
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Nearest hit along rays (dirs (3, N), origin (3,) or (3, N)):
        (t, world normal (3, N), object index or -1, acoustic reflectivity)."""
        ph = self.pool_hit(origin, dirs)
        t = ph.t.astype(np.float64)
        normal = ph.normal.astype(np.float64)
        obj = np.full(t.shape, -1, dtype=np.int32)
        refl = np.where(
            ph.kind == FLOOR, self.floor_reflectivity, np.where(ph.kind == WALL, self.wall_reflectivity, 0.0)
        ).astype(np.float64)
        prims = self.primitives if include_mesh else self.opaque
        multi = np.ndim(origin) > 1
        for prim in prims:
            sel = ray_sphere_candidates(origin, dirs, prim.t, prim.bound_r)
            idx = np.flatnonzero(sel)
            if idx.size == 0:
                continue
            o_l, d_l = to_local(prim, origin[:, idx] if multi else origin, dirs[:, idx])
            t_in, _t_out = hit_distances(prim, o_l, d_l)
            k = np.flatnonzero(t_in < t[idx])
            if k.size == 0:
                continue
            j = idx[k]
            p_l = (o_l[:, k] if o_l.shape[1] > 1 else o_l) + d_l[:, k] * t_in[k][None, :]
            t[j] = t_in[k]
            normal[:, j] = prim.R @ outward_normal(prim, p_l)
            obj[j] = prim.obj
            refl[j] = prim.material.reflectivity
        return t, normal, obj, refl


def ray_sphere_candidates(origin: np.ndarray, dirs: np.ndarray, centre: np.ndarray, radius: float) -> np.ndarray:
    """Rays (dirs (3, N)) that may hit a sphere (cheap culling test)."""
    if np.ndim(origin) > 1:
        oc = centre[:, None] - origin
        tca = (oc * dirs).sum(axis=0)
        d2 = (oc * oc).sum(axis=0) - tca * tca
    else:
        oc = (np.asarray(centre) - np.asarray(origin)).astype(dirs.dtype)
        tca = oc @ dirs
        d2 = float(oc @ oc) - tca * tca
    return (d2 <= radius * radius) & (tca + radius > 0)


def material_of(prim: Primitive) -> Material:
    return prim.material
