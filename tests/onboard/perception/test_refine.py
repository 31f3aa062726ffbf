"""Pixel-level mask refinement (colour graph cut) and the colour-contrast measure."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from onboard.perception import quality
from onboard.perception.refine import colour_contrast, refine_mask

PATCH_PX = 20.0


def _scene(seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """A 14 px red buoy in noisy blue-green water (BGR), and its true mask."""
    rng = np.random.default_rng(seed)
    img = np.empty((240, 320, 3), np.float32)
    img[:] = (170, 140, 40)  # B, G, R: blue-green water
    img += rng.normal(0, 6, img.shape)
    truth = np.zeros((240, 320), np.uint8)
    cv2.circle(truth, (150, 110), 7, 1, -1)
    img[truth.astype(bool)] = (40, 40, 200)
    return np.clip(img, 0, 255).astype(np.uint8), truth.astype(bool)


def _patch_mask() -> np.ndarray:
    """The 2 x 2 patch square a MaskCut component of that buoy upsamples to."""
    m = np.zeros((240, 320), bool)
    m[100:140, 140:180] = True
    return m


def test_refinement_shrinks_a_patch_square_to_the_object():
    img, truth = _scene()
    coarse = _patch_mask()
    refined = refine_mask(img, coarse, PATCH_PX)
    assert quality.iou(coarse, truth) < 0.15
    assert quality.iou(refined, truth) > 0.7
    assert refined.sum() < coarse.sum()


def test_refinement_keeps_the_coarse_mask_when_colour_cannot_tell_object_from_water():
    img, _ = _scene()
    img[:] = (170, 140, 40)  # flat water: nothing to separate
    coarse = _patch_mask()
    refined = refine_mask(img, coarse, PATCH_PX)
    assert refined.shape == coarse.shape and refined.dtype == bool
    assert quality.iou(refined, coarse) > 0.5 or refined.sum() == coarse.sum()


def test_colour_contrast_is_high_for_a_coloured_object_and_low_for_water():
    img, truth = _scene()
    lab = cv2.cvtColor(img, cv2.COLOR_BGR2LAB)
    water = np.zeros_like(truth)
    water[30:50, 250:270] = True
    assert colour_contrast(lab, truth, PATCH_PX) > 30.0
    assert colour_contrast(lab, water, PATCH_PX) < 3.0
    assert colour_contrast(lab, np.zeros_like(truth), PATCH_PX) == 0.0


def test_colour_contrast_counts_lightness_only_with_its_weight():
    # a grey object on a grey floor (the simulator's look): no chroma difference, 60 levels of lightness
    img = np.full((120, 160, 3), 90, np.uint8)
    obj = np.zeros((120, 160), bool)
    obj[50:70, 70:90] = True
    img[obj] = 150
    lab = cv2.cvtColor(img, cv2.COLOR_BGR2LAB)
    chroma_only = colour_contrast(lab, obj, PATCH_PX)
    weighted = colour_contrast(lab, obj, PATCH_PX, lightness_weight=0.25)
    full = colour_contrast(lab, obj, PATCH_PX, lightness_weight=1.0)
    assert chroma_only < 1.0
    assert full > 40.0
    assert weighted == pytest.approx(0.25 * full, rel=0.05)
