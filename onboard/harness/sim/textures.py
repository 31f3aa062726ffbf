"""Procedural, tileable textures (linear RGB albedo, float32) for the pool and the object classes.

Every texture is a pure function of its name: the same class looks the same in every frame,
every scenario and every run, which is what lets an appearance embedding re-identify it.
"""

from __future__ import annotations

import zlib
from functools import cache

import cv2
import numpy as np


def _rng(name: str) -> np.random.Generator:
    return np.random.default_rng(zlib.crc32(name.encode()))


def tileable_noise(shape: tuple[int, int], corr_px: float, name: str) -> np.ndarray:
    """Periodic smooth noise in [0, 1] with correlation length ``corr_px`` (FFT-filtered white noise)."""
    h, w = shape
    white = _rng(name).standard_normal((h, w))
    fy = np.fft.fftfreq(h)[:, None]
    fx = np.fft.fftfreq(w)[None, :]
    filt = np.exp(-0.5 * (fx * fx + fy * fy) * (2 * np.pi * corr_px) ** 2 / 4.0)
    field = np.real(np.fft.ifft2(np.fft.fft2(white) * filt))
    field -= field.min()
    field /= max(field.max(), 1e-12)
    return field.astype(np.float32)


def _rgb(c: tuple[float, float, float]) -> np.ndarray:
    """sRGB 0..255 colour -> linear 0..1."""
    a = np.asarray(c, dtype=np.float32) / 255.0
    return np.where(a <= 0.04045, a / 12.92, ((a + 0.055) / 1.055) ** 2.4).astype(np.float32)


def _mix(a: np.ndarray, b: np.ndarray, t: np.ndarray) -> np.ndarray:
    return a * (1.0 - t[..., None]) + b * t[..., None]


def _fill(shape: tuple[int, int], colour: tuple[float, float, float]) -> np.ndarray:
    return np.broadcast_to(_rgb(colour), (*shape, 3)).astype(np.float32).copy()


# --- pool surfaces ------------------------------------------------------------------------------


@cache
def pool_tiles(lane_lines: bool) -> tuple[np.ndarray, float]:
    """Pale blue-white pool tiles (0.25 m) with grout and, optionally, a dark lane line; 2.5 m period.

    Near the camera real pool floors look almost white (docs/sim/README.md): the blue-green of a pool
    is the water's, not the tiles'."""
    n = 256  # a power of two keeps the lookups on remap's fast path
    texel = 2.5 / n
    y, x = np.mgrid[0:n, 0:n].astype(np.float32) * texel
    tile = 0.25
    gx = np.abs(((x / tile) % 1.0) - 0.5) * tile
    gy = np.abs(((y / tile) % 1.0) - 0.5) * tile
    grout = ((gx > tile / 2 - 0.006) | (gy > tile / 2 - 0.006)).astype(np.float32)
    tid = (np.floor(x / tile) * 13 + np.floor(y / tile) * 7) % 5
    base = _fill((n, n), (208, 224, 228))
    base *= (0.93 + 0.035 * tid)[..., None]
    base *= (0.92 + 0.16 * tileable_noise((n, n), 6, "tiles-noise"))[..., None]
    img = _mix(base, _rgb((120, 140, 150)), grout * 0.8)
    if lane_lines:
        lane = (np.abs(x - 1.25) < 0.125).astype(np.float32)
        img = _mix(img, _rgb((18, 32, 88)) * (0.9 + 0.2 * tileable_noise((n, n), 5, "lane"))[..., None], lane)
    return img.astype(np.float32), texel


@cache
def concrete(tint: str = "grey") -> tuple[np.ndarray, float]:
    """Weathered concrete with stains and silt (outdoor tank floor and walls); 2.56 m period."""
    texel = 0.01
    n = 256
    fine = tileable_noise((n, n), 1.5, f"concrete-fine-{tint}")
    mid = tileable_noise((n, n), 12, f"concrete-mid-{tint}")
    big = tileable_noise((n, n), 45, f"concrete-big-{tint}")
    base = (128, 126, 112) if tint == "grey" else (120, 132, 100)
    img = _fill((n, n), base)
    img *= (0.75 + 0.25 * fine + 0.3 * (mid - 0.5))[..., None]
    algae = np.clip((big - 0.55) * 3.0, 0.0, 1.0)
    img = _mix(img, _rgb((70, 95, 50)), algae * 0.6)
    stain = np.clip((mid - 0.7) * 4.0, 0, 1)
    img = _mix(img, _rgb((60, 58, 50)), stain * 0.5)
    return img.astype(np.float32), texel


