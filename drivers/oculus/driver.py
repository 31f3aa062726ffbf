"""The Oculus driver: discover, connect, configure, frame, decode, publish ``sonar/ping``.

    driver = OculusDriver(config.sonar, publish=bus.publisher("sonar/ping").put, clock=bus.clock)
    driver.run(stop_event)          # blocks until stop_event is set; never raises on device faults

Sequence (docs/protocols.md 1.1): a :class:`StatusListener` reads the UDP status broadcast
(port ``sonar.status_port``); the sonar address is ``sonar.address`` or, when empty, the source
address of the first valid status datagram. The driver connects TCP ``sonar.tcp_port``, sends
the simple-fire message built from ``[sonar]`` (v2 by default), then reads the stream through
:class:`~drivers.oculus.protocol.OculusFramer` and publishes every simple ping result.

Reconnect rules: the link is dropped and re-dialled (exponential backoff 0.5 s ..
``sonar.reconnect_max_s``) when the sonar closes it, on a socket error, after
``sonar.data_timeout_s`` without TCP bytes, or after ``sonar.status_timeout_s`` without a
status datagram (that rule applies once a status has been seen from the sonar, so a sonar on
a configured address whose broadcasts do not reach us is judged by its data alone). The fire
message is re-sent after every connect and whenever :meth:`OculusDriver.update_config` is
called. Dummy messages (``0xFF``, sent e.g. in standby, ping rate 5) count as link activity.

Time stamps: a ping is stamped with the bus clock at the reception of the TCP chunk that
carried the first byte of its message. The sonar's own ``pingStartTime`` is on its power-up
clock with no sync to ours, so it is not used. The stamp is therefore never earlier than the
ping and late by the two-way travel time (2R/c: 3 ms at 2 m, 0.16 s at 120 m) plus the sonar's
processing; stamping at the first byte keeps the transfer of a large image (~15 ms for 180 kB
at 100 Mbit/s) out of it. Fusion pairs camera and sonar within ``fusion.max_skew_s``.
"""

from __future__ import annotations

import argparse
import logging
import socket
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from drivers.oculus import protocol as proto
from onboard.config import SonarConfig

log = logging.getLogger("oasis.driver.oculus")

HELP = "Oculus M750d/M1200d multibeam sonar: UDP discovery, TCP 52100, publishes sonar/ping"
COMPONENT = "driver_oculus"
RECV_BYTES = 256 * 1024
BACKOFF_START_S = 0.5
LOG_EVERY_S = 5.0


@dataclass
class OculusCounters:
    """Link and decode counts (monotonic), exposed for health and tests."""

    pings: int = 0
    dummies: int = 0
    other_messages: int = 0
    decode_failures: int = 0
    publish_failures: int = 0
    bytes_received: int = 0
    status_received: int = 0
    status_invalid: int = 0
    status_ignored: int = 0  # valid status datagrams from another sonar
    connects: int = 0
    connect_failures: int = 0
    disconnects: int = 0  # sessions that ended without a stop request
    data_timeouts: int = 0
    status_timeouts: int = 0
    fire_sent: int = 0
    last_error: str = ""


