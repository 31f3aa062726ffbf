"""The DVL driver: ``dvl.kind`` a50 over TCP, or Teledyne pd0/pd6 over serial; publishes ``dvl/velocity``.

    driver = DvlDriver(config, publish, clock)   # publish(stream, msg): dvl/velocity, dvl/dead_reckoning
    driver.run(stop_event)       # blocks until stop_event; device faults are counted, never raised
    driver.command("reset_dead_reckoning")   # A50 only: sends and waits for the matching response

Links: the A50 is a TCP server on ``dvl.address:dvl.port`` (newline JSON, docs/protocols.md 2.1);
Teledyne units are read with pyserial's ``serial_for_url(dvl.serial_port, dvl.baudrate)``, so
``/dev/ttyUSB0``, ``socket://host:port`` (e.g. an A50's PD6 port 1037) and ``loop://`` work.
A link is dropped and re-opened by :mod:`drivers.loop` (exponential backoff with jitter, 0.5 s ..
``dvl.reconnect_max_s``) when the
device closes it, on an I/O error, or after ``dvl.data_timeout_s`` without a byte.

Every solution is published on ``dvl/velocity`` in the body frame (``frames.body_T_dvl``
rotation, :mod:`drivers.dvl.velocity`), lock loss included (``valid = false``). The A50's
``position_local`` goes to ``dvl/dead_reckoning`` (frame ``dvl_odom``); water-tracking reports
are not bottom-track solutions and are counted, not published.

Time stamps: A50 velocities carry ``time_of_validity`` (centre of ping) on the DVL clock; the
offset to the bus clock is learnt from ``time_of_transmission`` versus reception
(:class:`~drivers.dvl.a50.DeviceClock`), so the DVL clock need not be synchronised. PD0/PD6
carry no usable clock: they are stamped with the bus clock at the reception of their first
byte, so they are late by the DVL's processing time but not by the serial transfer of a long
ensemble. (pyserial's ``socket://`` discards bytes already waiting when it opens: a stream read
that way may start mid-ensemble, which the framer skips.)
"""

from __future__ import annotations

import argparse
import json
import logging
import threading
import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from drivers.dvl import a50, pd0, pd6
from drivers.dvl.velocity import Solution, dead_reckoning_msg, dvl_velocity_msg
from drivers.loop import DriverLoop, LoopCounters, Publish, TcpLink, bus_publish, serve
from onboard.clock import Clock
from onboard.config import OasisConfig
from onboard.frames import RigidTransform
from onboard.runtime import HEALTH_DEGRADED, HEALTH_OK, HealthTracker

log = logging.getLogger("oasis.driver.dvl")

HELP = "DVL: Water Linked A50 (TCP JSON) or Teledyne PD0/PD6 (serial); publishes dvl/velocity"
COMPONENT = "driver_dvl"
RECV_BYTES = 65536
DR_MAX_AGE_NS = 2_000_000_000  # a dead-reckoning stamp further back than this is not believed


@dataclass
class DvlCounters(LoopCounters):
    """Link counts (drivers.loop) plus the DVL's own (monotonic), exposed for health and tests."""

    velocities: int = 0  # published, valid or not
    lock_lost: int = 0  # published with valid = false
    dead_reckoning: int = 0
    responses: int = 0
    decode_failures: int = 0  # ensembles/lines that failed after framing (also in ``errors``)
    skipped: int = 0  # decoded but not publishable (water track, earth frame, no bottom track)
    high_temperature: int = 0


# --- links ------------------------------------------------------------------------------------


class _SerialLink:
    def __init__(self, url: str, baudrate: int, poll_s: float) -> None:
        import serial  # pyserial: only Teledyne units on a serial or socket:// URL need it

        self._serial_exc = serial.SerialException
        self.port = serial.serial_for_url(url, baudrate=baudrate, timeout=poll_s)
        self.poll_s = poll_s
        self.name = url

    def read(self) -> bytes | None:
        try:
            first = self.port.read(1)  # blocks up to poll_s
            if not first:
                return None
            self.port.timeout = 0  # then everything already waiting, without blocking
            try:
                rest = self.port.read(RECV_BYTES)
            finally:
                self.port.timeout = self.poll_s
        except self._serial_exc as exc:
            raise ConnectionError(str(exc)) from exc
        return first + rest

    def write(self, data: bytes) -> None:
        try:
            self.port.write(data)
        except self._serial_exc as exc:
            raise ConnectionError(str(exc)) from exc

    def close(self) -> None:
        try:
            self.port.close()
        except Exception:  # closing a vanished device
            pass


