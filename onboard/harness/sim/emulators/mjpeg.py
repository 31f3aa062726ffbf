"""Camera source: rendered frames as MJPEG over HTTP (``multipart/x-mixed-replace``).

``http://HOST:PORT/stream.mjpg`` (also ``/`` and ``/video``) streams JPEG parts, each with
``Content-Type: image/jpeg``, ``Content-Length`` and ``X-Timestamp`` (sim seconds); it opens with
``cv2.VideoCapture(url)`` (FFmpeg backend). ``/snapshot.jpg`` returns the newest frame. Frames are
rendered at the scenario's camera rate (sim time) only while someone is watching.

With ``prerendered`` (:class:`onboard.harness.sim.prerendered.PrerenderedFeed`) nothing is rendered
here: each frame of the dive's recording is served when the simulated clock reaches its time (at the
recording's rate), and ``on_recorded_masks`` gets the ground-truth masks recorded with it.
"""

from __future__ import annotations

import socket
import threading
import time
from http import HTTPStatus
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from typing import Any

from onboard.harness.sim.camera import encode_jpeg
from onboard.harness.sim.core import Simulation
from onboard.harness.sim.emulators.base import Emulator, SimClock
from onboard.harness.sim.prerendered import CAMERA_STREAM, PrerenderedFeed

BOUNDARY = "oasisframe"


class _Server(ThreadingHTTPServer):
    daemon_threads = True
    allow_reuse_address = True
    emulator: MjpegCamera


class _Handler(BaseHTTPRequestHandler):
    server: _Server
    protocol_version = "HTTP/1.0"

    def log_message(self, format: str, *args: Any) -> None:  # noqa: A002 - stdlib signature
        return

    def do_GET(self) -> None:  # noqa: N802 - stdlib name
        emu = self.server.emulator
        path = self.path.split("?", 1)[0]
        if path in ("/", "/stream.mjpg", "/video", "/stream"):
            self._stream(emu)
        elif path in ("/snapshot.jpg", "/frame.jpg"):
            frame = emu.wait_frame(-1, timeout_s=5.0)
            if frame is None:
                self.send_error(HTTPStatus.SERVICE_UNAVAILABLE, "no frame yet")
                return
            jpeg, _seq, _t = frame
            self.send_response(HTTPStatus.OK)
            self.send_header("Content-Type", "image/jpeg")
            self.send_header("Content-Length", str(len(jpeg)))
            self.end_headers()
            self.wfile.write(jpeg)
        else:
            self.send_error(HTTPStatus.NOT_FOUND)

    def _stream(self, emu: MjpegCamera) -> None:
        self.send_response(HTTPStatus.OK)
        self.send_header("Content-Type", f"multipart/x-mixed-replace; boundary={BOUNDARY}")
        self.send_header("Cache-Control", "no-cache")
        self.send_header("Connection", "close")
        self.end_headers()
        emu._viewers_add(1)
        seq = -1
        try:
            while not emu._stop.is_set():
                frame = emu.wait_frame(seq, timeout_s=1.0)
                if frame is None:
                    continue
                jpeg, seq, t_s = frame
                part = (
                    f"--{BOUNDARY}\r\nContent-Type: image/jpeg\r\nContent-Length: {len(jpeg)}\r\n"
                    f"X-Timestamp: {t_s:.3f}\r\n\r\n"
                ).encode()
                self.wfile.write(part + jpeg + b"\r\n")
                self.wfile.flush()
                emu.frames_served += 1
        except (BrokenPipeError, ConnectionResetError, OSError):
            pass
        finally:
            emu._viewers_add(-1)


