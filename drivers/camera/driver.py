"""``oasis driver camera``: frames from OpenCV onto ``camera/image`` and ``camera/info``.

Two threads and a bounded queue:

- capture: opens ``camera.source`` (:mod:`drivers.camera.source`), reads every frame (a live
  stream must be drained or its buffer turns into latency), stamps it with the bus clock at the
  read minus ``camera.latency_s``, decimates to ``camera.rate_hz`` and queues it. A file plays at
  its own frame rate and loops (end of file = the source vanished: it is reopened). No frame
  for ``camera.timeout_s``, a failed read or a failed open -> release and reopen with
  exponential backoff up to ``camera.reconnect_max_s`` (the loop of :mod:`drivers.loop`).
- publish: takes frames off the queue, fits them to ``camera.width`` x ``camera.height`` (the
  size the intrinsics are for), JPEG-encodes at ``camera.jpeg_quality`` and publishes
  ``camera/image`` (stamp = capture time, frame ``camera``); ``camera/info`` goes out at 1 Hz.

The queue holds ``camera.queue_size`` frames; when the publisher falls behind the oldest frame
is dropped and counted (``dropped``). ``health/driver_camera`` reports rates and counts at 1 Hz.
"""

from __future__ import annotations

import argparse
import contextlib
import logging
import os
import queue
import threading
import time
from dataclasses import dataclass, replace
from typing import Any

import cv2
import numpy as np

from drivers.camera.frames import Decimator, camera_info, compressed_image, encode_jpeg, fit_to
from drivers.camera.source import CameraSource, SourceError, open_capture, parse_source, pinned_sdp, write_sdp
from drivers.loop import DriverLoop, LoopCounters, Publish, StreamEnded, bus_publish, health_message, serve
from onboard.clock import Clock
from onboard.config import OasisConfig
from onboard.runtime import HEALTH_DEGRADED, HEALTH_OK, HEALTH_STARTING, HealthTracker

HELP = "camera: OpenCV capture (device, file, SDP/RTP, RTSP, MJPEG HTTP) -> camera/image, camera/info"
COMPONENT = "driver_camera"
log = logging.getLogger("oasis.camera")


@dataclass
class CameraCounters(LoopCounters):
    """Link counts (drivers.loop: a connect is an open of the source, a disconnect a reopen) plus the camera's own."""

    captured: int = 0  # frames read from the source
    decimated: int = 0  # skipped to meet rate_hz
    queued: int = 0
    dropped: int = 0  # queue full: oldest frame discarded
    published: int = 0
    info_published: int = 0
    resized: int = 0
    read_failures: int = 0
    encode_failures: int = 0


class _Capture:
    """An open OpenCV capture as a :class:`drivers.loop.Link`: one frame per read, None after a failed read
    of a live source, :class:`StreamEnded` at the end of a file (which plays at its own frame rate)."""

    def __init__(self, cap: Any, source: CameraSource, stop: threading.Event, counters: CameraCounters) -> None:
        self.cap = cap
        self.name = str(source)
        self.live = source.live
        self._stop = stop
        self._counters = counters
        self.file_fps = 0.0
        if not self.live:
            self.file_fps = float(cap.get(cv2.CAP_PROP_FPS) or 0.0)
            if not 0.1 <= self.file_fps <= 1000.0:
                self.file_fps = 30.0
        self._t_start = time.monotonic()
        self._index = 0

    def read(self) -> np.ndarray | None:
        if self.file_fps:
            # a file plays in real time at its own frame rate
            delay = self._t_start + self._index / self.file_fps - time.monotonic()
            if delay > 0 and self._stop.wait(delay):
                return None
        try:
            ok, frame = self.cap.read()
        except Exception as exc:
            ok, frame = False, None
            self._counters.last_error = f"read: {exc.__class__.__name__}: {exc}"
        if not ok or frame is None or getattr(frame, "size", 0) == 0:
            if not self.live:
                raise StreamEnded(f"end of {self.name}")  # reopen = loop
            self._counters.read_failures += 1
            self._stop.wait(0.01)
            return None
        self._index += 1
        return frame

    def close(self) -> None:
        self.cap.release()


