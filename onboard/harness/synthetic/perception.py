"""Synthetic underwater-like frames with ground-truth instance masks (tests and benchmarks).

A textured seafloor (sand noise with ripples, colour attenuated with distance as in water) and a
set of textured objects (each with its own shape and texture: a checkered crate, a striped drum, a
spotted rock, a ring, a cross-shaped frame) drawn at a chosen centre, size and rotation, under a
per-view light gain, blue-green cast and blur. The same ``object_id`` always has the same shape and
texture, so several views of one object exist for re-identification tests. Everything is seeded and
deterministic.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

CLASSES = ("crate", "drum", "rock", "tyre", "frame")


@dataclass(frozen=True)
class Placement:
    object_id: int  # identity (texture and shape); class = CLASSES[object_id % len(CLASSES)]
    center: tuple[float, float]  # (u, v) px
    size: float  # px, the object's larger extent
    angle_deg: float = 0.0


@dataclass
class SyntheticFrame:
    image: np.ndarray  # BGR uint8 [height, width, 3]
    masks: dict[int, np.ndarray]  # object_id -> bool [height, width] (visible pixels)
    classes: dict[int, str]


def class_of(object_id: int) -> str:
    return CLASSES[object_id % len(CLASSES)]


def floor_texture(width: int, height: int, seed: int) -> np.ndarray:
    """Sandy seafloor: multi-scale noise plus ripples, float32 BGR 0..255."""
    rng = np.random.default_rng(seed)
    base = np.zeros((height, width), np.float32)
    for scale, amp in ((64, 30.0), (16, 18.0), (4, 10.0)):
        small = rng.normal(size=(max(2, height // scale), max(2, width // scale))).astype(np.float32)
        base += amp * cv2.resize(small, (width, height), interpolation=cv2.INTER_CUBIC)
    yy, xx = np.mgrid[0:height, 0:width].astype(np.float32)
    base += 10.0 * np.sin(0.09 * xx + 0.03 * yy + rng.uniform(0, 6.28))
    sand = np.array([120.0, 150.0, 165.0], np.float32)  # BGR
    img = sand[None, None, :] + base[..., None] * np.array([0.8, 1.0, 1.0], np.float32)
    return img


def _object_texture(object_id: int, size: int) -> np.ndarray:
    """The object's own texture (float32 BGR, size x size), fixed per object_id."""
    rng = np.random.default_rng(1000 + object_id)
    kind = class_of(object_id)
    yy, xx = np.mgrid[0:size, 0:size].astype(np.float32) / max(size, 1)
    c1 = rng.uniform(20, 235, 3).astype(np.float32)
    c2 = rng.uniform(20, 235, 3).astype(np.float32)
    if kind == "crate":
        n = int(rng.integers(3, 6))
        pat = ((np.floor(xx * n) + np.floor(yy * n)) % 2)[..., None]
    elif kind == "drum":
        f = rng.uniform(5, 9)
        pat = (0.5 + 0.5 * np.sin(2 * np.pi * f * yy))[..., None]
    elif kind == "rock":
        small = rng.normal(size=(6, 6)).astype(np.float32)
        pat = cv2.resize(small, (size, size), interpolation=cv2.INTER_CUBIC)
        pat = ((pat - pat.min()) / (np.ptp(pat) + 1e-6))[..., None]
    elif kind == "tyre":
        pat = (0.5 + 0.5 * np.sin(2 * np.pi * 10 * np.arctan2(yy - 0.5, xx - 0.5) / (2 * np.pi)))[..., None] * 0.3
    else:
        pat = (((xx * 8).astype(int) % 2) * ((yy * 8).astype(int) % 2)).astype(np.float32)[..., None]
    return c1 * (1 - pat) + c2 * pat