class StatusListener:
    """Receives the sonar's UDP status broadcast on a background thread.

    ``bind_host`` "" listens on every interface (needed for broadcasts); tests use 127.0.0.1.
    Once ``expect_address`` is set (or the first valid status picks it), status from other
    addresses is counted and ignored.
    """

    def __init__(self, port: int, bind_host: str = "", expect_address: str = "",
                 counters: OculusCounters | None = None) -> None:
        self.port = port
        self.bind_host = bind_host
        self.expect_address = expect_address
        self.counters = counters or OculusCounters()
        self.latest: proto.StatusMessage | None = None
        self.source_address = ""
        self.last_status_mono: float | None = None
        self.other_sonars: set[str] = set()  # addresses whose valid status was ignored
        self.found = threading.Event()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._sock: socket.socket | None = None
        self._last_log = 0.0

    def start(self) -> StatusListener:
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_BROADCAST, 1)
        except OSError:
            pass
        sock.bind((self.bind_host, self.port))
        sock.settimeout(0.2)
        self._sock = sock
        self._thread = threading.Thread(target=self._loop, name="oculus-status", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(2.0)
        if self._sock is not None:
            self._sock.close()

    def _loop(self) -> None:
        assert self._sock is not None
        while not self._stop.is_set():
            try:
                data, (addr, _port) = self._sock.recvfrom(4096)
            except TimeoutError:
                continue
            except OSError as exc:
                if self._stop.is_set():
                    return
                self._note(f"status socket error: {exc}")
                time.sleep(0.2)
                continue
            self.handle(data, addr)

    def handle(self, data: bytes, addr: str) -> proto.StatusMessage | None:
        """Process one datagram (public for tests); never raises."""
        try:
            status = proto.decode_status(data)
        except proto.ProtocolError as exc:
            self.counters.status_invalid += 1
            self._note(f"invalid status datagram from {addr}: {exc}")
            return None
        if self.expect_address and addr != self.expect_address:
            self.counters.status_ignored += 1
            if addr not in self.other_sonars:  # a second sonar (or a spoofer) answers: say so once per address
                self.other_sonars.add(addr)
                log.warning("a second sonar answers from %s; ignoring it and using %s (sonar.address pins one)",
                            addr, self.expect_address)
            return None
        if not self.expect_address:
            self.expect_address = addr
            if status.ip_address not in (addr, "0.0.0.0"):
                log.info("sonar at %s reports ipAddr %s; using the datagram source", addr, status.ip_address)
        self.counters.status_received += 1
        self.latest = status
        self.source_address = addr
        self.last_status_mono = time.monotonic()
        if status.over_temperature_shutdown:
            self._note("sonar reports over-temperature shutdown: pings stopped")
        elif status.high_temperature:
            self._note("sonar reports high temperature")
        self.found.set()
        return status

    def forget(self) -> None:
        """Drop the discovered sonar (it stopped broadcasting): the next status picks one afresh."""
        self.found.clear()
        self.expect_address = ""
        self.last_status_mono = None

    def _note(self, message: str) -> None:
        self.counters.last_error = message
        now = time.monotonic()
        if now - self._last_log >= LOG_EVERY_S:
            self._last_log = now
            log.warning(message)


class OculusDriver:
    """One sonar: discovery, the TCP session and its reconnect rules, decode and publish."""

    def __init__(self, cfg: SonarConfig, publish: Callable[[Any], None], clock: Any, *,
                 status_bind: str = "", connect_timeout_s: float = 3.0, poll_s: float = 0.1,
                 max_payload: int = proto.DEFAULT_MAX_PAYLOAD) -> None:
        self.cfg = cfg
        self.publish = publish
        self.clock = clock
        self.status_bind = status_bind
        self.connect_timeout_s = connect_timeout_s
        self.poll_s = poll_s
        self.counters = OculusCounters()
        self.framer = proto.OculusFramer(max_payload)
        self.listener = StatusListener(cfg.status_port, status_bind, cfg.address, self.counters)
        self.connected = False
        self.address = cfg.address
        self.last_ping_mono: float | None = None
        self.last_data_mono: float | None = None
        self._fire = proto.FireConfig.from_config(cfg)
        self._resend = threading.Event()
        self._last_log = 0.0
        self._warned_model = False
        self._check_range()

    # configuration -----------------------------------------------------------------------
    @property
    def fire(self) -> proto.FireConfig:
        return self._fire

    def update_config(self, cfg: SonarConfig) -> None:
        """New acoustic settings: the fire message is sent again on the live link."""
        self.cfg = cfg
        self._fire = proto.FireConfig.from_config(cfg)
        self._check_range()
        self._resend.set()

    def _check_range(self) -> None:
        geo = proto.geometry(self.cfg.model, self.cfg.frequency_mode)
        if geo is not None and self.cfg.range_m > geo.max_range_m:
            log.warning("sonar.range_m %.1f m exceeds the %s maximum of %.0f m in mode %d; the sonar will clamp it",
                        self.cfg.range_m, self.cfg.model, geo.max_range_m, self.cfg.frequency_mode)

    @property
    def model(self) -> str:
        """Model family for apertures: from the status part number when known, else the config."""
        status = self.listener.latest
        family = proto.model_family(status.model) if status is not None and status.model else None
        if family is None:
            return self.cfg.model
        if family != self.cfg.model and not self._warned_model:
            self._warned_model = True
            log.warning("sonar reports part number %d (%s) but sonar.model is %s; using %s",
                        status.part_number, status.model, self.cfg.model, family)
        return family

    # main loop -----------------------------------------------------------------------------
    def run(self, stop: threading.Event) -> None:
        """Run until ``stop`` is set. Device faults are counted and logged, never raised."""
        try:
            self.listener.start()
        except OSError as exc:
            self._note(f"cannot listen for status on UDP {self.cfg.status_port}: {exc}")
            if not self.cfg.address:
                log.error("no sonar.address configured and no status listener: cannot find the sonar")
                return
        backoff = BACKOFF_START_S
        try:
            while not stop.is_set():
                host = self._target(stop)
                if host is None:
                    break
                try:
                    sock = socket.create_connection((host, self.cfg.tcp_port), timeout=self.connect_timeout_s)
                except OSError as exc:
                    self.counters.connect_failures += 1
                    self._note(f"connect to {host}:{self.cfg.tcp_port} failed: {exc}; retry in {backoff:.1f} s")
                    stop.wait(backoff)
                    backoff = min(backoff * 2, self.cfg.reconnect_max_s)
                    continue
                self.counters.connects += 1
                log.info("connected to Oculus at %s:%d", host, self.cfg.tcp_port)
                try:
                    got_data = self._session(sock, stop)
                finally:
                    self.connected = False
                    try:
                        sock.close()
                    except OSError:
                        pass
                if stop.is_set():
                    break
                self.counters.disconnects += 1
                if got_data:
                    backoff = BACKOFF_START_S
                log.info("reconnecting to the sonar in %.1f s", backoff)
                stop.wait(backoff)
                backoff = min(backoff * 2, self.cfg.reconnect_max_s)
        finally:
            self.listener.stop()

    def _target(self, stop: threading.Event) -> str | None:
        if self.cfg.address:
            return self.cfg.address
        if not self.listener.found.is_set():
            log.info("waiting for an Oculus status broadcast on UDP port %d", self.cfg.status_port)
        while not stop.is_set():
            if self.listener.found.wait(0.1):
                self.address = self.listener.source_address
                return self.address
        return None

    def _send_fire(self, sock: socket.socket) -> None:
        status = self.listener.latest
        dst = status.header.src_device_id if status is not None else 0
        sock.sendall(proto.encode_fire(self._fire, dst))
        self.counters.fire_sent += 1

    def _session(self, sock: socket.socket, stop: threading.Event) -> bool:
        """One TCP session; returns whether any data arrived. Ends on close, error or timeout."""
        self.framer.reset()
        got_data = False
        t_connect = time.monotonic()
        last_data = t_connect
        try:
            self._resend.clear()
            self._send_fire(sock)
            sock.settimeout(self.poll_s)
        except OSError as exc:
            self._note(f"sending the fire message failed: {exc}")
            return False
        self.connected = True
        while not stop.is_set():
            if self._resend.is_set():
                self._resend.clear()
                try:
                    self._send_fire(sock)
                except OSError as exc:
                    self._note(f"re-sending the fire message failed: {exc}")
                    return got_data
            try:
                chunk: bytes | None = sock.recv(RECV_BYTES)
            except TimeoutError:
                chunk = None
            except OSError as exc:
                self._note(f"sonar link error: {exc}")
                return got_data
            now = time.monotonic()
            if chunk == b"":
                self._note("the sonar closed the connection")
                return got_data
            if chunk:
                got_data = True
                last_data = self.last_data_mono = now
                self.counters.bytes_received += len(chunk)
                for frame in self.framer.feed(chunk, self.clock.now_ns()):
                    self._handle(frame)
            if now - last_data > self.cfg.data_timeout_s:
                self.counters.data_timeouts += 1
                self._note(f"no TCP data for {now - last_data:.1f} s")
                return got_data
            last_status = self.listener.last_status_mono
            if last_status is not None and now - max(last_status, t_connect) > self.cfg.status_timeout_s:
                self.counters.status_timeouts += 1
                self._note(f"no status broadcast for {now - last_status:.1f} s")
                if not self.cfg.address:
                    self.listener.forget()  # rediscover: the sonar may come back elsewhere
                return got_data
        return got_data

    def _handle(self, frame: proto.Frame) -> None:
        msg_id = frame.header.msg_id
        if msg_id == proto.MessageId.SIMPLE_PING_RESULT:
            try:
                ping = proto.decode_simple_ping(frame.data)
                msg = proto.to_sonar_ping(ping, frame.t_ns, self.model)
            except Exception as exc:  # malformed ping: count, log, skip
                self.counters.decode_failures += 1
                self._note(f"ping decode failed: {exc.__class__.__name__}: {exc}")
                return
            try:
                self.publish(msg)
            except Exception as exc:
                self.counters.publish_failures += 1
                self._note(f"publish failed: {exc.__class__.__name__}: {exc}")
                return
            self.counters.pings += 1
            self.last_ping_mono = time.monotonic()
        elif msg_id == proto.MessageId.DUMMY:
            self.counters.dummies += 1
        else:
            self.counters.other_messages += 1

    def _note(self, message: str) -> None:
        self.counters.last_error = message
        now = time.monotonic()
        if now - self._last_log >= LOG_EVERY_S:
            self._last_log = now
            log.warning(message)

    # health --------------------------------------------------------------------------------
    def health_status(self) -> tuple[int, str]:
        """(state, one line) per onboard.runtime: OK pinging, DEGRADED standby/lost, STARTING."""
        from onboard.runtime import HEALTH_DEGRADED, HEALTH_OK, HEALTH_STARTING

        now = time.monotonic()
        if not self.connected:
            if self.counters.connects == 0:
                where = self.address or "discovering"
                return HEALTH_STARTING, f"not connected yet ({where})"
            return HEALTH_DEGRADED, f"link lost, reconnecting ({self.counters.disconnects} drops)"
        if self.last_ping_mono is not None and now - self.last_ping_mono < 2.0:
            return HEALTH_OK, f"pinging at {self.address} ({self.counters.pings} pings)"
        if self._fire.ping_rate == proto.PING_RATE_STANDBY:
            return HEALTH_OK, f"standby at {self.address} (ping rate 5), {self.counters.dummies} keep-alives"
        return HEALTH_DEGRADED, f"connected to {self.address} but no pings for 2 s"

    def failed_count(self) -> int:
        f = self.framer.counters
        return (self.counters.decode_failures + self.counters.status_invalid + f.bad_headers + f.oversize
                + f.invalid)


# --- `oasis driver oculus` ---------------------------------------------------------------------


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--status-bind", default="", metavar="HOST",
                   help="address to listen on for the UDP status broadcast (default: every interface)")