class MjpegCamera(Emulator):
    name = "camera"

    def __init__(
        self,
        sim: Simulation,
        clock: SimClock,
        *,
        host: str = "127.0.0.1",
        port: int = 8080,
        rate_hz: float | None = None,
        on_frame: Any = None,
        prerendered: PrerenderedFeed | None = None,
        on_recorded_masks: Any = None,
    ) -> None:
        super().__init__()
        self.sim = sim
        self.clock = clock
        self.host = host
        self.requested_port = port
        self.port = port
        self.prerendered = prerendered
        self.rate_hz = rate_hz or (prerendered.camera_rate_hz if prerendered else sim.scenario.camera.rate_hz)
        self.on_frame = on_frame  # callback(t_s, frame) for ground truth publishing
        self.on_recorded_masks = on_recorded_masks  # callback(truth masks message) with pre-rendered frames
        self._cond = threading.Condition()
        self._latest: tuple[bytes, int, float] | None = None
        self._seq = 0
        self._viewers = 0
        self._want_snapshot = 0
        self.frames_rendered = 0
        self.frames_served = 0
        self._server: _Server | None = None

    def _open(self) -> None:
        srv = _Server((self.host, self.requested_port), _Handler)
        srv.emulator = self
        self._server = srv
        self.port = srv.server_address[1]
        self._latest = None
        self._spawn(srv.serve_forever, 0.2, name="http")
        self._spawn(self._replay_loop if self.prerendered is not None else self._render_loop, name="render")

    def _close(self) -> None:
        with self._cond:
            self._cond.notify_all()
        if self._server is not None:
            self._server.shutdown()
            try:
                self._server.socket.shutdown(socket.SHUT_RDWR)
            except OSError:
                pass
            self._server.server_close()

    @property
    def url(self) -> str:
        return f"http://{self.host}:{self.port}/stream.mjpg"

    def _viewers_add(self, n: int) -> None:
        with self._cond:
            self._viewers += n
            self._cond.notify_all()

    def wait_frame(self, after_seq: int, timeout_s: float) -> tuple[bytes, int, float] | None:
        """The newest frame with a sequence number above ``after_seq`` (-1: any), or None on timeout."""
        end = time.monotonic() + timeout_s
        with self._cond:
            if after_seq < 0 and self._latest is None:
                self._want_snapshot += 1
                self._cond.notify_all()
            try:
                while not self._stop.is_set():
                    if self._latest is not None and self._latest[1] > after_seq:
                        return self._latest
                    left = end - time.monotonic()
                    if left <= 0:
                        return None
                    self._cond.wait(left)
            finally:
                if after_seq < 0 and self._want_snapshot > 0:
                    self._want_snapshot -= 1
        return None

    def _render_loop(self) -> None:
        period = 1.0 / self.rate_hz
        t_next = self.clock.now_s()
        while not self._stop.is_set():
            with self._cond:
                if self._viewers == 0 and self._want_snapshot == 0 and self.on_frame is None:
                    self._cond.wait(0.2)
                    t_next = self.clock.now_s()
                    continue
            delay = self.clock.wall_delay(t_next)
            if delay > 0:
                if self._sleep(min(delay, 0.2)):
                    return
                continue
            t = self.clock.now_s()
            t_next = max(t_next + period, t)
            frame = self.sim.render_frame(t, self.frames_rendered)
            jpeg = encode_jpeg(frame.bgr, self.sim.scenario.camera.jpeg_quality)
            self.frames_rendered += 1
            with self._cond:
                self._seq += 1
                self._latest = (jpeg, self._seq, t)
                self._cond.notify_all()
            if self.on_frame is not None:
                self.on_frame(t, frame)

    def _replay_loop(self) -> None:
        """Serve the pre-rendered frames, each when the simulated clock reaches its time."""
        feed = self.prerendered
        assert feed is not None
        while not self._stop.is_set():
            upcoming = feed.next_time(CAMERA_STREAM)
            if upcoming is None:
                if feed.drained(CAMERA_STREAM) and self._sleep(0.2):  # the dive's frames are all served
                    return
                continue
            delay = self.clock.wall_delay(upcoming)
            if delay > 0:
                if self._sleep(min(delay, 0.2)):
                    return
                continue
            item = feed.take(CAMERA_STREAM, self.clock.now_s())
            if item is None:
                continue
            t, image = item
            masks = feed.masks_for(t)
            self.frames_rendered += 1  # frames offered (rendered beforehand)
            with self._cond:
                self._seq += 1
                self._latest = (bytes(image.data), self._seq, t)
                self._cond.notify_all()
            if self.on_recorded_masks is not None and masks is not None:
                self.on_recorded_masks(masks)
