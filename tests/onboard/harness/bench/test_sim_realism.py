"""The realism statistics measure what they claim: blur, noise, vignetting, colour contrast of an object."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from onboard.harness.bench.sim_realism import WORK_H, WORK_W, image_stats, measure_image, object_contrast, to_lab


def _textured(seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    base = rng.uniform(60, 200, (WORK_H // 8, WORK_W // 8, 3)).astype(np.uint8)
    return cv2.resize(base, (WORK_W, WORK_H), interpolation=cv2.INTER_NEAREST)


def test_blur_lowers_sharpness_and_local_contrast():
    img = _textured()
    sharp = image_stats(img)
    soft = image_stats(cv2.GaussianBlur(img, (0, 0), 2.0))
    assert soft["sharpness"] < 0.6 * sharp["sharpness"]
    assert soft["local_contrast"] < sharp["local_contrast"]


def test_noise_estimate_follows_added_noise():
    flat = np.full((WORK_H, WORK_W, 3), 128, np.uint8)
    rng = np.random.default_rng(1)
    low = np.clip(128 + rng.normal(0, 2, flat.shape), 0, 255).astype(np.uint8)
    high = np.clip(128 + rng.normal(0, 6, flat.shape), 0, 255).astype(np.uint8)
    n0, n1, n2 = (image_stats(x)["noise"] for x in (flat, low, high))
    assert n0 < 0.05 and n1 < n2
    assert 2.0 < n2 / n1 < 4.0  # three times the noise reads about three times as much


def test_vignetting_reads_darker_corners():
    img = np.full((WORK_H, WORK_W, 3), 150, np.float32)
    yy, xx = np.mgrid[0:WORK_H, 0:WORK_W]
    r = np.hypot((xx - WORK_W / 2) / (WORK_W / 2), (yy - WORK_H / 2) / (WORK_H / 2)) / np.sqrt(2)
    dark = (img * (1 - 0.4 * r**2)[..., None]).astype(np.uint8)
    assert image_stats(img.astype(np.uint8))["vignetting"] == pytest.approx(1.0, abs=0.01)
    assert image_stats(dark)["vignetting"] < 0.8


def test_object_contrast_sees_hue_not_only_lightness():
    water = np.zeros((WORK_H, WORK_W, 3), np.uint8)
    water[:] = (170, 140, 40)  # BGR: blue-green water
    orange, grey = water.copy(), water.copy()
    box = (140.0, 100.0, 40.0, 40.0)
    orange[100:140, 140:180] = (30, 110, 230)
    lum = int(to_lab(water)[0, 0, 0] * 255 / 100)
    grey[100:140, 140:180] = cv2.cvtColor(np.uint8([[[lum, 128, 128]]]), cv2.COLOR_LAB2BGR)[0, 0]
    mask = np.zeros((WORK_H, WORK_W), bool)
    mask[100:140, 140:180] = True
    o = object_contrast(to_lab(orange), [mask], [box])[0]
    g = object_contrast(to_lab(grey), [mask], [box])[0]
    assert o["obj_dab"] > 40 and g["obj_dab"] > 5  # grey on coloured water still differs in chroma
    assert g["obj_dL"] < 3 and o["obj_dab"] > 2 * g["obj_dab"]
    # boxes only (inner 60 %) agree with the mask on a filled square
    assert object_contrast(to_lab(orange), [None], [box])[0]["obj_dab"] == pytest.approx(o["obj_dab"], rel=0.05)


def test_measure_image_scales_to_the_working_size():
    img = cv2.resize(_textured(2), (640, 480), interpolation=cv2.INTER_NEAREST)
    img[200:280, 280:360] = (30, 110, 230)
    mask = np.zeros((480, 640), bool)
    mask[200:280, 280:360] = True
    g, objs, box_objs = measure_image(img, [mask], [(280.0, 200.0, 80.0, 80.0)])
    assert set(g) >= {"L_mean", "sharpness", "noise", "dark_channel"}
    assert len(objs) == 1 and len(box_objs) == 1 and objs[0]["obj_chroma"] > 40