@cache
def sand() -> tuple[np.ndarray, float]:
    texel = 0.01
    n = 256
    y, x = np.mgrid[0:n, 0:n].astype(np.float32)
    ripple = 0.5 + 0.5 * np.sin(2 * np.pi * (x / 32.0 + 0.15 * np.sin(2 * np.pi * y / 128.0)))
    fine = tileable_noise((n, n), 1.0, "sand-fine")
    img = _fill((n, n), (176, 160, 120)) * (0.8 + 0.12 * ripple + 0.12 * fine)[..., None]
    return img.astype(np.float32), texel


@cache
def steel_wall() -> tuple[np.ndarray, float]:
    texel = 0.01
    n = 256
    y, x = np.mgrid[0:n, 0:n].astype(np.float32)
    seam = (np.abs(x - 128) < 2).astype(np.float32)
    rust = np.clip((tileable_noise((n, n), 20, "rust") - 0.6) * 3, 0, 1)
    streak = tileable_noise((n, 4 * n), 3, "streak")[:, ::4]
    img = _fill((n, n), (120, 125, 128)) * (0.85 + 0.2 * streak)[..., None]
    img = _mix(img, _rgb((120, 70, 40)), rust * 0.7)
    img = _mix(img, _rgb((50, 52, 55)), seam)
    return img.astype(np.float32), texel


def floor_texture(kind: str, lane_lines: bool) -> tuple[np.ndarray, float]:
    if kind == "tiles":
        return pool_tiles(lane_lines)
    if kind == "sand":
        return sand()
    return concrete("grey")


def wall_texture(kind: str) -> tuple[np.ndarray, float]:
    if kind == "tiles":
        return pool_tiles(False)
    if kind == "steel":
        return steel_wall()
    return concrete("green")


# --- object materials ---------------------------------------------------------------------------


