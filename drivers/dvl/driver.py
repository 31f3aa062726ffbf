"""The DVL driver: ``dvl.kind`` a50 over TCP, or Teledyne pd0/pd6 over serial; publishes ``dvl/velocity``.

    driver = DvlDriver(config, publish=lambda stream, msg: ..., clock=bus.clock)
    driver.run(stop_event)       # blocks until stop_event; device faults are counted, never raised
    driver.command("reset_dead_reckoning")   # A50 only: sends and waits for the matching response

Links: the A50 is a TCP server on ``dvl.address:dvl.port`` (newline JSON, docs/protocols.md 2.1);
Teledyne units are read with pyserial's ``serial_for_url(dvl.serial_port, dvl.baudrate)``, so
``/dev/ttyUSB0``, ``socket://host:port`` (e.g. an A50's PD6 port 1037) and ``loop://`` work.
A link is dropped and re-opened (exponential backoff 0.5 s .. ``dvl.reconnect_max_s``) when the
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
import socket
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from drivers.dvl import a50, pd0, pd6
from drivers.dvl.velocity import Solution, dead_reckoning_msg, dvl_velocity_msg
from onboard.frames import RigidTransform

log = logging.getLogger("oasis.driver.dvl")

HELP = "DVL: Water Linked A50 (TCP JSON) or Teledyne PD0/PD6 (serial); publishes dvl/velocity"
COMPONENT = "driver_dvl"
BACKOFF_START_S = 0.5
LOG_EVERY_S = 5.0
RECV_BYTES = 65536
DR_MAX_AGE_NS = 2_000_000_000  # a dead-reckoning stamp further back than this is not believed

Publish = Callable[[str, Any], None]


@dataclass
class DvlCounters:
    """Link and decode counts (monotonic), exposed for health and tests."""

    connects: int = 0
    connect_failures: int = 0
    disconnects: int = 0
    data_timeouts: int = 0
    bytes_received: int = 0
    velocities: int = 0  # published, valid or not
    lock_lost: int = 0  # published with valid = false
    dead_reckoning: int = 0
    responses: int = 0
    decode_failures: int = 0  # ensembles/lines that failed after framing
    skipped: int = 0  # decoded but not publishable (water track, earth frame, no bottom track)
    publish_failures: int = 0
    high_temperature: int = 0
    last_error: str = ""


# --- links ------------------------------------------------------------------------------------


class _TcpLink:
    def __init__(self, host: str, port: int, timeout_s: float, poll_s: float) -> None:
        self.sock = socket.create_connection((host, port), timeout=timeout_s)
        self.sock.settimeout(poll_s)
        self.name = f"{host}:{port}"

    def read(self) -> bytes | None:
        """Bytes, None on a poll timeout; raises ConnectionError when the peer closed."""
        try:
            data = self.sock.recv(RECV_BYTES)
        except TimeoutError:
            return None
        if not data:
            raise ConnectionError("the DVL closed the connection")
        return data

    def write(self, data: bytes) -> None:
        self.sock.sendall(data)

    def close(self) -> None:
        try:
            self.sock.close()
        except OSError:
            pass


class _SerialLink:
    def __init__(self, url: str, baudrate: int, poll_s: float) -> None:
        import serial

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
        msg = dvl_velocity_msg(sol, stamp_ns, self.source, d.body_R_dvl, default_sigma_mps=d.cfg.velocity_sigma_mps,
                               lost_sigma_mps=d.cfg.lost_sigma_mps)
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
                    self.d.note("A50 reports high temperature: thermal shutdown is imminent")
                if m.water_track:
                    c.skipped += 1
                    if not self._warned_water:
                        self._warned_water = True
                        log.warning("A50 is water tracking (range_mode wt): not bottom-track, not published")
                    continue
                stamp = a50.velocity_stamp_ns(m, rx_ns, self.clock)
                out.append(self.velocity(Solution(m.velocity, m.velocity_valid, m.covariance_matrix(), m.fom,
                                                  m.altitude_m), stamp))
            elif isinstance(m, a50.DeadReckoningReport):
                # ts is on the DVL clock, mapped with the offset learnt from the velocity reports; a ts on
                # another time base (firmware without time sync reports seconds since boot) -> reception
                stamp = self.clock.to_bus_ns(int(m.ts_s * 1e9), rx_ns)
                if not rx_ns - DR_MAX_AGE_NS <= stamp <= rx_ns:
                    stamp = rx_ns
                out.append(("dvl/dead_reckoning", dead_reckoning_msg(m.x, m.y, m.z, m.roll_deg, m.pitch_deg, m.yaw_deg,
                                                                     m.std_m, stamp)))
            else:
                c.responses += 1
                self.d.tracker.resolve(m)
                if not m.success:
                    self.d.note(f"A50 command {m.response_to} failed: {m.error_message}")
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
                self.d.note(f"PD0 ensemble rejected: {exc}")
                continue
            sol = pd0.bottom_track_solution(ens)
            if sol is None or sol.reason in ("earth coordinates are not converted", "unknown beam angle"):
                c.skipped += 1
                why = "no bottom-track block" if sol is None else sol.reason
                if why not in self._warned:
                    self._warned.add(why)
                    log.warning("PD0 ensembles not usable: %s (configure bottom tracking in beam/instrument/ship "
                                "coordinates)", why)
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
    """One DVL: the link and its reconnect rules, the protocol handler, publishing."""

    def __init__(self, config: Any, publish: Publish, clock: Any, *, connect_timeout_s: float = 3.0,
                 poll_s: float = 0.1, startup_commands: list[tuple[str, dict | None]] | None = None) -> None:
        self.cfg = config.dvl
        if self.cfg.kind not in _HANDLERS:
            raise ValueError(f"dvl.kind {self.cfg.kind!r} has no driver (expected one of {sorted(_HANDLERS)})")
        self.body_R_dvl = RigidTransform.from_config(config.frames.body_T_dvl).R
        self.publish = publish
        self.clock = clock
        self.connect_timeout_s = connect_timeout_s
        self.poll_s = poll_s
        self.counters = DvlCounters()
        self.tracker = a50.CommandTracker()
        self.handler = _HANDLERS[self.cfg.kind](self)
        self.startup_commands = list(startup_commands or [])
        self.connected = False
        self.last_velocity_mono: float | None = None
        self.last_valid_mono: float | None = None
        self._link: _TcpLink | _SerialLink | None = None
        self._write_lock = threading.Lock()
        self._last_log = 0.0

    @property
    def link_name(self) -> str:
        return f"{self.cfg.address}:{self.cfg.port}" if self.cfg.kind == "a50" else self.cfg.serial_port

    def _open(self) -> _TcpLink | _SerialLink:
        if self.cfg.kind == "a50":
            return _TcpLink(self.cfg.address, self.cfg.port, self.connect_timeout_s, self.poll_s)
        return _SerialLink(self.cfg.serial_port, self.cfg.baudrate, self.poll_s)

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
            self.note(f"sending {name} failed: {exc}")
            self.tracker.discard(pending, a50.Response(name, False, f"not sent: {exc}"))
        return pending

    def command(self, name: str, parameters: dict | None = None, timeout_s: float = 5.0) -> a50.Response | None:
        """Send an A50 command and wait for its response (None on timeout). ``calibrate_gyro`` takes up to 15 s."""
        return self.send_command(name, parameters).wait(timeout_s)

    # main loop -----------------------------------------------------------------------------
    def run(self, stop: threading.Event) -> None:
        """Run until ``stop`` is set. Device faults are counted and logged, never raised."""
        backoff = BACKOFF_START_S
        while not stop.is_set():
            try:
                link = self._open()
            except Exception as exc:  # OSError, serial.SerialException, bad URL ...
                self.counters.connect_failures += 1
                self.note(f"cannot open DVL link {self.link_name}: {exc}; retry in {backoff:.1f} s")
                stop.wait(backoff)
                backoff = min(backoff * 2, self.cfg.reconnect_max_s)
                continue
            self.counters.connects += 1
            log.info("DVL link %s open (%s)", link.name, self.cfg.kind)
            got = False
            try:
                got = self._session(link, stop)
            finally:
                self.connected = False
                self._link = None
                link.close()
                self.tracker.fail_all()
            if stop.is_set():
                break
            self.counters.disconnects += 1
            if got:
                backoff = BACKOFF_START_S
            stop.wait(backoff)
            backoff = min(backoff * 2, self.cfg.reconnect_max_s)

    def _session(self, link: _TcpLink | _SerialLink, stop: threading.Event) -> bool:
        self.handler.reset()
        self._link = link
        self.connected = True
        for name, params in self.startup_commands:
            self.send_command(name, params)
        got = False
        last = time.monotonic()
        while not stop.is_set():
            try:
                data = link.read()
            except (OSError, ConnectionError) as exc:
                self.note(f"DVL link {link.name}: {exc}")
                return got
            now = time.monotonic()
            if data:
                got = True
                last = now
                self.counters.bytes_received += len(data)
                self._handle(data, self.clock.now_ns())
            elif now - last > self.cfg.data_timeout_s:
                self.counters.data_timeouts += 1
                self.note(f"no bytes from the DVL for {now - last:.1f} s")
                return got
            self.tracker.expire(30.0)
        return got

    def _handle(self, data: bytes, rx_ns: int) -> None:
        try:
            outputs = self.handler.feed(data, rx_ns)
        except Exception as exc:  # a parser bug must not take the driver down
            self.counters.decode_failures += 1
            self.note(f"DVL decode error: {exc.__class__.__name__}: {exc}")
            log.debug("DVL decode error", exc_info=True)
            return
        for stream_name, msg in outputs:
            try:
                self.publish(stream_name, msg)
            except Exception as exc:
                self.counters.publish_failures += 1
                self.note(f"publish {stream_name} failed: {exc.__class__.__name__}: {exc}")
                continue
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

    def note(self, message: str) -> None:
        self.counters.last_error = message
        now = time.monotonic()
        if now - self._last_log >= LOG_EVERY_S:
            self._last_log = now
            log.warning(message)

    # health --------------------------------------------------------------------------------
    def health_status(self) -> tuple[int, str]:
        from onboard.runtime import HEALTH_DEGRADED, HEALTH_OK, HEALTH_STARTING

        now = time.monotonic()
        if not self.connected:
            if self.counters.connects == 0:
                return HEALTH_STARTING, f"opening {self.link_name}"
            return HEALTH_DEGRADED, f"link lost, reconnecting ({self.counters.disconnects} drops)"
        if self.last_velocity_mono is None or now - self.last_velocity_mono > 2.0:
            return HEALTH_DEGRADED, f"connected to {self.link_name}, no velocity for 2 s"
        if self.last_valid_mono is None or now - self.last_valid_mono > 2.0:
            return HEALTH_DEGRADED, "no bottom lock"
        return HEALTH_OK, f"bottom lock ({self.counters.velocities} solutions)"

    def failed_count(self) -> int:
        return self.counters.decode_failures + self.handler.failed_count()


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
    p.add_argument("--send", action="append", default=[], metavar="COMMAND[=JSON]", type=_parse_send,
                   help="A50 command sent after every connect, e.g. --send reset_dead_reckoning or "
                        "--send 'set_config={\"dark_mode_enabled\": true}' (repeatable)")


def run_driver(config: Any, bus: Any, stop: threading.Event, args: argparse.Namespace | None = None) -> int:
    """Run on ``bus`` until ``stop``; publishes dvl/velocity (+ dvl/dead_reckoning) and health at 1 Hz."""
    from onboard.runtime import HealthTracker

    if config.dvl.kind == "none":
        log.error("dvl.kind is 'none': nothing to run")
        return 2
    pubs = {"dvl/velocity": bus.publisher("dvl/velocity"), "dvl/dead_reckoning": bus.publisher("dvl/dead_reckoning")}
    health_pub = bus.publisher("health/{component}", component=COMPONENT)
    inputs = ("dvl/velocity", "dvl/dead_reckoning") if config.dvl.kind == "a50" else ("dvl/velocity",)
    health = HealthTracker(COMPONENT, inputs)

    def publish(stream_name: str, msg: Any) -> None:
        pubs[stream_name].put(msg)
        health.arrived(stream_name, time.monotonic())
        health.processed += 1

    driver = DvlDriver(config, publish, bus.clock, startup_commands=list(getattr(args, "send", []) or []))
    worker = threading.Thread(target=driver.run, args=(stop,), name="dvl-driver", daemon=True)
    worker.start()
    while not stop.wait(1.0):
        health.state, health.status = driver.health_status()
        health.failed = driver.failed_count()
        health.last_error = driver.counters.last_error
        try:
            health_pub.put(health.message(bus.clock.now_ns(), time.monotonic()))
        except Exception as exc:
            log.warning("health publish failed: %s", exc)
    worker.join(5.0)
    return 0
