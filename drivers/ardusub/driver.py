"""``oasis driver ardusub``: ArduSub telemetry onto the bus.

Publishes ``autopilot/imu`` (sensor_msgs/Imu, body FRD), ``autopilot/attitude``
(QuaternionStamped, body FRD in world NED) and ``autopilot/pressure`` (FluidPressure, Pa, from
``autopilot.pressure_message``), each stamped with its measurement time mapped from the autopilot
clock to the run clock by the link's time sync, plus ``health/driver_ardusub`` at 1 Hz.

IMU source: with ``autopilot.imu_message = "auto"`` the best IMU message the vehicle has sent
in the last 2 s wins (HIGHRES_IMU > RAW_IMU > SCALED_IMU > SCALED_IMU2 > SCALED_IMU3); the others
are counted as ignored so two IMUs are never interleaved on one stream.
"""

from __future__ import annotations

import argparse
import logging
import threading
from collections import Counter
from collections.abc import Callable
from typing import Any

from drivers.ardusub import signing
from drivers.ardusub import telemetry as tm
from drivers.ardusub.link import CONNECTED, LOST, ArduSubLink, acquire, release
from drivers.ardusub.timesync import MonotonicStamps
from onboard.config import OasisConfig
from onboard.runtime import HEALTH_DEGRADED, HEALTH_OK, HEALTH_STARTING, HealthTracker

HELP = "ArduSub MAVLink link: publish autopilot/imu, autopilot/attitude, autopilot/pressure"
COMPONENT = "driver_ardusub"
IMU_SOURCE_TIMEOUT_NS = 2_000_000_000
log = logging.getLogger("oasis.ardusub")

Publish = Callable[[str, Any], None]


