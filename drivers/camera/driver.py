"""``oasis driver camera``: frames from OpenCV onto ``camera/image`` and ``camera/info``.

Two threads and a bounded queue:

- capture: opens ``camera.source`` (:mod:`drivers.camera.source`), reads every frame (a live
  stream must be drained or its buffer turns into latency), stamps it with the bus clock at the
  read minus ``camera.latency_s``, decimates to ``camera.rate_hz`` and queues it. A file plays at
  its own frame rate and loops (end of file = the source vanished: it is reopened). No frame
  for ``camera.timeout_s``, a failed read or a failed open -> release and reopen with
  exponential backoff up to ``camera.reconnect_max_s``.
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
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from drivers.camera.frames import Decimator, camera_info, compressed_image, encode_jpeg, fit_to
from drivers.camera.source import CameraSource, SourceError, open_capture, parse_source, pinned_sdp
from onboard.clock import Clock
from onboard.config import CameraConfig, OasisConfig
from onboard.runtime import HEALTH_DEGRADED, HEALTH_OK, HEALTH_STARTING, HealthTracker

HELP = "camera: OpenCV capture (device, file, SDP/RTP, RTSP, MJPEG HTTP) -> camera/image, camera/info"
COMPONENT = "driver_camera"
log = logging.getLogger("oasis.camera")

Publish = Callable[[str, Any], None]


@dataclass
class CameraCounters:
    captured: int = 0        # frames read from the source
    decimated: int = 0       # skipped to meet rate_hz
    queued: int = 0
    dropped: int = 0         # queue full: oldest frame discarded
    published: int = 0
    info_published: int = 0
    resized: int = 0
    read_failures: int = 0
    encode_failures: int = 0
    opens: int = 0
    open_failures: int = 0
    reopens: int = 0         # source vanished / stalled / ended after a successful open
    last_error: str = ""


class CameraDriver:
    """Capture -> bounded queue -> JPEG publish (see module docstring)."""

    def __init__(self, config: CameraConfig, clock: Clock, publish: Publish) -> None:
        self.config = config
        self.clock = clock
        self._publish = publish
        self.source: CameraSource = parse_source(config.source)
        self.counters = CameraCounters()
        self.health = HealthTracker(COMPONENT, ("camera/source",))
        self._queue: queue.Queue[tuple[int, np.ndarray]] = queue.Queue(maxsize=config.queue_size)
        self._stop = threading.Event()
        self._threads: list[threading.Thread] = []
        self._streaming = False
        self._last_frame_wall = 0.0

    # lifecycle ---------------------------------------------------------------------------------
    def start(self) -> CameraDriver:
        self._stop.clear()
        self._threads = [threading.Thread(target=self._capture_loop, name="oasis-camera-capture", daemon=True),
                         threading.Thread(target=self._publish_loop, name="oasis-camera-publish", daemon=True)]
        for t in self._threads:
            t.start()
        return self

    def stop(self, timeout: float = 5.0) -> None:
        self._stop.set()
        for t in self._threads:
            t.join(timeout)
        self._threads = []

    # capture thread ----------------------------------------------------------------------------
    def _capture_loop(self) -> None:
        backoff = 0.5
        while not self._stop.is_set():
            cap = self._open()
            if cap is None:
                self._stop.wait(backoff)
                backoff = min(backoff * 2, self.config.reconnect_max_s)
                continue
            try:
                frames = self._read_until_failure(cap)
            finally:
                cap.release()
                self._streaming = False
            if not self._stop.is_set():
                self.counters.reopens += 1
                if frames:
                    backoff = 0.5
                if self.source.live or not frames:  # a file that ended loops at once
                    self._stop.wait(backoff)
                    backoff = min(backoff * 2, self.config.reconnect_max_s)

    def _open(self) -> Any:
        c = self.config
        opened = pinned_sdp(self.source, c.rtp_sources)  # an SDP accepts only the configured RTP senders
        try:
            cap = open_capture(opened, timeout_s=c.timeout_s, width=c.width, height=c.height)
        except SourceError as exc:
            self.counters.open_failures += 1
            self.counters.last_error = str(exc)
            log.warning("camera: %s", exc)
            return None
        except Exception as exc:  # OpenCV can raise cv2.error on odd URLs
            self.counters.open_failures += 1
            self.counters.last_error = f"open {self.source}: {exc.__class__.__name__}: {exc}"
            log.warning("camera: %s", self.counters.last_error)
            return None
        finally:
            if opened is not self.source:  # FFmpeg read the filtered SDP copy at open
                with contextlib.suppress(OSError):
                    os.unlink(str(opened.target))
        self.counters.opens += 1
        log.info("camera: opened %s", self.source)
        return cap

    def _read_until_failure(self, cap: Any) -> int:
        """Read frames until the source fails, stalls or ends; returns how many were read."""
        c = self.config
        decimator = Decimator(c.rate_hz)
        file_fps = 0.0
        if not self.source.live:
            import cv2
            file_fps = float(cap.get(cv2.CAP_PROP_FPS) or 0.0)
            if not 0.1 <= file_fps <= 1000.0:
                file_fps = 30.0
        t_start = time.monotonic()
        index = 0
        self._last_frame_wall = time.monotonic()
        while not self._stop.is_set():
            if file_fps:
                # a file plays in real time at its own frame rate
                delay = t_start + index / file_fps - time.monotonic()
                if delay > 0 and self._stop.wait(delay):
                    return index
            try:
                ok, frame = cap.read()
            except Exception as exc:
                ok, frame = False, None
                self.counters.last_error = f"read: {exc.__class__.__name__}: {exc}"
            if not ok or frame is None or getattr(frame, "size", 0) == 0:
                if not self.source.live:
                    return index  # end of file: reopen = loop
                self.counters.read_failures += 1
                if time.monotonic() - self._last_frame_wall > c.timeout_s:
                    self.counters.last_error = f"{self.source}: no frame for {c.timeout_s:.1f} s"
                    log.warning("camera: %s; reopening", self.counters.last_error)
                    return index
                self._stop.wait(0.01)
                continue
            stamp = self.clock.now_ns() - int(c.latency_s * 1e9)
            index += 1
            self._last_frame_wall = time.monotonic()
            self._streaming = True
            self.counters.captured += 1
            self.health.arrived("camera/source", time.monotonic())
            if not decimator.keep(stamp):
                self.counters.decimated += 1
                continue
            self._enqueue(stamp, frame)
        return index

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
                except queue.Empty:
                    pass

    # publish thread ----------------------------------------------------------------------------
    def _publish_loop(self) -> None:
        c = self.config
        next_info = time.monotonic()
        while not self._stop.is_set():
            now = time.monotonic()
            if now >= next_info:
                next_info = now + 1.0
                self._safe_publish("camera/info", camera_info(c, self.clock.now_ns()))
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
                self.counters.last_error = f"encode: {exc.__class__.__name__}: {exc}"
                continue
            self.counters.resized += int(resized)
            if self._safe_publish("camera/image", compressed_image(jpeg, stamp)):
                self.counters.published += 1
                self.health.done(time.perf_counter() - t0)

    def _safe_publish(self, name: str, msg: Any) -> bool:
        try:
            self._publish(name, msg)
            return True
        except Exception as exc:
            self.counters.last_error = f"publish {name}: {exc.__class__.__name__}: {exc}"
            log.warning("camera: %s", self.counters.last_error)
            return False

    # health ------------------------------------------------------------------------------------
    def health_message(self, now_ns: int) -> Any:
        h, k = self.health, self.counters
        if self._streaming:
            h.state = HEALTH_OK
        elif k.opens:
            h.state = HEALTH_DEGRADED
        else:
            h.state = HEALTH_STARTING if not k.open_failures else HEALTH_DEGRADED
        h.status = (f"{'streaming' if self._streaming else 'no frames'} from {self.source}; "
                    f"published {k.published}, dropped {k.dropped}, reopens {k.reopens}")
        h.dropped = k.dropped + k.decimated
        h.failed = k.read_failures + k.encode_failures + k.open_failures
        h.last_error = k.last_error
        return h.message(now_ns, time.monotonic())


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--source", help="override camera.source (device index, file, .sdp, rtsp:// or http:// URL)")
    p.add_argument("--write-sdp", metavar="FILE", help="write the SDP file for RTP/H.264 on UDP 5600 and exit")
    p.add_argument("--status", action="store_true", help="print a status line every second")


def run_driver(config: OasisConfig, bus: Any, stop: threading.Event, args: argparse.Namespace | None = None) -> int:
    if args is not None and getattr(args, "write_sdp", None):
        from drivers.camera.source import write_sdp

        print(write_sdp(args.write_sdp, sources=list(config.camera.rtp_sources)))
        return 0
    cam_cfg = config.camera
    if args is not None and getattr(args, "source", None):
        from dataclasses import replace

        cam_cfg = replace(cam_cfg, source=args.source)
    try:
        parse_source(cam_cfg.source)
    except SourceError as exc:
        print(f"oasis driver camera: {exc}")
        return 2
    pubs = {name: bus.publisher(name) for name in ("camera/image", "camera/info")}
    health_pub = bus.publisher("health/{component}", component=COMPONENT)
    cam = CameraDriver(cam_cfg, bus.clock, lambda name, msg: pubs[name].put(msg)).start()
    show = bool(getattr(args, "status", False))
    try:
        while not stop.wait(1.0):
            health = cam.health_message(bus.clock.now_ns())
            health_pub.put(health)
            if show:
                print(f"[camera] {health.status}", flush=True)
    finally:
        cam.stop()
    return 0
