"""The camera model and the underwater renderer.

Pinhole with plumb-bob distortion (OpenCV's k1, k2, p1, p2, k3): every pixel of the *distorted*
image as captured gets its ray once (``cv2.undistortPoints``), so rendering and projection agree
with the intrinsics the pipeline is configured with. Frames: optical camera frame (x right,
y down, z forward); world NED.

Rendering, per frame:

1. The pool (floor, walls, water surface) is shaded on a half-resolution grid: ray casting,
   lighting and the water terms vary smoothly over the image, so they are computed there and
   interpolated (``cv2.resize``); the surface textures are looked up at full resolution through
   interpolated texture coordinates (``cv2.remap``), and which surface a pixel shows follows from
   an interpolated, continuous field (the depth of the ray's wall crossing), so tile grout, lane
   lines and the floor/wall seam stay sharp.
2. Objects are ray cast at full resolution, but only inside the projected bounding box of each
   primitive, in the primitive's own frame (camera rays rotated once per primitive), with a
   z-buffer; normals, texture and light are computed only for the pixels a primitive wins.
   See-through wire meshes are then composited back to front.

Shading: downwelling ambient light (with moving caustics on up-facing surfaces and scheduled
lighting changes) plus the vehicle lamps (cone, 1/r^2); then per-channel attenuation
``J exp(-c r) + B (1 - exp(-c r))`` (red is lost first, a blue-green veil with distance), forward
scatter (a share ``1 - exp(-k r)`` of the light from range r arrives as a blurred copy), optical
blur, signal-dependent sensor noise, vignetting and a display gamma. The water and camera values
are chosen from measured statistics of real pool frames (``oasis bench sim-realism``;
docs/sim/README.md says which value comes from which measurement). Ground truth: a per-pixel
object-index map; instance masks are object silhouettes with enclosed holes filled.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import cv2
import numpy as np

from onboard.harness.sim.geometry import Primitive, hit_distances, mesh_coverage, outward_normal, rotate, surface_uv
from onboard.harness.sim.scenario import CameraSpec, LightingSpec, Scenario, WaterSpec, camera_mount_transform
from onboard.harness.sim.textures import caustic_texture, noise_bank, remap_wrapped, sample_texture, wrap_coordinates
from onboard.harness.sim.world import FLOOR, SURFACE, WALL, World
from onboard.frames import RigidTransform

NEAR_M = 0.05
SNELL_COS = math.cos(math.asin(1.0 / 1.333))  # critical angle at the water surface
BACKGROUND_STEP = 2  # the pool is shaded on a grid this many pixels apart
RECT_MARGIN_PX = 3  # slack around a primitive's projected box (distortion bends its edges)
F32 = np.float32


class CameraModel:
    """Intrinsics, distortion and per-pixel rays of the distorted image."""

    def __init__(self, spec: CameraSpec) -> None:
        self.width, self.height = spec.width, spec.height
        self.K = np.array([[spec.fx, 0, spec.cx], [0, spec.fy, spec.cy], [0, 0, 1]], dtype=np.float64)
        self.D = np.array(spec.distortion, dtype=np.float64)
        self.fx, self.fy, self.cx, self.cy = spec.fx, spec.fy, spec.cx, spec.cy
        uu, vv = np.meshgrid(np.arange(self.width, dtype=np.float64), np.arange(self.height, dtype=np.float64))
        self.rays = self.rays_at(uu, vv)  # (H, W, 3) float32, unit, camera frame
        # the distortion's radial map must be monotonic to bound primitives by projected corners
        r_img = float(np.max(np.hypot(self.rays[..., 0] / self.rays[..., 2], self.rays[..., 1] / self.rays[..., 2])))
        r = np.linspace(0.0, 4.0 * r_img, 2000)
        k1, k2, _p1, _p2, k3 = self.D
        rd = r * (1 + k1 * r**2 + k2 * r**4 + k3 * r**6)
        bad = np.flatnonzero(np.diff(rd) <= 0)
        self.r_monotonic = float(r[bad[0]]) if bad.size else math.inf

    def rays_at(self, u: np.ndarray, v: np.ndarray) -> np.ndarray:
        """Unit camera-frame rays (..., 3) float32 through distorted pixel coordinates ``u, v`` (same shape)."""
        pts = np.stack([np.asarray(u, dtype=np.float64).ravel(), np.asarray(v, dtype=np.float64).ravel()], axis=1)
        crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 40, 1e-10)
        und = cv2.undistortPoints(pts.reshape(-1, 1, 2), self.K, self.D, criteria=crit).reshape(-1, 2)
        rays = np.concatenate([und, np.ones((und.shape[0], 1))], axis=1)
        rays /= np.linalg.norm(rays, axis=1, keepdims=True)
        return rays.reshape(*np.shape(u), 3).astype(np.float32)

    def project(self, p_cam: np.ndarray) -> np.ndarray:
        """Camera-frame points (N, 3) -> distorted pixel coordinates (N, 2); NaN behind the camera."""
        p = np.atleast_2d(np.asarray(p_cam, dtype=np.float64))
        z = p[:, 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            x = p[:, 0] / z
            y = p[:, 1] / z
        k1, k2, p1, p2, k3 = self.D
        r2 = x * x + y * y
        radial = 1 + k1 * r2 + k2 * r2 * r2 + k3 * r2**3
        xd = x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
        yd = y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y
        uv = np.stack([self.fx * xd + self.cx, self.fy * yd + self.cy], axis=1)
        uv[z <= NEAR_M] = np.nan
        return uv


@dataclass
class Frame:
    """One rendered frame: 8-bit BGR image (as captured, distorted) and ground truth."""

    bgr: np.ndarray
    ids: np.ndarray  # (H, W) int16 object index, -1 = no object (holes filled)
    depth: np.ndarray  # (H, W) float32 range along the ray to the first opaque surface, m
    boxes: dict[int, tuple[int, int, int, int]] = field(
        default_factory=dict
    )  # object -> (x0, y0, x1, y1) bounding its pixels


def lighting_gain(lighting: LightingSpec, t_s: float) -> float:
    """Illumination factor at time t from the scheduled lighting changes (raised-cosine windows)."""
    g = 1.0
    for ch in lighting.changes:
        x = (t_s - ch.start_s) / ch.duration_s
        if 0.0 <= x <= 1.0:
            w = 0.5 - 0.5 * math.cos(2 * math.pi * x)
            g *= 1.0 + (ch.gain - 1.0) * w
    return g


@dataclass
class _Target:
    """The frame being rendered: flat views of the colour, depth and index buffers."""

    img: np.ndarray  # (H*W, 3) float32 linear RGB, water included
    zbuf: np.ndarray  # (H*W,) float32
    zbuf2d: np.ndarray  # (H, W) view of zbuf
    ids: np.ndarray  # (H*W,) int16
    boxes: dict[int, tuple[int, int, int, int]]
    cam: np.ndarray  # camera centre, world
    R_wc: np.ndarray  # world_R_camera
    t_s: float
    amb_gain: float
    veil: np.ndarray  # (3,) veiling light at this time


class Renderer:
    """Renders camera frames of a world from body poses."""

    def __init__(self, scenario: Scenario, world: World) -> None:
        self.spec: CameraSpec = scenario.camera
        self.water: WaterSpec = scenario.water
        self.lighting: LightingSpec = scenario.lighting
        self.world = world
        self.model = CameraModel(self.spec)
        self.body_T_cam = RigidTransform.from_config(camera_mount_transform(self.spec.mount))
        m = self.model
        h, w = m.height, m.width
        self.rays = np.ascontiguousarray(m.rays.transpose(2, 0, 1))  # (3, H, W) camera frame
        self.rays_flat = self.rays.reshape(3, -1)
        self.cone = np.exp(-(1.0 - m.rays[..., 2]) / 0.16).astype(np.float32).reshape(-1)  # lamp beam pattern
        vignette = 1.0 - self.spec.vignetting * (1.0 - m.rays[..., 2] ** 3)
        self.gain = (self.lighting.exposure * vignette).astype(np.float32)[..., None]
        self.max_angle = float(np.arccos(np.clip(m.rays[..., 2].min(), -1.0, 1.0)))
        # background grid: sample j sits at full-resolution coordinate (j + 0.5) * W / w_lo - 0.5,
        # which is where cv2.resize's bilinear upsampling expects it
        self.h_lo, self.w_lo = -(-h // BACKGROUND_STEP), -(-w // BACKGROUND_STEP)
        xs = (np.arange(self.w_lo) + 0.5) * (w / self.w_lo) - 0.5
        ys = (np.arange(self.h_lo) + 0.5) * (h / self.h_lo) - 0.5
        uu, vv = np.meshgrid(xs, ys)
        lo = m.rays_at(uu, vv)
        self.rays_lo = np.ascontiguousarray(lo.reshape(-1, 3).T)  # (3, P_lo)
        self.cone_lo = np.exp(-(1.0 - self.rays_lo[2]) / 0.16).astype(np.float32)
        self.atten = np.asarray(self.water.attenuation_rgb, dtype=np.float32) * self.water.turbidity
        self.veil_rgb = np.asarray(self.water.backscatter_rgb, dtype=np.float32) * min(
            1.0, 0.35 + 0.65 * self.water.turbidity
        )
        self.caustics = caustic_texture()
        self.noise = noise_bank()
        self._albedo = np.zeros((h, w, 3), dtype=np.float32)
        self._atlas, self._atlas_period = surface_atlas(world.floor_tex, world.wall_tex)
        self.seed = scenario.seed
        self._pix = h * w

    # --- helpers ------------------------------------------------------------------------------

    def camera_pose(self, p_body: np.ndarray, R_body: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(camera centre in world, world_R_camera) for a body pose."""
        R_wc = R_body @ self.body_T_cam.R
        c = p_body + R_body @ self.body_T_cam.t
        return c, R_wc

    def _irradiance(
        self,
        up: np.ndarray,
        px: np.ndarray,
        py: np.ndarray,
        pz: np.ndarray,
        cos_lamp: np.ndarray,
        t: np.ndarray,
        cone: np.ndarray,
        t_s: float,
        amb_gain: float,
    ) -> np.ndarray:
        """Irradiance factor (N,): ambient from above (+ caustics on up-facing surfaces) + lamps.

        ``up`` = how much the surface faces up (0..1), ``p*`` world point (m), ``cos_lamp`` =
        cosine between the surface normal and the direction back to the camera, ``t`` range (m).
        """
        L = self.lighting
        amb = F32(L.ambient * amb_gain) * (F32(0.28) + F32(0.72) * up)
        if L.caustics > 0:
            facing = np.flatnonzero(up > 0.3)
            if facing.size:
                c = self._caustic(px[facing], py[facing], t_s)
                depth_fade = np.exp(-np.maximum(pz[facing] - 0.5, 0.0) / 5.0).astype(np.float32)
                amb[facing] *= F32(1.0) + F32(L.caustics) * depth_fade * up[facing] * (c - F32(1.0))
        lam = np.clip(cos_lamp, 0.0, 1.0)
        lamp = F32(L.vehicle_lights) * lam * cone / (F32(0.35) + t * t)
        return (amb + lamp).astype(np.float32)

    def _caustic(self, x: np.ndarray, y: np.ndarray, t_s: float) -> np.ndarray:
        L = self.lighting
        n = self.caustics.shape[0]
        scale = n / (L.caustic_scale_m * 10.0)  # the texture holds ~10 cells
        drift = L.caustic_speed_mps * t_s
        tex = self.caustics
        c1 = sample_texture(tex, 1.0, (x + drift) * scale, (y + 0.6 * drift) * scale)
        c2 = sample_texture(tex, 1.0, (x * 0.83 - 0.7 * drift) * scale + 37.0, (y * 0.83 + 0.9 * drift) * scale + 11.0)
        return np.minimum(c1, c2) * np.float32(1.6)

    def _transmittance(self, t: np.ndarray) -> np.ndarray:
        """Per-channel water transmittance (N, 3) over ranges t (N,)."""
        return np.exp(-t.astype(np.float32)[:, None] * self.atten[None, :])

    # --- rendering ----------------------------------------------------------------------------

    def render(self, p_body: np.ndarray, R_body: np.ndarray, t_s: float, frame_index: int) -> Frame:
        """Render the frame seen from a body pose (world NED) at run time ``t_s``."""
        m = self.model
        h, w = m.height, m.width
        cam, R_wc = self.camera_pose(p_body, R_body)
        amb_gain = lighting_gain(self.lighting, t_s)
        veil_gain = self.lighting.ambient * amb_gain * 1.25 + 0.15 * self.lighting.vehicle_lights
        veil = (self.veil_rgb * np.float32(veil_gain)).astype(np.float32)
        img, zbuf = self._background(cam, R_wc, t_s, amb_gain, veil)
        tgt = _Target(
            img.reshape(-1, 3),
            zbuf.reshape(-1),
            zbuf,
            np.full(self._pix, -1, dtype=np.int16),
            {},
            cam,
            R_wc,
            t_s,
            amb_gain,
            veil,
        )
        R_cw = R_wc.T
        for prim in self.world.opaque:
            fp = self._footprint(prim, cam, R_cw)
            if fp is not None:
                self._draw(prim, fp, tgt, mesh=False)
        meshes = sorted(self.world.meshes, key=lambda p: -float(np.linalg.norm(p.t - cam)))
        if meshes:
            zmask = zbuf.copy()
            for prim in meshes:
                fp = self._footprint(prim, cam, R_cw)
                if fp is not None:
                    self._draw(prim, fp, tgt, mesh=True, zmask=zmask.reshape(-1))
        ids = tgt.ids.reshape(h, w)
        self._forward_scatter(img, zbuf)
        bgr = self._sensor(img, frame_index)
        return Frame(bgr=bgr, ids=fill_holes(ids, tgt.boxes), depth=zbuf, boxes=tgt.boxes)

    def _background(
        self, cam: np.ndarray, R_wc: np.ndarray, t_s: float, amb_gain: float, veil: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """The pool as seen from ``cam``: (linear RGB (H, W, 3) with water, range (H, W)) float32."""
        m = self.model
        h, w = m.height, m.width
        hl, wl = self.h_lo, self.w_lo
        world = self.world
        d = rotate(R_wc, self.rays_lo)
        pm = world.pool_maps(cam.astype(np.float32), d)
        t = pm.t
        n = pm.normal
        up = np.clip(-n[2], 0.0, 1.0)
        cos_lamp = -(n[0] * d[0] + n[1] * d[1] + n[2] * d[2])
        irr = self._irradiance(up, pm.point[0], pm.point[1], pm.point[2], cos_lamp, t, self.cone_lo, t_s, amb_gain)
        tr = np.exp(-self.atten[:, None] * t[None, :])  # (3, P) planar: numpy's fast loops
        lit = tr * irr[None, :]  # multiplies the albedo
        add = veil[:, None] * (F32(1.0) - tr)  # veiling light, added
        surf = np.flatnonzero(pm.kind == SURFACE)
        if surf.size:
            cosv = -d[2, surf]
            window = np.clip((cosv - SNELL_COS) / 0.05, 0.0, 1.0)[None, :]
            sky = np.array([0.9, 1.0, 1.05], dtype=np.float32) * F32(self.lighting.ambient * amb_gain * 2.2)
            mirror = veil * F32(0.7)
            add[:, surf] += (window * sky[:, None] + (1 - window) * mirror[:, None]) * tr[:, surf]
            lit[:, surf] = 0.0
        size = (w, h)
        lit_img = cv2.resize(cv2.merge([c.reshape(hl, wl) for c in lit]), size, interpolation=cv2.INTER_LINEAR)
        add_img = cv2.resize(cv2.merge([c.reshape(hl, wl) for c in add]), size, interpolation=cv2.INTER_LINEAR)
        fields = cv2.resize(
            cv2.merge([pm.z_wall.reshape(hl, wl), t.reshape(hl, wl)]), size, interpolation=cv2.INTER_LINEAR
        )
        z_wall = fields[..., 0]
        zbuf = np.ascontiguousarray(fields[..., 1])
        albedo = self._albedo
        albedo.fill(0.0)
        kind_lo = pm.kind.reshape(hl, wl)
        floor_rows = self._rows(kind_lo == FLOOR, h)
        wall_rows = self._rows(kind_lo == WALL, h)
        fmap = wmap = None
        if floor_rows is not None:
            uv = pm.floor_uv * F32(1.0 / world.floor_texel)
            fmap = cv2.resize(
                cv2.merge([uv[0].reshape(hl, wl), uv[1].reshape(hl, wl)]), size, interpolation=cv2.INTER_LINEAR
            )
        if wall_rows is not None:
            uv = pm.wall_uv * F32(1.0 / world.wall_texel)
            wmap = cv2.resize(
                cv2.merge([uv[0].reshape(hl, wl), uv[1].reshape(hl, wl)]), size, interpolation=cv2.INTER_LINEAR
            )
            zw = z_wall[wall_rows[0] : wall_rows[1]]
            is_wall = ((zw >= 0.0) & (zw <= world.depth))[..., None]
        if self._atlas is not None and fmap is not None and wmap is not None:
            # one lookup into the stacked floor + wall textures (each with a wrap row below it)
            n = self._atlas_period
            y0, y1 = min(floor_rows[0], wall_rows[0]), max(floor_rows[1], wall_rows[1])
            wrap_coordinates(fmap, n)
            wy0, wy1 = wall_rows
            wsub = wrap_coordinates(wmap[wy0:wy1], n)
            wsub[..., 1] += F32(n + 1)
            np.copyto(fmap[wy0:wy1], wsub, where=is_wall)
            albedo[y0:y1] = cv2.remap(self._atlas, fmap[y0:y1], None, cv2.INTER_LINEAR, borderMode=cv2.BORDER_WRAP)
        else:
            if fmap is not None:
                y0, y1 = floor_rows
                albedo[y0:y1] = remap_wrapped(world.floor_tex, fmap[y0:y1])
            if wmap is not None:
                y0, y1 = wall_rows
                np.copyto(albedo[y0:y1], remap_wrapped(world.wall_tex, wmap[y0:y1]), where=is_wall)
        img = cv2.multiply(albedo, lit_img)
        cv2.add(img, add_img, dst=img)
        return img, zbuf

    def _rows(self, mask_lo: np.ndarray, h: int) -> tuple[int, int] | None:
        """Full-resolution row range covering the low-resolution rows where ``mask_lo`` is set (+ interpolation slack)."""
        rows = np.flatnonzero(mask_lo.any(axis=1))
        if rows.size == 0:
            return None
        s = h / self.h_lo
        return max(0, int(math.floor(rows[0] * s - s))), min(h, int(math.ceil((rows[-1] + 2) * s + 1)))

    def _footprint(
        self, prim: Primitive, cam: np.ndarray, R_cw: np.ndarray
    ) -> tuple[tuple[int, int, int, int], np.ndarray | None] | None:
        """Where the primitive can appear: (pixel rectangle x0, y0, x1, y1, flat pixel indices inside it or
        None for all of it), or None when it is out of view.

        The rectangle bounds the projections of the primitive's culling boxes (one box, or the
        segments of a long thin solid); when those cover little of their union's rectangle,
        only the pixels inside them are listed.
        """
        c = R_cw @ (prim.t - cam)
        r = prim.bound_r
        if c[2] + r < NEAR_M:
            return None
        dist = float(np.linalg.norm(c))
        m = self.model
        w, h = m.width, m.height
        if dist > r and math.acos(max(-1.0, min(1.0, c[2] / dist))) - math.asin(r / dist) > self.max_angle:
            return None
        R_cl = R_cw @ prim.R
        boxes = prim.cull_boxes
        k = boxes.shape[0]
        corners = (boxes[:, None, 0, :] + _CUBE[None, :, :] * boxes[:, None, 1, :]).reshape(-1, 3) @ R_cl.T + c[None, :]
        if (
            corners[:, 2].min() > 1.5 * NEAR_M
            and np.hypot(corners[:, 0], corners[:, 1]).max() < corners[:, 2].min() * m.r_monotonic
        ):
            uv = m.project(corners).reshape(k, 8, 2)
            lo = np.floor(uv.min(axis=1)) - RECT_MARGIN_PX
            hi = np.ceil(uv.max(axis=1)) + RECT_MARGIN_PX + 1
            return self._union(np.clip(lo, 0, (w, h)).astype(int), np.clip(hi, 0, (w, h)).astype(int))
        # (k, 20, 3), NaN where not a vertex of the visible part; clipped a little beyond NEAR_M where project() stops
        pts = clip_near(corners.reshape(k, 8, 3), 1.5 * NEAR_M)
        with np.errstate(invalid="ignore", divide="ignore"):
            radial = np.hypot(pts[..., 0], pts[..., 1]) / pts[..., 2]
        if np.nanmax(radial, initial=0.0) >= m.r_monotonic:
            return (0, 0, w, h), None
        visible = np.isfinite(pts[..., 2]).any(axis=1)  # boxes wholly behind the camera hold nothing visible
        if not visible.any():
            return None
        pts = pts[visible]
        uv = m.project(np.nan_to_num(pts.reshape(-1, 3), nan=0.0)).reshape(pts.shape[0], -1, 2)
        uv[~np.isfinite(pts[..., 2])] = np.nan
        with np.errstate(invalid="ignore"):
            lo = np.floor(np.nanmin(uv, axis=1)) - RECT_MARGIN_PX
            hi = np.ceil(np.nanmax(uv, axis=1)) + RECT_MARGIN_PX + 1
        return self._union(np.clip(lo, 0, (w, h)).astype(int), np.clip(hi, 0, (w, h)).astype(int))

    def _union(self, lo: np.ndarray, hi: np.ndarray) -> tuple[tuple[int, int, int, int], np.ndarray | None] | None:
        """Footprint of pixel boxes [lo, hi) (K, 2 each, x then y, clipped to the image)."""
        ok = (hi[:, 0] > lo[:, 0]) & (hi[:, 1] > lo[:, 1])
        if not ok.any():
            return None
        lo, hi = lo[ok], hi[ok]
        x0, y0 = (int(v) for v in lo.min(axis=0))
        x1, y1 = (int(v) for v in hi.max(axis=0))
        rect = (x0, y0, x1, y1)
        if lo.shape[0] == 1:
            return rect, None
        areas = np.prod(hi - lo, axis=1)
        bw, bh = x1 - x0, y1 - y0
        if areas.sum() >= 0.6 * bw * bh:
            return rect, None
        mask = np.zeros((bh, bw), dtype=bool)
        for (ax, ay), (bx, by) in zip(lo - (x0, y0), hi - (x0, y0), strict=True):
            mask[ay:by, ax:bx] = True
        local = np.flatnonzero(mask)
        return rect, (local // bw + y0) * self.model.width + (local % bw + x0)

    def _draw(
        self,
        prim: Primitive,
        footprint: tuple[tuple[int, int, int, int], np.ndarray | None],
        tgt: _Target,
        *,
        mesh: bool,
        zmask: np.ndarray | None = None,
    ) -> None:
        """Ray cast one primitive over its footprint and write what it wins into the frame."""
        rect, pix = footprint
        x0, y0, x1, y1 = rect
        ww = x1 - x0
        w = self.model.width
        R_lc = prim.R.T @ tgt.R_wc  # local_R_camera
        o_l = (prim.R.T @ (tgt.cam - prim.t)).astype(np.float32)[:, None]
        if pix is None:
            d_l = rotate(R_lc, self.rays[:, y0:y1, x0:x1]).reshape(3, -1)
            zb = tgt.zbuf2d[y0:y1, x0:x1].reshape(-1)
        else:
            d_l = rotate(R_lc, self.rays_flat[:, pix])
            zb = tgt.zbuf[pix]
        t_in, t_out = hit_distances(prim, o_l, d_l)
        layers = ((t_out, False), (t_in, True)) if mesh else ((t_in, True),)
        for t_layer, front in layers:
            k = np.flatnonzero(t_layer < zb)
            if k.size == 0:
                continue
            flat = (k // ww + y0) * w + (k % ww + x0) if pix is None else pix[k]
            t = t_layer[k].astype(np.float32)
            dk = d_l[:, k]
            colour, u, v, cos_v = self._shade(prim, o_l + dk * t[None, :], dk, t, self.cone[flat], tgt)
            if not mesh:
                tgt.img[flat] = colour
                tgt.zbuf[flat] = t
                tgt.ids[flat] = prim.obj
                self._grow_box(tgt, prim.obj, rect)
                continue
            cosi = np.clip(cos_v, 0.15, 1.0)
            alpha = mesh_coverage(prim, u, v, t * F32(1.0 / self.model.fx) / cosi).astype(np.float32)[:, None]
            tgt.img[flat] = tgt.img[flat] * (F32(1.0) - alpha) + colour * alpha
            if front and zmask is not None:
                nearer = t < zmask[flat]
                sel = flat[nearer]
                zmask[sel] = t[nearer]
                tgt.ids[sel] = prim.obj
                if sel.size:
                    self._grow_box(tgt, prim.obj, rect)

    @staticmethod
    def _grow_box(tgt: _Target, obj: int, rect: tuple[int, int, int, int]) -> None:
        b = tgt.boxes.get(obj)
        tgt.boxes[obj] = (
            rect if b is None else (min(b[0], rect[0]), min(b[1], rect[1]), max(b[2], rect[2]), max(b[3], rect[3]))
        )

    def _shade(
        self, prim: Primitive, p_l: np.ndarray, d_l: np.ndarray, t: np.ndarray, cone: np.ndarray, tgt: _Target
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Seen colour (N, 3) through the water, surface coordinates and |cos| to the ray of local hits ``p_l``."""
        n_l = outward_normal(prim, p_l)
        ndotd = (n_l * d_l).sum(axis=0)
        flip = ndotd > 0  # the back of the surface faces us (meshes, the inside of a solid)
        if flip.any():
            n_l[:, flip] *= -1
        cos_v = np.abs(ndotd)
        R = prim.R.astype(np.float32)
        up = np.clip(-(R[2, 0] * n_l[0] + R[2, 1] * n_l[1] + R[2, 2] * n_l[2]), 0.0, 1.0)
        pw = rotate(R, p_l)
        pw += prim.t.astype(np.float32)[:, None]
        u, v = surface_uv(prim, p_l, n_l)
        mat = prim.material
        alb = sample_texture(mat.texture, mat.texel_m, u, v)
        irr = self._irradiance(up, pw[0], pw[1], pw[2], cos_v, t, cone, tgt.t_s, tgt.amb_gain)
        lit = alb * irr[:, None]
        if mat.name in _SHINY:
            # a little specular sheen from the lamps
            spec = cos_v**24 * F32(self.lighting.vehicle_lights) * cone / (F32(0.35) + t * t)
            lit += (F32(0.5) * spec)[:, None]
        tr = self._transmittance(t)
        return lit * tr + tgt.veil[None, :] * (F32(1.0) - tr), u, v, cos_v

    def _forward_scatter(self, img: np.ndarray, depth: np.ndarray) -> None:
        """Blur the light from far surfaces (in place): a share 1 - exp(-k r) of it arrives scattered
        through small angles (the forward-scatter term of Jaffe-McGlamery image formation, as a blurred copy)."""
        k = self.water.forward_scatter_per_m * self.water.turbidity
        if k <= 0:
            return
        h, w = self.model.height, self.model.width
        small = cv2.resize(img, (w // 2, h // 2), interpolation=cv2.INTER_AREA)
        small = cv2.GaussianBlur(small, (0, 0), self.water.forward_scatter_sigma_px / 2)
        blurred = cv2.resize(small, (w, h), interpolation=cv2.INTER_LINEAR)
        share = np.minimum(depth, F32(50.0))
        share *= F32(-k)
        share = cv2.exp(share)
        share = F32(1.0) - share
        cv2.subtract(blurred, img, dst=blurred)
        img += blurred * share[..., None]

    def _sensor(self, img: np.ndarray, frame_index: int) -> np.ndarray:
        """Exposure, vignetting, blur, noise, gamma: linear RGB (H, W, 3) -> 8-bit BGR (H, W, 3)."""
        spec = self.spec
        h, w = self.model.height, self.model.width
        x = img * self.gain
        if spec.blur_sigma_px > 0:
            x = cv2.GaussianBlur(x, (0, 0), spec.blur_sigma_px)
        if spec.noise_sigma > 0:
            rng = np.random.default_rng([self.seed, 4099, frame_index])
            nb = self.noise
            oy = int(rng.integers(0, nb.shape[0] - h + 1))
            ox = int(rng.integers(0, nb.shape[1] - w + 1))
            s = np.maximum(x, F32(0.0))
            s += F32(0.05)
            s = cv2.sqrt(s)
            s *= nb[oy : oy + h, ox : ox + w]
            s *= F32(spec.noise_sigma)
            x += s
        np.clip(x, 0.0, 1.0, out=x)
        y = cv2.pow(x, 1 / 2.2)
        u8 = cv2.convertScaleAbs(y, alpha=255.0)
        return cv2.cvtColor(u8, cv2.COLOR_RGB2BGR)


_CUBE = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], dtype=np.float64)
_EDGES = np.array([(a, b) for a in range(8) for b in range(a + 1, 8) if bin(a ^ b).count("1") == 1])  # (12, 2)


def clip_near(corners: np.ndarray, near: float) -> np.ndarray:
    """Vertices of boxes (K, 8, 3 camera-frame corners) clipped to ``z >= near``: (K, 20, 3).

    The first 8 are the corners (NaN when behind the near plane), the other 12 the points where
    the box edges cross the plane (NaN where an edge does not cross it). Their projections bound
    the image of the visible part of each box.
    """
    z = corners[..., 2]
    a = corners[:, _EDGES[:, 0]]
    b = corners[:, _EDGES[:, 1]]
    za, zb = a[..., 2], b[..., 2]
    crosses = (za - near) * (zb - near) < 0
    with np.errstate(invalid="ignore", divide="ignore"):
        f = (near - za) / (zb - za)
    cut = a + (b - a) * f[..., None]
    cut[~crosses] = np.nan
    kept = corners.copy()
    kept[z < near] = np.nan
    return np.concatenate([kept, cut], axis=1)


_SHINY = frozenset({"aluminium", "steel", "yellow_paint", "orange_paint", "pvc_white", "pvc_grey"})


def surface_atlas(floor: np.ndarray, wall: np.ndarray) -> tuple[np.ndarray | None, int]:
    """The floor and wall textures stacked, each followed by a copy of its first row, so one remap
    with wrapped coordinates (floor rows [0, n), wall rows [n + 1, 2n + 1)) samples both seamlessly.
    (None, 0) when they are not both n x n."""
    n = floor.shape[0]
    if floor.shape[:2] != (n, n) or wall.shape[:2] != (n, n) or floor.shape[2:] != wall.shape[2:]:
        return None, 0
    return np.ascontiguousarray(np.concatenate([floor, floor[:1], wall, wall[:1]], axis=0)), n


def fill_holes(ids: np.ndarray, boxes: dict[int, tuple[int, int, int, int]] | None = None) -> np.ndarray:
    """Fill background pixels enclosed by one object (a tire's hole, gaps between ladder rungs).

    ``boxes`` (object -> x0, y0, x1, y1) bounds each object's pixels; without it every object
    index present in ``ids`` is searched over the whole image.
    """
    out = ids.copy()
    if boxes is None:
        h, w = ids.shape
        boxes = {int(k): (0, 0, w, h) for k in np.unique(ids) if k >= 0}
    for k, (bx0, by0, bx1, by1) in boxes.items():
        m = ids[by0:by1, bx0:bx1] == k
        rows = np.flatnonzero(m.any(axis=1))
        if rows.size == 0:
            continue
        cols = np.flatnonzero(m.any(axis=0))
        y0, y1, x0, x1 = rows[0], rows[-1] + 1, cols[0], cols[-1] + 1
        sub = m[y0:y1, x0:x1].astype(np.uint8)
        flood = np.pad(sub, 1)
        cv2.floodFill(flood, None, (0, 0), 1)
        holes = flood[1:-1, 1:-1] == 0
        region = out[by0 + y0 : by0 + y1, bx0 + x0 : bx0 + x1]
        region[holes & (region < 0)] = k
    return out


def encode_jpeg(bgr: np.ndarray, quality: int) -> bytes:
    ok, buf = cv2.imencode(".jpg", bgr, [int(cv2.IMWRITE_JPEG_QUALITY), int(quality)])
    if not ok:  # pragma: no cover
        raise RuntimeError("JPEG encoding failed")
    return buf.tobytes()