def run_driver(config: Any, bus: Any, stop: threading.Event, args: argparse.Namespace | None = None) -> int:
    """Run the driver on ``bus`` until ``stop``; publishes ``sonar/ping`` and health at 1 Hz."""
    from onboard.runtime import HealthTracker

    pub = bus.publisher("sonar/ping")
    health_pub = bus.publisher("health/{component}", component=COMPONENT)
    health = HealthTracker(COMPONENT, ("sonar/ping",))

    def publish(msg: Any) -> None:
        pub.put(msg)
        health.arrived("sonar/ping", time.monotonic())
        health.processed += 1

    driver = OculusDriver(config.sonar, publish, bus.clock, status_bind=getattr(args, "status_bind", "") or "")
    worker = threading.Thread(target=driver.run, args=(stop,), name="oculus-driver", daemon=True)
    worker.start()
    while not stop.wait(1.0):
        if not worker.is_alive():
            return 1
        health.state, health.status = driver.health_status()
        health.failed = driver.failed_count()
        health.last_error = driver.counters.last_error
        try:
            health_pub.put(health.message(bus.clock.now_ns(), time.monotonic()))
        except Exception as exc:  # the bus going away must not kill the driver
            log.warning("health publish failed: %s", exc)
    worker.join(5.0)
    return 0
