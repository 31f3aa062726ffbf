"""What the topside knows about the vehicle: stream statistics and the decoded picture.

:class:`StreamTable` is fed every sample (raw CDR, in Zenoh's thread: cheap) and gives rate,
age, bandwidth and delay per concrete stream. :class:`MonitorState` is fed decoded messages of
the streams the dashboard shows and keeps the latest of each plus a bounded list of warning
events (state transitions). Both are thread-safe and bounded in memory.

Times: ``now`` arguments are ``time.monotonic()`` seconds (receive times); ``wall_ns`` is
``time.time_ns()``; message stamps are run-clock nanoseconds (epoch-based live).
"""

from __future__ import annotations

import math
import struct
import threading
import time
from collections import deque
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from onboard.runtime import HEALTH_DEGRADED, HEALTH_ERROR, HEALTH_OK, HealthState

_STAMP = struct.Struct("<iI")
RATE_WINDOW_S = 5.0
_MAX_EVENTS = 200


def cdr_stamp_ns(payload: bytes) -> int | None:
    """The header stamp of a little-endian CDR payload whose first field is a std_msgs/Header.

    Every OASIS stream type starts with a header, so this reads the stamp without decoding.
    """
    if len(payload) < 12 or payload[1] != 0x01:  # encapsulation: CDR little-endian
        return None
    sec, nanosec = _STAMP.unpack_from(payload, 4)
    if nanosec >= 1_000_000_000:
        return None
    return sec * 1_000_000_000 + nanosec


def health_stale_after(msg: Any, base_s: float) -> float:
    """How long a unit's health may be silent before it is stale.

    A component publishes health between messages, so one that takes 2 s per message (perception
    on a small computer) reports every ~2-3 s; allow three of its own reported latencies.
    """
    latency_s = float(getattr(msg, "latency_ms", 0.0) or 0.0) * 1e-3
    return max(base_s, 3.0 * latency_s + 1.0) if math.isfinite(latency_s) else base_s


@dataclass
class StreamStat:
    """Counts of one concrete stream (``sonar/ping``, ``health/ekf``)."""

    name: str
    count: int = 0
    bytes: int = 0
    last_rx: float = 0.0
    first_rx: float = 0.0
    last_stamp_ns: int = 0
    delay_s: float | None = None
    _arrivals: deque = field(default_factory=lambda: deque(maxlen=4000))
    _sizes: deque = field(default_factory=lambda: deque(maxlen=4000))

    def _span(self, now: float, window: float) -> float:
        """The averaging time: the window, or less while the stream is younger than it."""
        return max(min(window, now - self.first_rx), 1.0)

    def rate(self, now: float, window: float = RATE_WINDOW_S) -> float:
        """Messages per second over the last ``window`` seconds (intervals over time while younger)."""
        n = sum(1 for t in self._arrivals if t >= now - window)
        young = now - self.first_rx < window
        return max(0, n - 1 if young else n) / self._span(now, window)

    def bandwidth(self, now: float, window: float = RATE_WINDOW_S) -> float:
        """Bytes per second over the window."""
        total = sum(s for t, s in zip(self._arrivals, self._sizes) if t >= now - window)
        return total / self._span(now, window)


class StreamTable:
    """Per-stream statistics from raw samples."""

    def __init__(self) -> None:
        self._stats: dict[str, StreamStat] = {}
        self._lock = threading.Lock()
        self.total = 0
        self.last_rx = 0.0

    def observe(self, name: str, payload: bytes, now: float, wall_ns: int | None = None) -> int | None:
        """Count one sample; returns its header stamp (ns) when it has one."""
        stamp = cdr_stamp_ns(payload)
        wall_ns = time.time_ns() if wall_ns is None else wall_ns
        with self._lock:
            st = self._stats.get(name)
            if st is None:
                st = self._stats[name] = StreamStat(name)
            if not st.count:
                st.first_rx = now
            st.count += 1
            st.bytes += len(payload)
            st.last_rx = now
            st._arrivals.append(now)
            st._sizes.append(len(payload))
            if stamp:
                st.last_stamp_ns = stamp
                delay = (wall_ns - stamp) * 1e-9
                # replayed or simulated clocks are far from the wall: no delay then
                st.delay_s = delay if -5.0 < delay < 3600.0 else None
            self.total += 1
            self.last_rx = now
        return stamp

    def snapshot(self) -> dict[str, StreamStat]:
        """Copies (the originals keep changing on Zenoh's threads)."""
        with self._lock:
            return {
                name: StreamStat(
                    st.name,
                    st.count,
                    st.bytes,
                    st.last_rx,
                    st.first_rx,
                    st.last_stamp_ns,
                    st.delay_s,
                    deque(st._arrivals, maxlen=st._arrivals.maxlen),
                    deque(st._sizes, maxlen=st._sizes.maxlen),
                )
                for name, st in self._stats.items()
            }


