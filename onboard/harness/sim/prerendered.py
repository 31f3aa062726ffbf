"""Pre-rendered camera frames and sonar pings for the live emulators, streamed from a dive's recording.

Rendering is the simulator's expensive part (camera ~0.19 CPU-s a frame, sonar ~24 ms a ping on the
2-core reference machine): a live run that renders while the onboard stack runs on the same computer
measures the renderer as much as the stack. :class:`PrerenderedFeed` instead reads the offline
recording of the same scenario (``onboard.harness.sim.offline.write_recording``, cached by
``onboard.harness.eval.dataset.load_dive`` under the scenario's and the simulator code's digest, the
same file the evaluation uses) and hands the emulators what was rendered for each instant:

- ``camera/image`` (JPEG as rendered and encoded offline) with its ``sim/truth_masks``;
- ``sonar/ping`` (the quantised fan image at the scenario's sonar settings, seeded like the live
  Oculus emulator's pings).

A reader thread decodes the recording a few seconds ahead of the simulated clock (bounded memory:
the whole recording never sits in memory). An emulator asks for the newest item at or before the
current sim time that it has not had yet (:meth:`PrerenderedFeed.take`); items it was too late for
are counted as ``skipped``, as frames a real camera produced while nobody read them. Times are
simulated seconds since the start of the run (``(log_time_ns - start_ns) / 1e9``).
"""

from __future__ import annotations

import logging
import threading
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from onboard.bus.recording import RecordingReader

log = logging.getLogger("oasis.sim.prerendered")

CAMERA_STREAM = "camera/image"
MASKS_STREAM = "sim/truth_masks"
SONAR_STREAM = "sonar/ping"
STREAMS = (CAMERA_STREAM, MASKS_STREAM, SONAR_STREAM)


@dataclass
class FeedCounters:
    """Per stream: items handed out, items passed over (too late), and the last item's sim time."""

    taken: dict[str, int] = field(default_factory=lambda: dict.fromkeys(STREAMS, 0))
    skipped: dict[str, int] = field(default_factory=lambda: dict.fromkeys(STREAMS, 0))
    read: int = 0
    end_of_recording: bool = False


class PrerenderedFeed:
    """The recorded camera frames, truth masks and pings of a dive, paced by a simulated clock."""

    def __init__(self, recording: str | Path, *, lookahead_s: float = 3.0) -> None:
        self.path = Path(recording)
        reader = RecordingReader(self.path)
        try:
            meta = reader.metadata().get("sim", {})
            self.start_ns = int(meta.get("start_ns", reader.time_range_ns()[0]))
            self.duration_s = float(meta.get("duration_s", 0.0))
            counts = {name: n for name, (_t, n) in reader.streams().items()}
        finally:
            reader.close()
        self.counts = {name: counts.get(name, 0) for name in STREAMS}
        if not self.counts[CAMERA_STREAM]:
            raise ValueError(f"{self.path} has no {CAMERA_STREAM} frames to stream")
        self.camera_rate_hz = self.counts[CAMERA_STREAM] / max(self.duration_s, 1e-9)
        self.lookahead_s = float(lookahead_s)
        self.counters = FeedCounters()
        self._queues: dict[str, deque[tuple[float, Any]]] = {name: deque() for name in STREAMS}
        self._cond = threading.Condition()
        self._stop = threading.Event()
        self._clock: Any = None
        self._thread: threading.Thread | None = None

    # life cycle -------------------------------------------------------------------------------------
    def start(self, clock: Any) -> PrerenderedFeed:
        """Start reading ahead of ``clock`` (an object with ``now_s()``, the emulators' SimClock)."""
        if self._thread is not None:
            return self
        self._clock = clock
        self._stop.clear()
        self._thread = threading.Thread(target=self._read_loop, name="sim-prerendered", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        with self._cond:
            self._cond.notify_all()
        if self._thread is not None:
            self._thread.join(timeout=5.0)
            self._thread = None

    def _read_loop(self) -> None:
        reader = RecordingReader(self.path)
        try:
            for rec in reader.messages(list(STREAMS)):
                t_s = (rec.log_time_ns - self.start_ns) * 1e-9
                while not self._stop.is_set() and t_s > self._clock.now_s() + self.lookahead_s:
                    self._stop.wait(0.05)
                if self._stop.is_set():
                    return
                msg = rec.decode()
                with self._cond:
                    self._queues[rec.stream].append((t_s, msg))
                    self.counters.read += 1
                    self._cond.notify_all()
        except Exception:  # noqa: BLE001 - a broken recording ends the feed, loudly, never the emulators
            log.exception("reading the pre-rendered dive %s failed", self.path)
        finally:
            reader.close()
            with self._cond:
                self.counters.end_of_recording = True
                self._cond.notify_all()

    # consumers --------------------------------------------------------------------------------------
    def take(self, stream: str, now_s: float) -> tuple[float, Any] | None:
        """The newest recorded item of ``stream`` stamped at or before ``now_s`` that nobody took yet
        (older untaken ones are dropped and counted as skipped), or None when there is none yet."""
        with self._cond:
            q = self._queues[stream]
            best = None
            while q and q[0][0] <= now_s + 1e-6:
                if best is not None:
                    self.counters.skipped[stream] += 1
                best = q.popleft()
            if best is not None:
                self.counters.taken[stream] += 1
            return best

    def next_time(self, stream: str, timeout_s: float = 0.2) -> float | None:
        """Sim time of the next queued item of ``stream`` (waits up to ``timeout_s`` for the reader);
        None when nothing is queued (not read yet, or the recording is over)."""
        with self._cond:
            if not self._queues[stream] and not self.counters.end_of_recording:
                self._cond.wait(timeout_s)
            q = self._queues[stream]
            return q[0][0] if q else None

    def queued(self, stream: str) -> int:
        """Items of ``stream`` read ahead and not yet handed out."""
        with self._cond:
            return len(self._queues[stream])

    def drained(self, stream: str) -> bool:
        """Whether the recording is read to its end and every item of ``stream`` was handed out or skipped."""
        with self._cond:
            return self.counters.end_of_recording and not self._queues[stream]

    def masks_for(self, t_s: float) -> Any | None:
        """The ``sim/truth_masks`` message recorded with the camera frame of sim time ``t_s``."""
        item = self.take(MASKS_STREAM, t_s)
        return item[1] if item is not None else None


def ping_image(ping: Any) -> np.ndarray:
    """The fan image of a recorded ``SonarPing`` as [ranges, beams] uint8 or uint16."""
    raw = np.asarray(ping.image, dtype=np.uint8)
    dtype = np.dtype("<u2") if int(ping.bytes_per_sample) == 2 else np.dtype(np.uint8)
    return raw.view(dtype).reshape(int(ping.n_ranges), int(ping.n_beams))


def ping_matches(ping: Any, settings: Any, bits: int) -> bool:
    """Whether a recorded ping answers a fire request's ``settings`` at ``bits``: the same mode, range,
    beams, gain and sample size (what the driver asks for; the range resolution is the recording's, as
    the ping message states it). Otherwise the emulator must render that ping live."""
    return (
        int(ping.master_mode) == int(settings.master_mode)
        and int(ping.n_beams) == int(settings.beams)
        and abs(float(ping.range_m) - float(settings.range_m)) < 1e-6
        and abs(float(ping.gain_percent) - float(settings.gain_percent)) < 1e-6
        and int(ping.bytes_per_sample) == (2 if bits > 8 else 1)
    )
