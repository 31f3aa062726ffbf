"""Discovered object masks drawn over the camera image.

``perception/objects`` carries, per object, a run-length mask (``onboard.bus.masks``, possibly on a
downsampled grid ``mask_width x mask_height``), its centroid and box in pixels of the image as
captured, and a score. Two renderings:

- :func:`draw_overlay`: the camera frame with each mask tinted, outlined and labelled (a JPEG
  any viewer shows);
- :func:`mask_outlines`: each mask's outer contours in image pixels (for Foxglove
  ImageAnnotations drawn by the app over the original image).
"""

from __future__ import annotations

import cv2
import numpy as np

from onboard.bus.masks import MaskError, rle_decode

# distinct colours (BGR), by object index
PALETTE_BGR = [
    (75, 25, 230),
    (75, 180, 60),
    (25, 225, 255),
    (200, 130, 0),
    (48, 130, 245),
    (180, 30, 145),
    (240, 240, 70),
    (230, 50, 240),
    (60, 245, 210),
    (190, 190, 250),
    (128, 128, 0),
    (255, 190, 230),
]


def object_mask(obj: object, image_width: int, image_height: int) -> np.ndarray | None:
    """The object's mask at image resolution (bool), or None when its RLE is malformed."""
    w, h = int(obj.mask_width), int(obj.mask_height)
    if w <= 0 or h <= 0:
        return None
    try:
        m = rle_decode(np.asarray(obj.mask_rle), h, w)
    except MaskError:
        return None
    if (w, h) != (image_width, image_height):
        m = cv2.resize(m.astype(np.uint8), (image_width, image_height), interpolation=cv2.INTER_NEAREST).astype(bool)
    return m


def label(obj: object) -> str:
    name = f" {obj.class_name}" if getattr(obj, "class_name", "") else ""
    return f"#{int(obj.index)}{name} {float(obj.score):.2f}"


def draw_overlay(image_bgr: np.ndarray, objects: list, alpha: float = 0.45) -> tuple[np.ndarray, int]:
    """(image with the masks drawn, number of masks that could not be decoded)."""
    out = image_bgr.copy()
    h, w = out.shape[:2]
    bad = 0
    for obj in objects:
        color = PALETTE_BGR[int(obj.index) % len(PALETTE_BGR)]
        m = object_mask(obj, w, h)
        if m is None:
            bad += 1
            continue
        tint = np.zeros_like(out)
        tint[m] = color
        out[m] = cv2.addWeighted(out, 1.0 - alpha, tint, alpha, 0.0)[m]
        contours, _ = cv2.findContours(m.astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
        cv2.drawContours(out, contours, -1, color, 2, cv2.LINE_AA)
        x, y = int(obj.bbox_x), int(obj.bbox_y)
        cv2.putText(out, label(obj), (max(0, x), max(12, y - 4)), cv2.FONT_HERSHEY_SIMPLEX, 0.5, color, 1, cv2.LINE_AA)
    return out, bad


def mask_outlines(obj: object, image_width: int, image_height: int, max_points: int = 200) -> list[np.ndarray]:
    """Outer contours of the mask as (N, 2) float arrays of image pixels (x right, y down)."""
    m = object_mask(obj, image_width, image_height)
    if m is None:
        return []
    contours, _ = cv2.findContours(m.astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
    out = []
    for c in contours:
        if len(c) < 3:
            continue
        eps = 0.5
        poly = c
        while len(poly) > max_points:
            eps *= 2
            poly = cv2.approxPolyDP(c, eps, True)
        out.append(poly.reshape(-1, 2).astype(np.float64))
    return out
