"""Decimation, fitting, JPEG and CameraInfo."""

from __future__ import annotations

import random

import cv2
import numpy as np
import pytest

from drivers.camera.frames import Decimator, camera_info, compressed_image, encode_jpeg, fit_to
from onboard.bus import types as msgs
from onboard.config import CameraConfig

MS = 1_000_000


def test_decimator_30fps_to_10hz_keeps_every_third_frame_despite_jitter() -> None:
    rng = random.Random(2)
    d = Decimator(10.0)
    kept = [i for i in range(300) if d.keep(int(i * 1e9 / 30) + rng.randint(-3, 3) * MS)]
    assert len(kept) == pytest.approx(100, abs=2)
    gaps = np.diff(kept)
    assert set(gaps) <= {2, 3, 4}


def test_decimator_passes_a_slower_source_untouched_and_does_not_burst_after_a_stall() -> None:
    d = Decimator(10.0)
    assert all(d.keep(i * 200 * MS) for i in range(10))  # 5 Hz source, 10 Hz target
    d = Decimator(10.0)
    t = [0, 100, 200, 1500, 1533, 1566, 1600, 1633, 1666, 1700, 1733, 1766, 1800]
    kept = [x for x in t if d.keep(x * MS)]
    assert kept[:4] == [0, 100, 200, 1500]
    assert min(np.diff(kept)) >= 50  # no burst after the stall: at least half a period apart
    assert len(kept) == 7  # 1500..1800 at about 10 Hz


def test_fit_to_resizes_and_converts_gray() -> None:
    gray = np.zeros((240, 320), np.uint8)
    out, resized = fit_to(gray, 640, 480)
    assert resized and out.shape == (480, 640, 3)
    same, resized = fit_to(np.zeros((480, 640, 3), np.uint8), 640, 480)
    assert not resized and same.shape == (480, 640, 3)


def test_jpeg_roundtrip_and_message() -> None:
    img = np.zeros((480, 640, 3), np.uint8)
    img[100:200, 300:400] = (0, 0, 255)
    msg = compressed_image(encode_jpeg(img, 90), 123_456)
    assert msg.format == "jpeg" and msg.header.frame_id == "camera" and msgs.stamp_ns(msg) == 123_456
    back = cv2.imdecode(np.asarray(msg.data), cv2.IMREAD_COLOR)
    assert back.shape == img.shape and back[150, 350, 2] > 200
    raw = msgs.encode(msg)
    assert msgs.decode(raw, "sensor_msgs/msg/CompressedImage").data.size == msg.data.size


def test_camera_info_from_config() -> None:
    cfg = CameraConfig(fx=400.0, fy=410.0, cx=321.0, cy=239.0, distortion=[-0.1, 0.02, 0.001, -0.002, 0.0])
    info = camera_info(cfg, 5)
    assert info.distortion_model == "plumb_bob" and (info.width, info.height) == (640, 480)
    np.testing.assert_allclose(info.k.reshape(3, 3), [[400, 0, 321], [0, 410, 239], [0, 0, 1]])
    np.testing.assert_allclose(info.p.reshape(3, 4)[:, :3], info.k.reshape(3, 3))
    np.testing.assert_allclose(info.d, cfg.distortion)
    msgs.decode(msgs.encode(info), "sensor_msgs/msg/CameraInfo")