# --- protocol handlers: bytes in, (stream, message) out ----------------------------------------


class _Handler:
    """Base: converts received bytes into bus outputs; never raises on device bytes."""

    source = ""

    def __init__(self, driver: DvlDriver) -> None:
        self.d = driver

    def reset(self) -> None: ...

    def feed(self, data: bytes, rx_ns: int) -> list[tuple[str, Any]]:
        raise NotImplementedError

    def velocity(self, sol: Solution, stamp_ns: int) -> tuple[str, Any]:
        d = self.d
        msg = dvl_velocity_msg(
            sol,
            stamp_ns,
            self.source,
            d.body_R_dvl,
            default_sigma_mps=d.cfg.velocity_sigma_mps,
            lost_sigma_mps=d.cfg.lost_sigma_mps,
        )
        return "dvl/velocity", msg

    def failed_count(self) -> int:
        return 0


class _A50Handler(_Handler):
    source = "a50"

    def __init__(self, driver: DvlDriver) -> None:
        super().__init__(driver)
        self.stream = a50.A50Stream()
        self.clock = a50.DeviceClock()
        self._warned_water = False

    def reset(self) -> None:
        self.stream.reset()

    def feed(self, data: bytes, rx_ns: int) -> list[tuple[str, Any]]:
        out: list[tuple[str, Any]] = []
        c = self.d.counters
        for m in self.stream.feed(data):
            if isinstance(m, a50.VelocityReport):
                if m.high_temperature:
                    c.high_temperature += 1
                    self.d.loop.note("A50 reports high temperature: thermal shutdown is imminent")
                if m.water_track:
                    c.skipped += 1
                    if not self._warned_water:
                        self._warned_water = True
                        log.warning("A50 is water tracking (range_mode wt): not bottom-track, not published")
                    continue
                stamp = a50.velocity_stamp_ns(m, rx_ns, self.clock)
                out.append(
                    self.velocity(
                        Solution(m.velocity, m.velocity_valid, m.covariance_matrix(), m.fom, m.altitude_m), stamp
                    )
                )
            elif isinstance(m, a50.DeadReckoningReport):
                # ts is on the DVL clock, mapped with the offset learnt from the velocity reports; a ts on
                # another time base (firmware without time sync reports seconds since boot) -> reception
                stamp = self.clock.to_bus_ns(int(m.ts_s * 1e9), rx_ns)
                if not rx_ns - DR_MAX_AGE_NS <= stamp <= rx_ns:
                    stamp = rx_ns
                out.append(
                    (
                        "dvl/dead_reckoning",
                        dead_reckoning_msg(m.x, m.y, m.z, m.roll_deg, m.pitch_deg, m.yaw_deg, m.std_m, stamp),
                    )
                )
            else:
                c.responses += 1
                self.d.tracker.resolve(m)
                if not m.success:
                    self.d.loop.note(f"A50 command {m.response_to} failed: {m.error_message}")
                else:
                    log.info("A50 %s ok: %s", m.response_to, m.result)
        return out

    def failed_count(self) -> int:
        s = self.stream.counters
        return s.garbage + s.invalid + s.unknown_type + self.stream.overlong


class _Pd0Handler(_Handler):
    source = "pd0"

    def __init__(self, driver: DvlDriver) -> None:
        super().__init__(driver)
        self.framer = pd0.Pd0Framer()
        self._warned: set[str] = set()

    def reset(self) -> None:
        self.framer.reset()

    def feed(self, data: bytes, rx_ns: int) -> list[tuple[str, Any]]:
        out: list[tuple[str, Any]] = []
        c = self.d.counters
        for raw, t_ns in self.framer.feed(data, rx_ns):
            try:
                ens = pd0.parse_ensemble(raw)
            except pd0.Pd0Error as exc:
                c.decode_failures += 1
                self.d.loop.skip(f"PD0 ensemble rejected: {exc}")
                continue
            sol = pd0.bottom_track_solution(ens)
            if sol is None or sol.reason in ("earth coordinates are not converted", "unknown beam angle"):
                c.skipped += 1
                why = "no bottom-track block" if sol is None else sol.reason
                if why not in self._warned:
                    self._warned.add(why)
                    log.warning(
                        "PD0 ensembles not usable: %s (configure bottom tracking in beam/instrument/ship coordinates)",
                        why,
                    )
                continue
            fom = abs(sol.error_mps) if np.isfinite(sol.error_mps) else float("nan")
            out.append(self.velocity(Solution(sol.velocity, sol.valid, None, fom, sol.altitude_m), t_ns))
        return out

    def failed_count(self) -> int:
        f = self.framer.counters
        return f.bad_headers + f.bad_checksums