@cache
def object_texture(name: str) -> tuple[np.ndarray, float]:
    """(texture, metres per texel) of a named object material."""
    n = 256
    y, x = np.mgrid[0:n, 0:n].astype(np.float32)
    fine = tileable_noise((n, n), 1.2, name + "-fine")
    mid = tileable_noise((n, n), 10, name + "-mid")
    if name == "rubber":
        # tread: grooves across the tread every 2.5 cm plus a zig-zag rib; u runs around the tire
        img = _fill((n, n), (34, 34, 36)) * (0.8 + 0.3 * fine)[..., None]
        groove = (np.abs(((x + 6 * np.abs(((y / 16) % 2) - 1)) % 10) - 5) < 1.4).astype(np.float32)
        img = _mix(img, _rgb((12, 12, 13)), groove * 0.9)
        return img.astype(np.float32), 0.0025
    if name == "wire_dark":
        img = _fill((n, n), (28, 52, 34)) * (0.7 + 0.5 * fine)[..., None]
        return img.astype(np.float32), 0.004
    if name == "wire_yellow":
        img = _fill((n, n), (230, 190, 40)) * (0.75 + 0.35 * fine)[..., None]
        return img.astype(np.float32), 0.004
    if name == "ring_black":
        return (_fill((n, n), (22, 22, 22)) * (0.8 + 0.3 * fine)[..., None]).astype(np.float32), 0.004
    if name in ("seaweed_green", "seaweed_blue"):
        base = (60, 150, 50) if name == "seaweed_green" else (40, 90, 200)
        dark = (20, 70, 20) if name == "seaweed_green" else (15, 30, 110)
        vein = 0.5 + 0.5 * np.sin(2 * np.pi * x / 21.0 + 2.0 * mid)
        img = _mix(_fill((n, n), base), _rgb(dark), vein * 0.7)
        img *= (0.8 + 0.35 * fine)[..., None]
        spots = np.clip((mid - 0.62) * 5, 0, 1)
        img = _mix(img, _rgb((150, 200, 80) if name == "seaweed_green" else (110, 170, 240)), spots * 0.5)
        return img.astype(np.float32), 0.004
    if name == "yellow_paint":
        # towfish A: yellow, with a black band every 0.64 m along the body (v = along axis)
        img = _fill((n, n), (236, 196, 30)) * (0.9 + 0.15 * fine)[..., None]
        band = (np.abs(y - 128) < 14).astype(np.float32)
        img = _mix(img, _rgb((25, 25, 25)), band)
        label = ((np.abs(y - 60) < 8) & (np.abs(x - 128) < 40)).astype(np.float32)
        img = _mix(img, _rgb((240, 240, 235)), label)
        return img.astype(np.float32), 0.0025
    if name == "orange_paint":
        img = _fill((n, n), (225, 80, 25)) * (0.88 + 0.18 * fine)[..., None]
        stripe = (np.abs(x - 64) < 10).astype(np.float32)
        img = _mix(img, _rgb((245, 245, 240)), stripe)
        return img.astype(np.float32), 0.0025
    if name == "pvc_white":
        img = _fill((n, n), (222, 226, 224)) * (0.94 + 0.08 * fine)[..., None]
        line = (np.abs(x - 100) < 1.5).astype(np.float32)
        img = _mix(img, _rgb((90, 110, 160)), line * 0.6)
        return img.astype(np.float32), 0.004
    if name == "pvc_grey":
        img = _fill((n, n), (150, 155, 158)) * (0.9 + 0.12 * fine)[..., None]
        return img.astype(np.float32), 0.004
    if name == "concrete_block":
        img = _fill((n, n), (118, 116, 108)) * (0.7 + 0.35 * fine + 0.2 * (mid - 0.5))[..., None]
        return img.astype(np.float32), 0.003
    if name == "aluminium":
        brushed = tileable_noise((n, 8 * n), 1.0, name + "-brush")[:, ::8]
        img = _fill((n, n), (196, 200, 206)) * (0.85 + 0.2 * brushed)[..., None]
        slot = (np.abs((x % 16) - 8) < 1.2).astype(np.float32)
        img = _mix(img, _rgb((90, 92, 96)), slot * 0.8)
        return img.astype(np.float32), 0.0015
    if name == "steel":
        img = _fill((n, n), (165, 168, 172)) * (0.8 + 0.3 * fine)[..., None]
        return img.astype(np.float32), 0.003
    if name == "net_black":
        return (_fill((n, n), (30, 30, 34)) * (0.8 + 0.3 * fine)[..., None]).astype(np.float32), 0.004
    if name == "net_blue":
        return (_fill((n, n), (40, 80, 180)) * (0.8 + 0.3 * fine)[..., None]).astype(np.float32), 0.004
    if name == "frame_grey":
        return (_fill((n, n), (70, 74, 78)) * (0.8 + 0.3 * fine)[..., None]).astype(np.float32), 0.004
    if name == "handle_black":
        return (_fill((n, n), (20, 20, 20)) * (0.85 + 0.2 * fine)[..., None]).astype(np.float32), 0.004
    if name == "net_green":
        return (_fill((n, n), (40, 110, 60)) * (0.8 + 0.3 * fine)[..., None]).astype(np.float32), 0.004
    if name == "step_white":
        # white moulded plastic with grey anti-slip ribs every 3 cm
        img = _fill((n, n), (232, 234, 230)) * (0.92 + 0.1 * fine)[..., None]
        rib = (np.abs((x % 12) - 6) < 1.5).astype(np.float32)
        img = _mix(img, _rgb((150, 156, 160)), rib * 0.7)
        return img.astype(np.float32), 0.0025
    if name == "hdpe_blue":
        # recycling blue with a white arrow-triangle emblem and moulded horizontal ribs
        img = _fill((n, n), (20, 70, 170)) * (0.88 + 0.16 * fine)[..., None]
        rib = (np.abs((y % 32) - 16) < 2).astype(np.float32)
        img = _mix(img, _rgb((12, 45, 120)), rib * 0.6)
        cx, cy = x - 128, y - 128
        emblem = (
            (np.abs(cx) < 40 - 0.6 * np.abs(cy + 20)) & (np.abs(cy) < 34) & ~(np.abs(cx) < 22 - 0.6 * np.abs(cy + 20))
        ).astype(np.float32)
        img = _mix(img, _rgb((235, 238, 240)), emblem)
        return img.astype(np.float32), 0.002
    if name == "bin_grey":
        # dark grey moulded can with vertical ribs
        img = _fill((n, n), (88, 92, 96)) * (0.85 + 0.2 * fine + 0.1 * (mid - 0.5))[..., None]
        rib = (np.abs((x % 20) - 10) < 2.5).astype(np.float32)
        img = _mix(img, _rgb((55, 58, 62)), rib * 0.7)
        return img.astype(np.float32), 0.003
    if name == "bin_inside":
        return (_fill((n, n), (14, 16, 18)) * (0.8 + 0.3 * fine)[..., None]).astype(np.float32), 0.004
    if name == "paddle_red":
        img = _fill((n, n), (200, 30, 30)) * (0.88 + 0.18 * fine)[..., None]
        tip = (np.abs(x - 200) < 6).astype(np.float32)
        img = _mix(img, _rgb((30, 30, 30)), tip)
        return img.astype(np.float32), 0.002
    if name == "sub_grey":
        # hull grey with panel seams and a white hull number
        img = _fill((n, n), (105, 110, 118)) * (0.88 + 0.15 * fine)[..., None]
        seam = ((np.abs((y % 64) - 32) < 1) | (np.abs((x % 128) - 64) < 1)).astype(np.float32)
        img = _mix(img, _rgb((50, 52, 58)), seam * 0.8)
        number = ((np.abs(y - 96) < 10) & (np.abs(x - 40) < 18) & ((x.astype(int) // 6) % 2 == 0)).astype(np.float32)
        img = _mix(img, _rgb((238, 238, 235)), number)
        return img.astype(np.float32), 0.003
    if name == "sub_black":
        return (_fill((n, n), (28, 30, 34)) * (0.85 + 0.25 * fine)[..., None]).astype(np.float32), 0.003
    if name == "algae_wall":
        # filamentous green-brown growth: blotchy, darker in the middle of a patch
        img = _mix(_fill((n, n), (58, 88, 38)), _rgb((70, 62, 30)), mid)
        img *= (0.65 + 0.45 * fine)[..., None]
        return img.astype(np.float32), 0.004
    raise KeyError(f"unknown material {name!r}")


# --- light --------------------------------------------------------------------------------------


@cache
def caustic_texture(n: int = 256) -> np.ndarray:
    """Tileable caustic network in ~[0, 3] (mean 1): focusing of light through a wavy surface.

    The surface height is periodic smooth noise; light through it converges where the surface
    curves, so the intensity is ``1 / |det(I + k H)|`` of the displacement map, clipped.
    """
    h = tileable_noise((n, n), n / 10.0, "caustic-height").astype(np.float64)
    h = (h - h.mean()) / h.std()
    k = 0.55 * (n / 10.0) ** 2 / 6.0
    hxx = np.roll(h, -1, 1) - 2 * h + np.roll(h, 1, 1)
    hyy = np.roll(h, -1, 0) - 2 * h + np.roll(h, 1, 0)
    hxy = 0.25 * (
        np.roll(np.roll(h, -1, 0), -1, 1)
        - np.roll(np.roll(h, -1, 0), 1, 1)
        - np.roll(np.roll(h, 1, 0), -1, 1)
        + np.roll(np.roll(h, 1, 0), 1, 1)
    )
    det = (1 + k * hxx) * (1 + k * hyy) - (k * hxy) ** 2
    inten = 1.0 / np.maximum(np.abs(det), 0.18)
    padded = np.pad(inten, 4, mode="wrap")
    inten = cv2.GaussianBlur(padded, (0, 0), 0.8)[4:-4, 4:-4]
    inten /= inten.mean()
    return np.clip(inten, 0.0, 3.0).astype(np.float32)


@cache
def noise_bank(n: int = 1024) -> np.ndarray:
    """(n, n, 3) float32 standard-normal noise, cropped at random offsets for per-frame sensor noise."""
    return _rng("camera-noise-bank").standard_normal((n, n, 3)).astype(np.float32)


def wrap_coordinates(m: np.ndarray, period: float) -> np.ndarray:
    """Reduce texel coordinates into [0, period) in place (float32), so remap's in-range fast path is taken."""
    q = np.multiply(m, np.float32(1.0 / period))
    np.floor(q, out=q)
    q *= np.float32(period)
    m -= q
    return m


def remap_wrapped(tex: np.ndarray, xy: np.ndarray) -> np.ndarray:
    """Bilinear, wrapped lookup of ``tex`` (H, W[, C]) at texel coordinates ``xy`` (..., 2) float32 (modified)."""
    h, w = tex.shape[:2]
    if h == w:
        wrap_coordinates(xy, w)
    else:
        wrap_coordinates(xy[..., 0], w)
        wrap_coordinates(xy[..., 1], h)
    return cv2.remap(tex, xy, None, cv2.INTER_LINEAR, borderMode=cv2.BORDER_WRAP)


def sample_texture(tex: np.ndarray, texel_m: float, u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Bilinear, wrapped lookup of ``tex`` (H, W[, C]) at surface coordinates (metres) -> (N[, C]) float32."""
    n = u.shape[0]
    chans = tex.shape[2:] if tex.ndim == 3 else ()
    if n == 0:
        return np.zeros((0, *chans), dtype=np.float32)
    cols = 1024 if n >= 1024 else n
    rows = -(-n // cols)
    total = rows * cols
    xy = np.zeros((total, 2), dtype=np.float32)
    inv = np.float32(1.0 / texel_m)
    np.multiply(u, inv, out=xy[:n, 0], casting="unsafe")
    np.multiply(v, inv, out=xy[:n, 1], casting="unsafe")
    out = remap_wrapped(tex, xy.reshape(rows, cols, 2))
    return out.reshape(total, *chans)[:n]
