"""Pixel-level refinement of a patch-resolution mask with a colour graph cut (GrabCut).

A MaskCut component lives on the backbone's patch grid (20 px image patches at 448x336 for a 640x480
frame), so a small object, e.g. a 13 px buoy in a pool, becomes a 20-40 px square whose box barely
overlaps the object's. MaskCut refines its masks with a dense CRF (colour + position pairwise
terms, Wang et al. 2023); OASIS uses the same idea through OpenCV's GrabCut (Rother et al. 2004: a
graph cut between Gaussian-mixture colour models of object and background, with contrast-sensitive
pairwise terms), which the paper's authors also use after their co-segmentation
(../shared/reference/algorithms.md section 1.6). Only a window around the mask is cut:

- window: the mask's bounding box grown by ``context`` patches on each side (clamped to the image),
  scaled down so its longer side is at most ``max_side`` px (bounded cost);
- labels: the mask is "probably object", the rest of the window "probably background", and the
  window's outer ring of one patch "background" (it is outside the patch mask by a patch);
- result: the refined object pixels that are 8-connected to the mask, upsampled back; the coarse
  mask is kept when the cut returns almost nothing (< ``min_keep`` of the coarse area), i.e. the
  colour models could not tell the object from its surroundings.
"""

from __future__ import annotations

import cv2
import numpy as np


def refine_mask(
    image_bgr: np.ndarray,
    mask: np.ndarray,
    patch_px: float,
    *,
    iterations: int = 3,
    context: float = 1.0,
    max_side: int = 160,
    min_keep: float = 0.05,
) -> np.ndarray:
    """The refined bool [h, w] mask of a coarse bool [h, w] mask in a BGR uint8 image.

    patch_px: the size of one backbone patch in image pixels (sets the window margin).
    """
    mask = np.asarray(mask, dtype=bool)
    ys, xs = np.nonzero(mask)
    if ys.size == 0:
        return mask
    h, w = mask.shape
    pad = int(np.ceil(context * patch_px))
    x0, x1 = max(0, int(xs.min()) - pad), min(w, int(xs.max()) + pad + 1)
    y0, y1 = max(0, int(ys.min()) - pad), min(h, int(ys.max()) + pad + 1)
    win = image_bgr[y0:y1, x0:x1]
    coarse = mask[y0:y1, x0:x1]
    wh, ww = coarse.shape
    scale = min(1.0, max_side / max(wh, ww))
    if scale < 1.0:
        size = (max(8, int(round(ww * scale))), max(8, int(round(wh * scale))))
        win = cv2.resize(win, size, interpolation=cv2.INTER_AREA)
        coarse_s = cv2.resize(coarse.astype(np.uint8), size, interpolation=cv2.INTER_NEAREST).astype(bool)
    else:
        coarse_s = coarse
    labels = np.where(coarse_s, cv2.GC_PR_FGD, cv2.GC_PR_BGD).astype(np.uint8)
    ring = max(1, int(round(patch_px * scale * 0.5)))
    outer = np.zeros_like(coarse_s)
    outer[:ring, :] = outer[-ring:, :] = True
    outer[:, :ring] = outer[:, -ring:] = True
    # the window's edge is background only where it is not the image border cutting the object
    edge_bg = outer & ~coarse_s
    labels[edge_bg] = cv2.GC_BGD
    if not (labels == cv2.GC_PR_FGD).any() or not np.isin(labels, (cv2.GC_BGD, cv2.GC_PR_BGD)).any():
        return mask
    bgd, fgd = np.zeros((1, 65), np.float64), np.zeros((1, 65), np.float64)
    try:
        cv2.grabCut(np.ascontiguousarray(win), labels, None, bgd, fgd, int(iterations), cv2.GC_INIT_WITH_MASK)
    except cv2.error:  # degenerate colour models (e.g. a flat window)
        return mask
    fg = ((labels == cv2.GC_FGD) | (labels == cv2.GC_PR_FGD)).astype(np.uint8)
    n, comp = cv2.connectedComponents(fg, connectivity=8)
    if n > 2:  # keep the components that overlap the coarse mask
        keep = np.unique(comp[coarse_s & (fg > 0)])
        fg = np.isin(comp, keep[keep > 0]).astype(np.uint8)
    if scale < 1.0:
        fg = cv2.resize(fg, (ww, wh), interpolation=cv2.INTER_LINEAR)
    refined = fg.astype(bool)
    if refined.sum() < min_keep * coarse.sum():
        return mask
    out = np.zeros_like(mask)
    out[y0:y1, x0:x1] = refined
    return out


def colour_contrast(lab: np.ndarray, mask: np.ndarray, patch_px: float, lightness_weight: float = 0.0) -> float:
    """Colour contrast of a mask against its surroundings: the distance between the mean CIE Lab of
    the mask's pixels and of the ring one patch wide around it, with the lightness difference scaled
    by ``lightness_weight`` (OpenCV 8-bit Lab, a*b* offset by 128; the units are those of CIE a*b*).
    Chroma counts fully: an object differs from the water column in hue (the water absorbs red
    first; props and most objects are not the water's blue-green). Lightness is down-weighted (0 =
    left out): in water it varies with depth, light falloff and caustics over the background itself,
    yet a grey object on a grey floor differs from it only in lightness. ``lab`` is the image in Lab
    (uint8), ``mask`` bool [h, w]."""
    mask = np.asarray(mask, dtype=bool)
    k = max(3, int(np.ceil(patch_px)) | 1)
    ring = cv2.dilate(mask.astype(np.uint8), np.ones((k, k), np.uint8)).astype(bool) & ~mask
    if not mask.any() or not ring.any():
        return 0.0
    weights = np.array([lightness_weight, 1.0, 1.0], np.float32)
    lab_f = lab.astype(np.float32)
    diff = (lab_f[mask].mean(axis=0) - lab_f[ring].mean(axis=0)) * weights
    return float(np.linalg.norm(diff))