@dataclass
class PoseView:
    """A pose of body in world NED with its 1-sigma (from a nav_msgs/Odometry)."""

    stamp_ns: int
    ned: tuple[float, float, float]  # m
    rpy_deg: tuple[float, float, float]  # roll, pitch, yaw (ZYX), degrees
    sigma_ned: tuple[float, float, float]  # m (sqrt of the covariance diagonal; NaN unknown)
    sigma_yaw_deg: float
    speed_mps: float
    quaternion_xyzw: tuple[float, float, float, float]

    @staticmethod
    def from_odometry(msg: Any) -> PoseView:
        p, q = msg.pose.pose.position, msg.pose.pose.orientation
        cov = np.asarray(msg.pose.covariance, dtype=float).reshape(-1)
        x, y, z, w = float(q.x), float(q.y), float(q.z), float(q.w)
        roll = math.atan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
        pitch = math.asin(max(-1.0, min(1.0, 2 * (w * y - z * x))))
        yaw = math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))

        def sig(i: int) -> float:
            v = float(cov[i]) if cov.size > i else float("nan")
            return math.sqrt(v) if v >= 0 else float("nan")

        t = msg.twist.twist.linear
        return PoseView(
            stamp_ns=int(msg.header.stamp.sec) * 1_000_000_000 + int(msg.header.stamp.nanosec),
            ned=(float(p.x), float(p.y), float(p.z)),
            rpy_deg=(math.degrees(roll), math.degrees(pitch), math.degrees(yaw)),
            sigma_ned=(sig(0), sig(7), sig(14)),
            sigma_yaw_deg=math.degrees(sig(35)) if not math.isnan(sig(35)) else float("nan"),
            speed_mps=math.sqrt(float(t.x) ** 2 + float(t.y) ** 2 + float(t.z) ** 2),
            quaternion_xyzw=(x, y, z, w),
        )


@dataclass
class MapView:
    """Summary of the latest map/landmarks."""

    keyframes: int
    confirmed: int
    tentative: int
    groups: int
    mean_observations: float
    stamp_ns: int


@dataclass
class AssociationView:
    """Counts over the perception/measurement streams since the monitor started."""

    frames: int = 0  # perception/objects messages
    objects: int = 0  # objects discovered in them
    last_objects: int = 0
    measured_frames: int = 0  # perception/measurements messages
    ranged: int = 0  # 3-D measurements
    unranged: int = 0  # observations that got no sonar range
    last_ranged: int = 0

    @property
    def ranged_fraction(self) -> float | None:
        n = self.ranged + self.unranged
        return self.ranged / n if n else None


@dataclass
class Event:
    wall_s: float
    level: str  # "warn", "error", "info"
    text: str


STATE_NAMES = {int(s): s.name for s in HealthState}  # Health ``state`` -> "OK", "DEGRADED", ... (runtime.HealthState)