class TelemetryPublisher:
    """Converts the link's messages to bus messages and hands them to ``publish(stream, msg)``."""

    def __init__(self, config: OasisConfig, link: ArduSubLink, publish: Publish) -> None:
        self.config = config
        self.link = link
        self._publish = publish
        ap = config.autopilot
        self.imu_choice = ap.imu_message
        self.pressure_choice = ap.pressure_message
        self.published: Counter = Counter()
        self.rejected: Counter = Counter()     # implausible / unstamped samples per message type
        self.absent: Counter = Counter()       # all-zero samples of an IMU the vehicle does not have (SCALED_IMU3)
        self.imu_ignored = 0                   # valid samples of a non-selected IMU message
        self.unsynced = 0                      # stamped with the arrival time (no clock offset yet)
        self.imu_source: str | None = None
        self.stamps = MonotonicStamps()
        self._imu_seen: dict[str, int] = {}
        self.health = HealthTracker(COMPONENT, tuple(f"mavlink/{m}" for m in self._inputs()))
        self._handle: Any = None

    def _inputs(self) -> list[str]:
        imu = list(tm.IMU_PREFERENCE) if self.imu_choice == "auto" else [self.imu_choice]
        return imu + ["ATTITUDE", self.pressure_choice]

    def attach(self) -> TelemetryPublisher:
        self._handle = self.link.on("*", self.on_message)
        return self

    def detach(self) -> None:
        if self._handle is not None:
            self.link.off(self._handle)
            self._handle = None

    # reader thread ---------------------------------------------------------------------------
    def on_message(self, msg: Any, recv_ns: int) -> None:
        kind = msg.get_type()
        if not self.link.from_autopilot(msg):
            return
        if kind in tm.IMU_PREFERENCE:
            self._on_imu(msg, kind, recv_ns)
        elif kind == "ATTITUDE":
            sample = tm.attitude_sample(msg)
            if sample is None:
                self.rejected[kind] += 1
                return
            self._emit("autopilot/attitude", kind, tm.attitude_message(sample, self._stamp("autopilot/attitude", msg, recv_ns)), recv_ns)
        elif kind == self.pressure_choice:
            sample = tm.pressure_sample(msg)
            if sample is None:
                self.rejected[kind] += 1
                return
            self._emit("autopilot/pressure", kind, tm.pressure_message(sample, self._stamp("autopilot/pressure", msg, recv_ns)), recv_ns)

    def _on_imu(self, msg: Any, kind: str, recv_ns: int) -> None:
        ap = self.config.autopilot
        if self.imu_choice != "auto" and kind != self.imu_choice:
            return
        sample = tm.imu_sample(msg, ap.raw_imu_accel_scale_mps2, ap.raw_imu_gyro_scale_rps)
        if sample is None:
            if tm.is_absent_imu(msg):
                self.absent[kind] += 1      # an IMU the autopilot does not have (all zeros): not a failure
            else:
                self.rejected[kind] += 1
            return
        self._imu_seen[kind] = recv_ns
        if self.imu_choice == "auto":
            best = next(k for k in tm.IMU_PREFERENCE
                        if k in self._imu_seen and recv_ns - self._imu_seen[k] <= IMU_SOURCE_TIMEOUT_NS)
            if best != kind:
                self.imu_ignored += 1
                return
        if self.imu_source != kind:
            log.info("autopilot/imu from %s", kind)
            self.imu_source = kind
        self._emit("autopilot/imu", kind, tm.imu_message(sample, self._stamp("autopilot/imu", msg, recv_ns)), recv_ns)

    def _stamp(self, stream: str, msg: Any, recv_ns: int) -> int:
        stamp, synced = self.link.stamp(msg, recv_ns)
        if not synced:
            self.unsynced += 1
        return self.stamps.fix(stream, stamp, tm.autopilot_time_ns(msg), recv_ns)

    def _emit(self, stream: str, kind: str, out: Any, recv_ns: int) -> None:
        self.health.arrived(f"mavlink/{kind}", recv_ns * 1e-9)
        self._publish(stream, out)
        self.published[stream] += 1
        self.health.done(max(0.0, (recv_ns - _stamp_of(out)) * 1e-9))

    # health ----------------------------------------------------------------------------------
    def health_message(self, now_ns: int) -> Any:
        link, h = self.link, self.health
        sync = link.timesync.state()
        c = link.counters
        if link.state == CONNECTED:
            h.state = HEALTH_OK if sync.offset_ns is not None else HEALTH_DEGRADED
        elif link.state == LOST:
            h.state = HEALTH_DEGRADED
        else:
            h.state = HEALTH_STARTING
        fw = f"ArduSub {link.firmware}" if link.firmware else "firmware ?"
        unc = f" +-{sync.uncertainty_ns / 1e6:.1f} ms" if sync.uncertainty_ns is not None else ""
        signed = signing.counters(link._conn) if link._conn is not None else {}  # {} when signing is off
        h.status = (f"{link.state}, {fw}, imu {self.imu_source or '-'}, clock {sync.source}{unc}, "
                    f"bad {c.bad_data} unknown {c.unknown}"
                    + (f", signing {signed['good']} good {signed['rejected']} rejected" if signed else ""))
        h.dropped = self.imu_ignored
        h.failed = c.bad_data + c.unknown + c.parse_failures + c.callback_failures + sum(self.rejected.values())
        h.last_error = c.last_error
        return h.message(now_ns, now_ns * 1e-9)


def _stamp_of(msg: Any) -> int:
    return int(msg.header.stamp.sec) * 1_000_000_000 + int(msg.header.stamp.nanosec)


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--status", action="store_true", help="print a status line every second")


def run_driver(config: OasisConfig, bus: Any, stop: threading.Event, args: argparse.Namespace | None = None) -> int:
    """Run until ``stop`` is set. The link is shared (drivers.ardusub.link.acquire)."""
    link = acquire(config.autopilot, bus.clock)
    pubs = {name: bus.publisher(name) for name in ("autopilot/imu", "autopilot/attitude", "autopilot/pressure")}
    health_pub = bus.publisher("health/{component}", component=COMPONENT)
    tp = TelemetryPublisher(config, link, lambda name, msg: pubs[name].put(msg)).attach()
    show = bool(getattr(args, "status", False))
    try:
        while not stop.wait(1.0):
            health = tp.health_message(bus.clock.now_ns())
            health_pub.put(health)
            if show:
                rates = ", ".join(f"{n.split('/', 1)[1]} {r:.0f} Hz" for n, r in
                                  zip(health.input_names, health.input_rates_hz) if r > 0)
                print(f"[ardusub] {health.status}; {rates}", flush=True)
    finally:
        tp.detach()
        release(link)
    return 0