class CameraDriver:
    """Capture (drivers.loop) -> bounded queue -> JPEG publish (see module docstring)."""

    component = COMPONENT

    def __init__(self, config: OasisConfig, publish: Publish, clock: Clock) -> None:
        self.config = c = config.camera
        self.clock = clock
        self.source: CameraSource = parse_source(c.source)
        self.counters = CameraCounters()
        self.health = HealthTracker(COMPONENT, ("camera/source",))
        self.loop = DriverLoop(
            "camera",
            self,
            publish,
            clock,
            reconnect_max_s=c.reconnect_max_s,
            data_timeout_s=c.timeout_s,
            counters=self.counters,
            health=self.health,
            logger=log,
        )
        self._queue: queue.Queue[tuple[int, np.ndarray]] = queue.Queue(maxsize=c.queue_size)
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._streaming = False
        self._decimator = Decimator(c.rate_hz)

    @property
    def target(self) -> str:
        return str(self.source)

    # lifecycle ---------------------------------------------------------------------------------
    def run(self, stop: threading.Event) -> None:
        """Capture on this thread and publish on a second one until ``stop`` is set."""
        publisher = threading.Thread(target=self._publish_loop, args=(stop,), name="oasis-camera-publish", daemon=True)
        publisher.start()
        try:
            self.loop.run(stop)
        finally:
            publisher.join(5.0)

    def start(self) -> CameraDriver:
        """Run on a background thread (tests, benches); :meth:`stop` ends it."""
        self._stop.clear()
        self._thread = threading.Thread(target=self.run, args=(self._stop,), name="oasis-camera-capture", daemon=True)
        self._thread.start()
        return self

    def stop(self, timeout: float = 5.0) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout)
            self._thread = None

    # the Device of drivers.loop ----------------------------------------------------------------
    def connect(self, stop: threading.Event) -> _Capture:
        c = self.config
        opened = pinned_sdp(self.source, c.rtp_sources)  # an SDP accepts only the configured RTP senders
        try:
            cap = open_capture(opened, timeout_s=c.timeout_s, width=c.width, height=c.height)
        finally:
            if opened is not self.source:  # FFmpeg read the filtered SDP copy at open
                with contextlib.suppress(OSError):
                    os.unlink(str(opened.target))
        return _Capture(cap, self.source, stop, self.counters)

    def on_connect(self, link: _Capture) -> None:
        self._decimator = Decimator(self.config.rate_hz)

    def on_disconnect(self) -> None:
        self._streaming = False

    def check(self, now: float) -> str | None:
        return None

    def feed(self, frame: np.ndarray, rx_ns: int) -> list[tuple[str, Any]]:
        """A captured frame: stamped at the read minus ``camera.latency_s``, decimated, queued for publishing."""
        stamp = rx_ns - int(self.config.latency_s * 1e9)
        self._streaming = True
        self.counters.captured += 1
        self.health.arrived("camera/source", time.monotonic())
        if not self._decimator.keep(stamp):
            self.counters.decimated += 1
            self.health.dropped += 1
            return []
        self._enqueue(stamp, frame)
        return []

    def _enqueue(self, stamp: int, frame: np.ndarray) -> None:
        while True:
            try:
                self._queue.put_nowait((stamp, frame))
                self.counters.queued += 1
                return
            except queue.Full:
                try:
                    self._queue.get_nowait()
                    self.counters.dropped += 1
                    self.health.dropped += 1
                except queue.Empty:
                    pass

    # publish thread ----------------------------------------------------------------------------
    def _publish_loop(self, stop: threading.Event) -> None:
        c = self.config
        next_info = time.monotonic()
        while not stop.is_set():
            now = time.monotonic()
            if now >= next_info:
                next_info = now + 1.0
                if self.loop.publish("camera/info", camera_info(c, self.clock.now_ns())):
                    self.counters.info_published += 1
            try:
                stamp, frame = self._queue.get(timeout=0.05)
            except queue.Empty:
                continue
            t0 = time.perf_counter()
            try:
                fitted, resized = fit_to(frame, c.width, c.height)
                jpeg = encode_jpeg(fitted, c.jpeg_quality)
            except Exception as exc:  # a corrupt frame from a broken stream
                self.counters.encode_failures += 1
                self.loop.skip(f"encode: {exc.__class__.__name__}: {exc}")
                continue
            self.counters.resized += int(resized)
            if self.loop.publish("camera/image", compressed_image(jpeg, stamp)):
                self.counters.published += 1
                self.health.latency(time.perf_counter() - t0)

    # health ------------------------------------------------------------------------------------
    def health_status(self) -> tuple[int, str]:
        k = self.counters
        if self._streaming:
            state = HEALTH_OK
        elif k.connects:
            state = HEALTH_DEGRADED
        else:
            state = HEALTH_STARTING if not k.connect_failures else HEALTH_DEGRADED
        return state, (
            f"{'streaming' if self._streaming else 'no frames'} from {self.source}; "
            f"published {k.published}, dropped {k.dropped}, reopens {k.disconnects}"
        )

    def failed_count(self) -> int:
        k = self.counters
        return k.read_failures + k.encode_failures + k.connect_failures

    def health_message(self, now_ns: int) -> Any:
        return health_message(self, now_ns)


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--source", help="override camera.source (device index, file, .sdp, rtsp:// or http:// URL)")
    p.add_argument("--write-sdp", metavar="FILE", help="write the SDP file for RTP/H.264 on UDP 5600 and exit")
    p.add_argument("--status", action="store_true", help="print a status line every second")


def run_driver(config: OasisConfig, bus: Any, stop: threading.Event, args: argparse.Namespace | None = None) -> int:
    if args is not None and getattr(args, "write_sdp", None):
        print(write_sdp(args.write_sdp, sources=list(config.camera.rtp_sources)))
        return 0
    if args is not None and getattr(args, "source", None):
        config = replace(config, camera=replace(config.camera, source=args.source))
    try:
        parse_source(config.camera.source)
    except SourceError as exc:
        print(f"oasis driver camera: {exc}")
        return 2
    cam = CameraDriver(config, bus_publish(bus, ("camera/image", "camera/info")), bus.clock)
    show = bool(getattr(args, "status", False))
    return serve(cam, bus, stop, status_line=(lambda h: f"[camera] {h.status}") if show else None)