class _Pd6Handler(_Handler):
    source = "pd6"

    def __init__(self, driver: DvlDriver) -> None:
        super().__init__(driver)
        self.stream = pd6.Pd6Stream()

    def reset(self) -> None:
        self.stream.reset()

    def feed(self, data: bytes, rx_ns: int) -> list[tuple[str, Any]]:
        out: list[tuple[str, Any]] = []
        for ens in self.stream.feed(data, rx_ns):
            sol = pd6.bottom_velocity(ens, self.d.cfg.pd6_axes)
            if sol is None:
                self.d.counters.skipped += 1
                continue
            fom = abs(sol.error_mps) if np.isfinite(sol.error_mps) else float("nan")
            out.append(self.velocity(Solution(sol.velocity, sol.valid, None, fom, sol.altitude_m), ens.t_ns or rx_ns))
        return out

    def failed_count(self) -> int:
        s = self.stream.counters
        return s.invalid + s.unknown + self.stream.lines.counters.overlong


_HANDLERS: dict[str, type[_Handler]] = {"a50": _A50Handler, "pd0": _Pd0Handler, "pd6": _Pd6Handler}


# --- the driver -------------------------------------------------------------------------------


class DvlDriver:
    """One DVL: the link and its reconnect rules (drivers.loop), the protocol handler, publishing."""

    component = COMPONENT

    def __init__(
        self,
        config: OasisConfig,
        publish: Publish,
        clock: Clock,
        *,
        connect_timeout_s: float = 3.0,
        poll_s: float = 0.1,
        startup_commands: list[tuple[str, dict | None]] | None = None,
    ) -> None:
        self.cfg = cfg = config.dvl
        if cfg.kind not in _HANDLERS:
            raise ValueError(f"dvl.kind {cfg.kind!r} has no driver (expected one of {sorted(_HANDLERS)})")
        self.body_R_dvl = RigidTransform.from_config(config.frames.body_T_dvl).R
        self.clock = clock
        self.connect_timeout_s = connect_timeout_s
        self.poll_s = poll_s
        self.counters = DvlCounters()
        inputs = ("dvl/velocity", "dvl/dead_reckoning") if cfg.kind == "a50" else ("dvl/velocity",)
        self.health = HealthTracker(COMPONENT, inputs)
        self.loop = DriverLoop(
            "dvl",
            self,
            self._published(publish),
            clock,
            reconnect_max_s=cfg.reconnect_max_s,
            data_timeout_s=cfg.data_timeout_s,
            counters=self.counters,
            health=self.health,
            logger=log,
        )
        self.tracker = a50.CommandTracker()
        self.handler = _HANDLERS[cfg.kind](self)
        self.startup_commands = list(startup_commands or [])
        self.last_velocity_mono: float | None = None
        self.last_valid_mono: float | None = None
        self._link: TcpLink | _SerialLink | None = None
        self._write_lock = threading.Lock()

    @property
    def connected(self) -> bool:
        return self.loop.connected

    @property
    def target(self) -> str:
        return f"{self.cfg.address}:{self.cfg.port}" if self.cfg.kind == "a50" else self.cfg.serial_port

    # commands (A50) ------------------------------------------------------------------------
    def send_command(self, name: str, parameters: dict | None = None) -> a50.PendingCommand:
        """Queue-free send of an A50 command; the returned handle waits for its response."""
        if self.cfg.kind != "a50":
            raise RuntimeError("commands exist only for the A50 JSON API")
        data = a50.encode_command(name, parameters)
        pending = self.tracker.add(name)
        link = self._link
        try:
            if link is None:
                raise ConnectionError("not connected")
            with self._write_lock:
                link.write(data)
        except (OSError, ConnectionError) as exc:
            self.loop.note(f"sending {name} failed: {exc}")
            self.tracker.discard(pending, a50.Response(name, False, f"not sent: {exc}"))
        return pending

    def command(self, name: str, parameters: dict | None = None, timeout_s: float = 5.0) -> a50.Response | None:
        """Send an A50 command and wait for its response (None on timeout). ``calibrate_gyro`` takes up to 15 s."""
        return self.send_command(name, parameters).wait(timeout_s)

    # main loop -----------------------------------------------------------------------------
    def run(self, stop: threading.Event) -> None:
        """Run until ``stop`` is set. Device faults are counted and logged, never raised."""
        self.loop.run(stop)

    # the Device of drivers.loop ------------------------------------------------------------
    def connect(self, stop: threading.Event) -> TcpLink | _SerialLink:
        if self.cfg.kind == "a50":
            return TcpLink(
                self.cfg.address,
                self.cfg.port,
                connect_timeout_s=self.connect_timeout_s,
                poll_s=self.poll_s,
                recv_bytes=RECV_BYTES,
                peer="the DVL",
            )
        return _SerialLink(self.cfg.serial_port, self.cfg.baudrate, self.poll_s)

    def on_connect(self, link: TcpLink | _SerialLink) -> None:
        self.handler.reset()
        self._link = link
        for name, params in self.startup_commands:
            self.send_command(name, params)

    def on_disconnect(self) -> None:
        self._link = None
        self.tracker.fail_all()

    def check(self, now: float) -> str | None:
        self.tracker.expire(30.0)
        return None

    def feed(self, data: bytes, rx_ns: int) -> list[tuple[str, Any]]:
        return self.handler.feed(data, rx_ns)

    def _published(self, publish: Publish) -> Publish:
        """``publish`` that also keeps the velocity counts and ages health needs."""

        def publish_and_count(stream_name: str, msg: Any) -> None:
            publish(stream_name, msg)
            now = time.monotonic()
            if stream_name == "dvl/velocity":
                self.counters.velocities += 1
                self.last_velocity_mono = now
                if msg.valid:
                    self.last_valid_mono = now
                else:
                    self.counters.lock_lost += 1
            else:
                self.counters.dead_reckoning += 1

        return publish_and_count

    # health --------------------------------------------------------------------------------
    def health_status(self) -> tuple[int, str]:
        link = self.loop.link_status()
        if link is not None:
            return link
        now = time.monotonic()
        if self.last_velocity_mono is None or now - self.last_velocity_mono > 2.0:
            return HEALTH_DEGRADED, f"connected to {self.target}, no velocity for 2 s"
        if self.last_valid_mono is None or now - self.last_valid_mono > 2.0:
            return HEALTH_DEGRADED, "no bottom lock"
        return HEALTH_OK, f"bottom lock ({self.counters.velocities} solutions)"

    def failed_count(self) -> int:
        return self.counters.errors + self.handler.failed_count()


