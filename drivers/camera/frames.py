"""Frames -> bus messages: JPEG CompressedImage, CameraInfo from config, and rate decimation."""

from __future__ import annotations

import cv2
import numpy as np

from onboard.bus import types as msgs
from onboard.config import CameraConfig

CAMERA_FRAME = "camera"


class Decimator:
    """Keeps frames so that, on average, ``rate_hz`` of them per second pass.

    A frame at time t passes when ``t >= next_due - period/4`` (jitter tolerance); then
    ``next_due`` advances by one period, but to no less than ``t + 3/4 period`` so that a stall is
    not followed by a burst. With a 30 fps source and 10 Hz this keeps every third frame even
    when capture times jitter, and the long-run rate is the configured one.
    """

    def __init__(self, rate_hz: float) -> None:
        self.period_ns = int(1e9 / rate_hz)
        self._next: int | None = None

    def keep(self, t_ns: int) -> bool:
        if self._next is None:
            self._next = t_ns
        if t_ns < self._next - self.period_ns // 4:
            return False
        self._next = max(self._next + self.period_ns, t_ns + 3 * self.period_ns // 4)
        return True


def fit_to(frame: np.ndarray, width: int, height: int) -> tuple[np.ndarray, bool]:
    """The frame as 8-bit BGR of exactly width x height (the size the intrinsics are for)."""
    if frame.ndim == 2:
        frame = cv2.cvtColor(frame, cv2.COLOR_GRAY2BGR)
    elif frame.shape[2] == 4:
        frame = cv2.cvtColor(frame, cv2.COLOR_BGRA2BGR)
    if frame.dtype != np.uint8:
        frame = cv2.convertScaleAbs(frame, alpha=255.0 / max(1.0, float(np.iinfo(frame.dtype).max)))
    if frame.shape[1] == width and frame.shape[0] == height:
        return frame, False
    return cv2.resize(frame, (width, height), interpolation=cv2.INTER_AREA), True


def encode_jpeg(frame: np.ndarray, quality: int) -> bytes:
    ok, buf = cv2.imencode(".jpg", frame, [cv2.IMWRITE_JPEG_QUALITY, int(quality)])
    if not ok:
        raise ValueError("JPEG encoding failed")
    return buf.tobytes()


def compressed_image(jpeg: bytes, stamp_ns: int) -> object:
    """sensor_msgs/CompressedImage, format "jpeg", frame camera (optical: x right, y down, z forward)."""
    return msgs.CompressedImage(header=msgs.header(stamp_ns, CAMERA_FRAME), format="jpeg", data=msgs.u8(jpeg))


def camera_info(cfg: CameraConfig, stamp_ns: int) -> object:
    """sensor_msgs/CameraInfo from the configured intrinsics: plumb_bob, no rectification (R = I)."""
    k = np.array([cfg.fx, 0.0, cfg.cx, 0.0, cfg.fy, cfg.cy, 0.0, 0.0, 1.0])
    p = np.array([cfg.fx, 0.0, cfg.cx, 0.0, 0.0, cfg.fy, cfg.cy, 0.0, 0.0, 0.0, 1.0, 0.0])
    return msgs.CameraInfo(
        header=msgs.header(stamp_ns, CAMERA_FRAME),
        height=cfg.height,
        width=cfg.width,
        distortion_model="plumb_bob",
        d=msgs.f64(cfg.distortion, 5),
        k=msgs.f64(k, 9),
        r=msgs.f64(np.eye(3).reshape(-1), 9),
        p=msgs.f64(p, 12),
        binning_x=0,
        binning_y=0,
        roi=msgs.RegionOfInterest(x_offset=0, y_offset=0, height=0, width=0, do_rectify=False),
    )
