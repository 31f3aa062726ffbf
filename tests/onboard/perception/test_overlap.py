"""The overlapped discovery (backbone of frame k+1 during the cut of frame k) gives exactly the serial results."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from onboard.config import OasisConfig
from onboard.perception.backbone import DinoBackbone
from onboard.perception.discovery import ObjectDiscoverer
from onboard.perception.overlap import discover_overlapped


@pytest.fixture(scope="module")
def small_discoverer(model_file):
    """The default int8 model at a small input (fast), one onnxruntime thread. Mask refinement off: GrabCut
    seeds its colour models from OpenCV's global random generator, so a refined mask depends on the calls
    before it, in either mode."""
    cfg = OasisConfig().perception
    cfg.refine_masks = False
    return ObjectDiscoverer(cfg, backbone=DinoBackbone(model_file("tokens_int8"), input_size=(224, 168), threads=1))


def test_overlapped_matches_serial_in_order(small_discoverer, synthetic_views):
    images = [f.image for f in synthetic_views[:4]]
    serial = [small_discoverer.discover(im) for im in images]
    overlapped = list(discover_overlapped(small_discoverer, images))
    assert [im is src for (im, _), src in zip(overlapped, images)] == [True] * len(images)
    assert any(serial), "the synthetic views hold objects: a run that finds none proves nothing"
    for objs_serial, (_, objs) in zip(serial, overlapped):
        assert len(objs) == len(objs_serial)
        for a, b in zip(objs_serial, objs):
            assert np.array_equal(a.mask, b.mask)
            np.testing.assert_array_equal(a.embedding, b.embedding)


def test_overlapped_reports_the_workers_forward_time(small_discoverer, synthetic_views):
    for _image, _objs in discover_overlapped(small_discoverer, [f.image for f in synthetic_views[:2]]):
        t = small_discoverer.timing
        assert t.forward_s > 0.0
        assert t.total_s >= t.forward_s + t.ncut_s


def test_overlapped_empty_sequence_yields_nothing(small_discoverer):
    assert list(discover_overlapped(small_discoverer, [])) == []


def test_overlapped_raises_for_the_frame_whose_forward_fails(small_discoverer, synthetic_views):
    bad = np.zeros((0, 0, 3), np.uint8)  # cv2.resize refuses an empty image
    results = discover_overlapped(small_discoverer, [synthetic_views[0].image, bad])
    first_image, _ = next(results)
    assert first_image is synthetic_views[0].image
    with pytest.raises(cv2.error):
        next(results)