# --- `oasis driver dvl` -----------------------------------------------------------------------


def _parse_send(text: str) -> tuple[str, dict | None]:
    name, _, params = text.partition("=")
    if not params:
        return name.strip(), None
    value = json.loads(params)
    if not isinstance(value, dict):
        raise argparse.ArgumentTypeError(f"{text!r}: parameters must be a JSON object")
    return name.strip(), value


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--send",
        action="append",
        default=[],
        metavar="COMMAND[=JSON]",
        type=_parse_send,
        help="A50 command sent after every connect, e.g. --send reset_dead_reckoning or "
        "--send 'set_config={\"dark_mode_enabled\": true}' (repeatable)",
    )


def run_driver(config: Any, bus: Any, stop: threading.Event, args: argparse.Namespace | None = None) -> int:
    """Run on ``bus`` until ``stop``; publishes dvl/velocity (+ dvl/dead_reckoning) and health at 1 Hz."""
    if config.dvl.kind == "none":
        log.error("dvl.kind is 'none': nothing to run")
        return 2
    driver = DvlDriver(
        config,
        bus_publish(bus, ("dvl/velocity", "dvl/dead_reckoning")),
        bus.clock,
        startup_commands=list(getattr(args, "send", []) or []),
    )
    return serve(driver, bus, stop)