def _object_shape(object_id: int, size: int) -> np.ndarray:
    """The object's silhouette (uint8 0/255, size x size), fixed per object_id."""
    kind = class_of(object_id)
    m = np.zeros((size, size), np.uint8)
    c, r = size // 2, size // 2
    if kind == "crate":
        cv2.rectangle(m, (int(0.05 * size), int(0.2 * size)), (int(0.95 * size), int(0.8 * size)), 255, -1)
    elif kind == "drum":
        cv2.ellipse(m, (c, c), (int(0.47 * size), int(0.3 * size)), 0, 0, 360, 255, -1)
    elif kind == "rock":
        rng = np.random.default_rng(2000 + object_id)
        angles = np.sort(rng.uniform(0, 2 * np.pi, 9))
        radii = rng.uniform(0.32, 0.48, 9) * size
        pts = np.stack([c + radii * np.cos(angles), c + radii * np.sin(angles)], 1).astype(np.int32)
        cv2.fillPoly(m, [pts], 255)
    elif kind == "tyre":
        cv2.circle(m, (c, c), int(0.47 * size), 255, -1)
        cv2.circle(m, (c, c), int(0.2 * size), 0, -1)
    else:
        t = max(2, int(0.2 * size))
        cv2.rectangle(m, (c - t, int(0.03 * size)), (c + t, int(0.97 * size)), 255, -1)
        cv2.rectangle(m, (int(0.03 * size), c - t), (int(0.97 * size), c + t), 255, -1)
    _ = r
    return m


def render(
    placements: list[Placement], *, width: int = 640, height: int = 480, view_seed: int = 0, floor_seed: int = 7
) -> SyntheticFrame:
    """Draw the placements (later ones occlude earlier ones) on the floor and apply the water model."""
    rng = np.random.default_rng(view_seed)
    img = floor_texture(width, height, floor_seed + view_seed)
    masks: dict[int, np.ndarray] = {}
    for p in placements:
        s = max(8, int(round(p.size)))
        tex = _object_texture(p.object_id, s)
        # shading: light from the top-left, so views differ a little
        yy, xx = np.mgrid[0:s, 0:s].astype(np.float32) / s
        tex = tex * (0.85 + 0.3 * (1 - 0.5 * (xx + yy)))[..., None]
        shape = _object_shape(p.object_id, s)
        rot = cv2.getRotationMatrix2D((s / 2, s / 2), p.angle_deg, 1.0)
        rot[0, 2] += p.center[0] - s / 2
        rot[1, 2] += p.center[1] - s / 2
        warped_tex = cv2.warpAffine(tex, rot, (width, height), flags=cv2.INTER_LINEAR)
        warped = cv2.warpAffine(shape, rot, (width, height), flags=cv2.INTER_NEAREST) > 127
        # a soft contact shadow under the object
        shadow = cv2.GaussianBlur(warped.astype(np.float32), (0, 0), max(1.0, s / 12))
        img *= (1 - 0.35 * shadow)[..., None]
        img[warped] = warped_tex[warped]
        for other in masks.values():
            other &= ~warped
        masks[p.object_id] = warped
    # water: per-view light gain, blue-green cast growing towards the top (farther), slight blur
    gain = rng.uniform(0.85, 1.1)
    yy = np.linspace(1.0, 0.0, height, dtype=np.float32)[:, None, None]
    water = np.array([150.0, 130.0, 40.0], np.float32)
    haze = 0.15 + 0.25 * yy
    img = (1 - haze) * img * gain + haze * water
    img += rng.normal(0, 3.0, img.shape).astype(np.float32)
    img = cv2.GaussianBlur(np.clip(img, 0, 255), (0, 0), 0.8)
    return SyntheticFrame(np.clip(img, 0, 255).astype(np.uint8), masks, {i: class_of(i) for i in masks})


def scene_views(
    object_ids: tuple[int, ...],
    n_views: int,
    *,
    width: int = 640,
    height: int = 480,
    size_range: tuple[float, float] = (90.0, 150.0),
    seed: int = 0,
) -> list[SyntheticFrame]:
    """``n_views`` frames of the same objects at different positions, sizes and rotations, kept
    inside the image (no border contact) and apart from each other."""
    rng = np.random.default_rng(seed)
    frames = []
    for v in range(n_views):
        for _attempt in range(200):
            sizes = rng.uniform(*size_range, len(object_ids))
            centers = [
                (rng.uniform(s * 0.6 + 8, width - s * 0.6 - 8), rng.uniform(s * 0.6 + 8, height - s * 0.6 - 8))
                for s in sizes
            ]
            ok = all(
                np.hypot(a[0] - b[0], a[1] - b[1]) > 0.55 * (sa + sb) + 10
                for i, (a, sa) in enumerate(zip(centers, sizes))
                for b, sb in zip(centers[i + 1 :], sizes[i + 1 :])
            )
            if ok:
                break
        placements = [
            Placement(oid, c, s, float(rng.uniform(-30, 30))) for oid, c, s in zip(object_ids, centers, sizes)
        ]
        frames.append(render(placements, width=width, height=height, view_seed=seed * 1000 + v))
    return frames
