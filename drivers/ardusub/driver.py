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
import time
from collections import Counter
from typing import Any

from drivers.ardusub import signing
from drivers.ardusub import telemetry as tm
from drivers.ardusub.link import CONNECTED, LOST, ArduSubLink, acquire, release
from drivers.ardusub.timesync import MonotonicStamps
from drivers.loop import Publish, bus_publish, serve
from onboard.clock import Clock
from onboard.config import OasisConfig
from onboard.runtime import HEALTH_DEGRADED, HEALTH_OK, HEALTH_STARTING, HealthTracker

HELP = "ArduSub MAVLink link: publish autopilot/imu, autopilot/attitude, autopilot/pressure"
COMPONENT = "driver_ardusub"
IMU_SOURCE_TIMEOUT_NS = 2_000_000_000
log = logging.getLogger("oasis.ardusub")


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
        self.rejected: Counter = Counter()  # implausible / unstamped samples per message type
        self.absent: Counter = Counter()  # all-zero samples of an IMU the vehicle does not have (SCALED_IMU3)
        self.imu_ignored = 0  # valid samples of a non-selected IMU message
        self.unsynced = 0  # stamped with the arrival time (no clock offset yet)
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
            self._emit(
                "autopilot/attitude",
                kind,
                tm.attitude_message(sample, self._stamp("autopilot/attitude", msg, recv_ns)),
                recv_ns,
            )
        elif kind == self.pressure_choice:
            sample = tm.pressure_sample(msg)
            if sample is None:
                self.rejected[kind] += 1
                return
            self._emit(
                "autopilot/pressure",
                kind,
                tm.pressure_message(sample, self._stamp("autopilot/pressure", msg, recv_ns)),
                recv_ns,
            )

    def _on_imu(self, msg: Any, kind: str, recv_ns: int) -> None:
        ap = self.config.autopilot
        if self.imu_choice != "auto" and kind != self.imu_choice:
            return
        sample = tm.imu_sample(msg, ap.raw_imu_accel_scale_mps2, ap.raw_imu_gyro_scale_rps)
        if sample is None:
            if tm.is_absent_imu(msg):
                self.absent[kind] += 1  # an IMU the autopilot does not have (all zeros): not a failure
            else:
                self.rejected[kind] += 1
            return
        self._imu_seen[kind] = recv_ns
        if self.imu_choice == "auto":
            best = next(
                k
                for k in tm.IMU_PREFERENCE
                if k in self._imu_seen and recv_ns - self._imu_seen[k] <= IMU_SOURCE_TIMEOUT_NS
            )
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
        self.health.arrived(f"mavlink/{kind}", time.monotonic())  # rates on the clock HealthPublisher reports on
        self._publish(stream, out)
        self.published[stream] += 1
        self.health.done(max(0.0, (recv_ns - _stamp_of(out)) * 1e-9))

    # health ----------------------------------------------------------------------------------
    def health_status(self) -> tuple[int, str]:
        link = self.link
        sync = link.timesync.state()
        c = link.counters
        if link.state == CONNECTED:
            state = HEALTH_OK if sync.offset_ns is not None else HEALTH_DEGRADED
        elif link.state == LOST:
            state = HEALTH_DEGRADED
        else:
            state = HEALTH_STARTING
        fw = f"ArduSub {link.firmware}" if link.firmware else "firmware ?"
        unc = f" +-{sync.uncertainty_ns / 1e6:.1f} ms" if sync.uncertainty_ns is not None else ""
        signed = signing.counters(link._conn) if link._conn is not None else {}  # {} when signing is off
        self.health.dropped = self.imu_ignored
        return state, (
            f"{link.state}, {fw}, imu {self.imu_source or '-'}, clock {sync.source}{unc}, "
            f"bad {c.bad_data} unknown {c.unknown}"
            + (f", signing {signed['good']} good {signed['rejected']} rejected" if signed else "")
        )

    def failed_count(self) -> int:
        c = self.link.counters
        return c.bad_data + c.unknown + c.parse_failures + c.callback_failures + sum(self.rejected.values())

    def health_message(self, now_ns: int) -> Any:
        h = self.health
        h.state, h.status = self.health_status()
        h.failed = self.failed_count()
        h.last_error = self.link.counters.last_error
        return h.message(now_ns, time.monotonic())


class ArduSubDriver:
    """The ``ardusub`` driver: the process's :class:`ArduSubLink` (its reader runs on drivers.loop) and the
    telemetry it publishes. ``link`` injects one; by default the process's shared link for
    ``config.autopilot.endpoint`` is acquired and released when :meth:`run` ends."""

    component = COMPONENT

    def __init__(self, config: OasisConfig, publish: Publish, clock: Clock, *, link: ArduSubLink | None = None) -> None:
        self._owns_link = link is None
        self.link = acquire(config.autopilot, clock) if link is None else link
        self.telemetry = TelemetryPublisher(config, self.link, publish)
        self.health = self.telemetry.health
        self.loop = self.link.loop

    def run(self, stop: threading.Event) -> None:
        """Publish telemetry until ``stop`` is set (the link's own threads read and keep it alive)."""
        self.telemetry.attach()
        try:
            stop.wait()
        finally:
            self.telemetry.detach()
            if self._owns_link:
                release(self.link)

    def health_status(self) -> tuple[int, str]:
        return self.telemetry.health_status()

    def failed_count(self) -> int:
        return self.telemetry.failed_count()


def _stamp_of(msg: Any) -> int:
    return int(msg.header.stamp.sec) * 1_000_000_000 + int(msg.header.stamp.nanosec)


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--status", action="store_true", help="print a status line every second")


def _status_line(health: Any) -> str:
    rates = ", ".join(
        f"{n.split('/', 1)[1]} {r:.0f} Hz" for n, r in zip(health.input_names, health.input_rates_hz) if r > 0
    )
    return f"[ardusub] {health.status}; {rates}"


def run_driver(config: OasisConfig, bus: Any, stop: threading.Event, args: argparse.Namespace | None = None) -> int:
    """Run until ``stop`` is set, on the process's shared link (drivers.ardusub.link.acquire)."""
    driver = ArduSubDriver(
        config, bus_publish(bus, ("autopilot/imu", "autopilot/attitude", "autopilot/pressure")), bus.clock
    )
    return serve(driver, bus, stop, status_line=_status_line if getattr(args, "status", False) else None)
