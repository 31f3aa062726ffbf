"""The camera driver against a video file written here and an MJPEG HTTP stream served here."""

from __future__ import annotations

import threading
import time
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path

import cv2
import numpy as np
import pytest

from drivers.camera import driver as camera_driver
from drivers.camera.driver import CameraDriver
from onboard.bus import types as msgs
from onboard.clock import WallClock
from onboard.config import CameraConfig, OasisConfig, from_dict


def wait_until(cond, timeout_s: float = 10.0) -> bool:
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        if cond():
            return True
        time.sleep(0.01)
    return cond()


def frame_with_index(i: int, w: int = 320, h: int = 240) -> np.ndarray:
    """A frame whose top-left block brightness encodes i (survives JPEG) and a red square."""
    f = np.zeros((h, w, 3), np.uint8)
    f[:40, :40] = (i * 5) % 250
    f[100:140, 150:200] = (0, 0, 255)
    return f


def block_value(jpeg: np.ndarray) -> float:
    img = cv2.imdecode(np.asarray(jpeg), cv2.IMREAD_COLOR)
    return float(img[5:35, 5:35].mean())


@pytest.fixture
def video_file(tmp_path) -> Path:
    path = tmp_path / "dive.avi"
    w = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 30.0, (320, 240))
    assert w.isOpened()
    for i in range(45):  # 1.5 s at 30 fps
        w.write(frame_with_index(i))
    w.release()
    return path


class Collector:
    def __init__(self, delay_s: float = 0.0) -> None:
        self.items: dict[str, list] = {}
        self.delay_s = delay_s
        self.lock = threading.Lock()

    def __call__(self, name: str, msg: object) -> None:
        if self.delay_s and name == "camera/image":
            time.sleep(self.delay_s)
        with self.lock:
            self.items.setdefault(name, []).append((msg, time.monotonic()))

    def get(self, name: str) -> list:
        with self.lock:
            return [m for m, _ in self.items.get(name, [])]


def test_video_file_is_decimated_resized_and_looped(video_file) -> None:
    cfg = CameraConfig(source=str(video_file), rate_hz=10.0, width=640, height=480)
    out = Collector()
    cam = CameraDriver(OasisConfig(camera=cfg), out, WallClock()).start()
    try:
        assert wait_until(lambda: cam.counters.disconnects >= 1 and len(out.get("camera/image")) >= 18, 15.0)
    finally:
        cam.stop()
    k = cam.counters
    images = out.get("camera/image")
    # 1.5 s of 30 fps video played in real time, decimated to 10 Hz: every third frame
    first_pass = k.decimated + k.queued
    assert k.captured >= 45 and k.disconnects >= 1  # end of file -> reopened: the file loops
    assert k.queued / first_pass == pytest.approx(1 / 3, abs=0.06)
    assert k.resized == k.published and k.dropped == 0
    stamps = np.array([msgs.stamp_ns(m) for m in images])
    assert np.all(np.diff(stamps) > 0)
    dt = np.diff(stamps[:14]) * 1e-9
    assert np.median(dt) == pytest.approx(0.1, abs=0.02)
    img = cv2.imdecode(np.asarray(images[0].data), cv2.IMREAD_COLOR)
    assert img.shape == (480, 640, 3)
    assert img[240, 350, 2] > 150 and img[240, 350, 1] < 80  # the red square, scaled x2
    values = [block_value(m.data) for m in images[:12]]
    idx = np.round(np.array(values) / 5).astype(int)
    steps = np.diff(idx)
    steps = steps[steps > 0]  # (a negative step is the loop back to frame 0)
    # every third frame on average (single steps vary when a loaded machine delays a read)
    assert np.mean(steps) == pytest.approx(3.0, abs=0.5) and steps.max() <= 6
    infos = out.get("camera/info")
    assert infos and infos[0].k[0] == pytest.approx(cfg.fx) and infos[0].distortion_model == "plumb_bob"


def test_slow_publisher_drops_oldest_frames_counted(video_file) -> None:
    cfg = CameraConfig(source=str(video_file), rate_hz=30.0, queue_size=2, width=320, height=240)
    out = Collector(delay_s=0.15)
    cam = CameraDriver(OasisConfig(camera=cfg), out, WallClock()).start()
    try:
        assert wait_until(lambda: cam.counters.dropped >= 5, 15.0)
    finally:
        cam.stop()
    k = cam.counters
    assert cam._queue.qsize() <= 2  # bounded
    # every queued frame was published, dropped, is still queued, or was in the publisher at stop
    assert k.queued - (k.published + k.dropped + cam._queue.qsize()) in (0, 1)
    assert k.encode_failures == 0


