"""A multibeam ping drawn as the fan the sonar sees (polar range x bearing -> Cartesian image).

The ping image is range-major (row 0 = nearest range, ``range_resolution_m`` apart; column j at
``bearings_rad[j]``, + starboard). The fan image looks down on the sonar frame: the sonar sits at
the bottom centre, forward (x) is up, starboard (+bearing) is to the right; each output pixel
samples the nearest range row and the bearing column interpolated in the bearing table. The
lookup maps are built once per geometry and reused (``cv2.remap``).
"""

from __future__ import annotations

from functools import lru_cache

import cv2
import numpy as np


def ping_intensity(msg: object) -> np.ndarray:
    """The ping's samples as a (n_ranges, n_beams) uint8 image (16-bit samples scaled down)."""
    n_r, n_b = int(msg.n_ranges), int(msg.n_beams)
    raw = np.asarray(msg.image, dtype=np.uint8)
    if int(msg.bytes_per_sample) == 2:
        img16 = raw[: n_r * n_b * 2].view("<u2").reshape(n_r, n_b)
        top = max(1.0, float(np.percentile(img16, 99.5)))
        return np.clip(img16.astype(np.float32) * (255.0 / top), 0, 255).astype(np.uint8)
    return raw[: n_r * n_b].reshape(n_r, n_b)


@lru_cache(maxsize=8)
def _maps(n_ranges: int, bearings: tuple[float, ...], height: int) -> tuple[np.ndarray, np.ndarray, int]:
    b = np.asarray(bearings, dtype=np.float64)
    half = float(np.max(np.abs(b)))
    width = max(2, int(round(2 * height * np.sin(min(half, np.pi / 2)))) + 1)
    v, u = np.mgrid[0:height, 0:width].astype(np.float64)
    scale = (n_ranges - 1) / (height - 1)  # range rows per pixel
    x = (height - 1 - v) * scale  # forward, in rows
    y = (u - (width - 1) / 2.0) * scale  # starboard, in rows
    r = np.hypot(x, y)
    theta = np.arctan2(y, x)
    order = np.argsort(b)
    col = np.interp(theta, b[order], order.astype(np.float64), left=-1.0, right=-1.0)
    inside = (r <= n_ranges - 1) & (theta >= b.min()) & (theta <= b.max())
    map_x = np.where(inside, col, -1.0).astype(np.float32)
    map_y = np.where(inside, r, -1.0).astype(np.float32)
    return map_x, map_y, width


def fan_image(msg: object, height: int = 400, colormap: int = cv2.COLORMAP_INFERNO) -> np.ndarray:
    """BGR fan image of one SonarPing, ``height`` pixels from the sonar to the maximum range."""
    intensity = ping_intensity(msg)
    n_r = intensity.shape[0]
    bearings = tuple(float(x) for x in np.asarray(msg.bearings_rad, dtype=np.float64))
    if len(bearings) != intensity.shape[1] or n_r < 2:
        raise ValueError(f"ping has {intensity.shape[1]} beams but {len(bearings)} bearings, {n_r} ranges")
    map_x, map_y, _w = _maps(n_r, bearings, int(height))
    fan = cv2.remap(
        intensity, map_x, map_y, interpolation=cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=0
    )
    color = cv2.applyColorMap(fan, colormap)
    outside = map_x < 0
    color[outside] = (24, 24, 24)
    _rings(
        color, float(msg.range_m) if float(msg.range_m) > 0 else n_r * float(msg.range_resolution_m), height, ~outside
    )
    return color


def _rings(img: np.ndarray, range_m: float, height: int, inside: np.ndarray) -> None:
    """Range arcs inside the fan every 1/2/5/10 m (whatever gives 3-6 arcs), labelled."""
    if range_m <= 0:
        return
    step = next((s for s in (1, 2, 5, 10, 20, 50) if range_m / s <= 6), 100)
    cx, cy = (img.shape[1] - 1) / 2.0, height - 1
    rings = np.zeros(img.shape[:2], np.uint8)
    for k in range(1, int(range_m / step) + 1):
        rad = int(round(k * step / range_m * (height - 1)))
        cv2.circle(rings, (int(cx), int(cy)), rad, 255, 1, cv2.LINE_AA)
    on = (rings > 0) & inside
    img[on] = (0.5 * img[on] + 0.5 * np.array([160, 160, 160])).astype(np.uint8)
    for k in range(1, int(range_m / step) + 1):
        rad = int(round(k * step / range_m * (height - 1)))
        cv2.putText(
            img,
            f"{k * step:g} m",
            (int(cx) + 4, int(cy) - rad + 14),
            cv2.FONT_HERSHEY_SIMPLEX,
            0.4,
            (220, 220, 220),
            1,
            cv2.LINE_AA,
        )


def encode_jpeg(img: np.ndarray, quality: int = 85) -> bytes:
    ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, int(quality)])
    if not ok:
        raise ValueError("JPEG encoding failed")
    return buf.tobytes()