class MonitorState:
    """The decoded picture of the vehicle, updated from decoded messages."""

    def __init__(self, stale_after_s: float = 3.0) -> None:
        self.stale_after_s = stale_after_s
        self._lock = threading.Lock()
        self.health: dict[str, tuple[Any, float]] = {}
        self.odometry: tuple[PoseView, float] | None = None
        self.corrected: tuple[PoseView, float] | None = None
        self.map: tuple[MapView, float] | None = None
        self.output: tuple[Any, float] | None = None
        self.output_rate_hz: float | None = None
        self._output_prev: tuple[int, float] | None = None
        self.dvl: tuple[Any, float] | None = None
        self.association = AssociationView()
        self.events: deque[Event] = deque(maxlen=_MAX_EVENTS)
        self._announced: dict[str, str] = {}
        self.decode_failures = 0
        self.restarts_seen: int | None = None

    # --- events --------------------------------------------------------------------------------
    def event(self, level: str, text: str) -> None:
        with self._lock:
            self.events.append(Event(time.time(), level, text))

    def _transition(self, key: str, condition: str, level: str, text: str) -> None:
        """Record an event when ``key`` changes condition (first sighting of OK is silent)."""
        prev = self._announced.get(key)
        if prev == condition or (prev is None and condition == "ok"):
            self._announced[key] = condition
            return
        self._announced[key] = condition
        self.events.append(Event(time.time(), level, text))

    # --- updates -------------------------------------------------------------------------------
    def update(self, name: str, msg: Any, now: float) -> None:
        """A decoded message of concrete stream ``name`` arrived at ``now``."""
        with self._lock:
            if name.startswith("health/"):
                self._health(msg, now)
            elif name == "nav/odometry":
                self.odometry = (PoseView.from_odometry(msg), now)
            elif name == "nav/corrected":
                self.corrected = (PoseView.from_odometry(msg), now)
            elif name == "map/landmarks":
                self._map(msg, now)
            elif name == "autopilot/output":
                self._output(msg, now)
            elif name == "perception/objects":
                a = self.association
                a.frames += 1
                a.last_objects = len(msg.objects)
                a.objects += a.last_objects
            elif name == "perception/measurements":
                a = self.association
                a.measured_frames += 1
                a.last_ranged = len(msg.measurements)
                a.ranged += a.last_ranged
                a.unranged += int(msg.unranged_count)
            elif name == "dvl/velocity":
                self.dvl = (msg, now)
                self._transition(
                    "dvl-lock",
                    "ok" if msg.valid else "lost",
                    "info" if msg.valid else "warn",
                    "DVL bottom lock " + ("regained" if msg.valid else "lost"),
                )

    def _health(self, msg: Any, now: float) -> None:
        name = str(msg.component)
        self.health[name] = (msg, now)
        state = int(msg.state)
        if state in (HEALTH_DEGRADED, HEALTH_ERROR):
            level = "warn" if state == HEALTH_DEGRADED else "error"
            self._transition(f"health:{name}", STATE_NAMES[state], level, f"{name} {STATE_NAMES[state]}: {msg.status}")
        elif state == HEALTH_OK:
            self._transition(f"health:{name}", "ok", "info", f"{name} OK again")
        if name == "supervisor":
            restarts = int(msg.failed)
            if self.restarts_seen is not None and restarts > self.restarts_seen:
                self.events.append(Event(time.time(), "warn", f"supervisor restarted {msg.last_error}"))
            self.restarts_seen = restarts

    def _map(self, msg: Any, now: float) -> None:
        lms = list(msg.landmarks)
        confirmed = [lm for lm in lms if not lm.tentative]
        groups = {int(lm.semantic_group) for lm in confirmed}
        mean_obs = float(np.mean([int(lm.observation_count) for lm in confirmed])) if confirmed else 0.0
        stamp = int(msg.header.stamp.sec) * 1_000_000_000 + int(msg.header.stamp.nanosec)
        self.map = (
            MapView(int(msg.keyframe_count), len(confirmed), len(lms) - len(confirmed), len(groups), mean_obs, stamp),
            now,
        )

    def _output(self, msg: Any, now: float) -> None:
        sent = int(msg.sent_count)
        if self._output_prev is not None:
            n0, t0 = self._output_prev
            if now > t0 and sent >= n0:
                self.output_rate_hz = (sent - n0) / (now - t0)
        self._output_prev = (sent, now)
        self.output = (msg, now)
        st = str(msg.state)
        self._transition(
            "output",
            "ok" if st == "sending" else st,
            "info" if st == "sending" else "warn",
            f"MAVLink output {st}" + (f": {msg.last_reason}" if msg.last_reason and st != "sending" else ""),
        )

    # --- reading -------------------------------------------------------------------------------
    def check(self, now: float, streams: StreamTable) -> None:
        """Time-based transitions: components and the vehicle going silent and coming back."""
        with self._lock:
            for name, (msg, rx) in self.health.items():
                stale = now - rx > health_stale_after(msg, self.stale_after_s)
                if stale:
                    self._transition(f"health:{name}", "stale", "error", f"{name}: no health for {now - rx:.0f} s")
            last = streams.last_rx
            if last:
                silent = now - last > self.stale_after_s
                self._transition(
                    "vehicle",
                    "lost" if silent else "ok",
                    "error" if silent else "info",
                    "no data from the vehicle" if silent else "vehicle data back",
                )

    def snapshot(self) -> dict[str, Any]:
        """A consistent copy for rendering."""
        with self._lock:
            return {
                "health": dict(self.health),
                "odometry": self.odometry,
                "corrected": self.corrected,
                "map": self.map,
                "output": self.output,
                "output_rate_hz": self.output_rate_hz,
                "dvl": self.dvl,
                "association": AssociationView(**self.association.__dict__),
                "events": list(self.events),
                "decode_failures": self.decode_failures,
            }