class MjpegServer:
    """multipart/x-mixed-replace MJPEG over HTTP, as IP cameras and mjpg-streamer serve it."""

    def __init__(self, port: int = 0, fps: float = 25.0) -> None:
        self.frames_sent = 0
        outer = self

        class Handler(BaseHTTPRequestHandler):
            def do_GET(self) -> None:  # noqa: N802
                self.send_response(200)
                self.send_header("Content-Type", "multipart/x-mixed-replace; boundary=frame")
                self.end_headers()
                i = 0
                try:
                    while not outer.stopped.is_set():
                        ok, jpg = cv2.imencode(".jpg", frame_with_index(i, 640, 480))
                        b = jpg.tobytes()
                        self.wfile.write(
                            b"--frame\r\nContent-Type: image/jpeg\r\nContent-Length: %d\r\n\r\n" % len(b) + b + b"\r\n"
                        )
                        outer.frames_sent += 1
                        i += 1
                        time.sleep(1.0 / fps)
                except (BrokenPipeError, ConnectionResetError):
                    pass

            def log_message(self, *args: object) -> None:
                pass

        self.stopped = threading.Event()
        ThreadingHTTPServer.allow_reuse_address = True
        self.server = ThreadingHTTPServer(("127.0.0.1", port), Handler)
        self.server.daemon_threads = True
        self.port = self.server.server_address[1]
        self.thread = threading.Thread(target=self.server.serve_forever, daemon=True)
        self.thread.start()

    @property
    def url(self) -> str:
        return f"http://127.0.0.1:{self.port}/stream.mjpg"

    def close(self) -> None:
        self.stopped.set()
        self.server.shutdown()
        self.server.server_close()


def test_mjpeg_http_stream_and_reconnect_after_it_vanishes() -> None:
    server = MjpegServer()
    cfg = CameraConfig(source=server.url, rate_hz=10.0, timeout_s=1.0, reconnect_max_s=0.5)
    out = Collector()
    cam = CameraDriver(OasisConfig(camera=cfg), out, WallClock()).start()
    try:
        assert wait_until(lambda: len(out.get("camera/image")) >= 5, 15.0)
        n_before = len(out.get("camera/image"))
        port = server.port
        server.close()  # the camera vanishes
        assert wait_until(lambda: cam.counters.disconnects >= 1, 15.0)
        health = cam.health_message(0)
        assert health.state != 0 or cam.counters.connect_failures == 0
        server = MjpegServer(port=port)  # and comes back on the same address
        assert wait_until(lambda: len(out.get("camera/image")) >= n_before + 5, 20.0)
    finally:
        cam.stop()
        server.close()
    assert cam.counters.connects >= 2
    live = out.get("camera/image")
    rate = (len(live) - 1) / ((msgs.stamp_ns(live[-1]) - msgs.stamp_ns(live[0])) * 1e-9)
    assert rate <= 11.0  # decimated from 25 fps; gaps while reconnecting only lower it


def test_oasis_driver_camera_publishes_over_zenoh(zenoh_pair, video_file) -> None:
    a, b = zenoh_pair
    cfg = from_dict({"camera": {"source": str(video_file), "rate_hz": 5.0}})
    got: dict[str, list] = {}
    for name in ("camera/image", "camera/info"):
        b.subscribe(name, lambda m, name=name: got.setdefault(name, []).append(m))
    b.subscribe("health/{component}", lambda m: got.setdefault("health", []).append(m), component="driver_camera")
    time.sleep(0.5)
    stop = threading.Event()
    th = threading.Thread(target=camera_driver.run_driver, args=(cfg, a, stop, None), daemon=True)
    th.start()
    try:
        assert wait_until(
            lambda: len(got.get("camera/image", [])) >= 5 and got.get("camera/info") and got.get("health"), 15.0
        )
    finally:
        stop.set()
        th.join(10.0)
    assert not th.is_alive()
    img = got["camera/image"][-1]
    assert img.format == "jpeg" and cv2.imdecode(np.asarray(img.data), cv2.IMREAD_COLOR).shape == (480, 640, 3)
    assert got["health"][-1].component == "driver_camera"


def test_unopenable_source_retries_without_crashing(tmp_path) -> None:
    cfg = CameraConfig(source=str(tmp_path / "not_there.mp4"), reconnect_max_s=0.5)
    cam = CameraDriver(OasisConfig(camera=cfg), Collector(), WallClock()).start()
    try:
        assert wait_until(lambda: cam.counters.connect_failures >= 2, 10.0)
    finally:
        cam.stop()
    assert cam.health_message(0).state == 1  # degraded
