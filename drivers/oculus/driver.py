"""The Oculus driver: discover, connect, configure, frame, decode, publish ``sonar/ping``.

    driver = OculusDriver(config, publish, clock)   # publish(stream, msg): "sonar/ping"
    driver.run(stop_event)          # blocks until stop_event is set; never raises on device faults

Sequence (docs/protocols.md 1.1): a :class:`StatusListener` reads the UDP status broadcast
(port ``sonar.status_port``); the sonar address is ``sonar.address`` or, when empty, the source
address of the first valid status datagram. The driver connects TCP ``sonar.tcp_port``, sends
the simple-fire message built from ``[sonar]`` (v2 by default), then reads the stream through
:class:`~drivers.oculus.protocol.OculusFramer` and publishes every simple ping result.

Reconnect rules (the loop of :mod:`drivers.loop`): the link is dropped and re-dialled (exponential
backoff with jitter, 0.5 s .. ``sonar.reconnect_max_s``) when the sonar closes it, on a socket error, after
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
from dataclasses import dataclass
from typing import Any

from drivers.loop import DriverLoop, LoopCounters, Publish, TcpLink, bus_publish, serve
from drivers.oculus import protocol as proto
from onboard.clock import Clock
from onboard.config import OasisConfig
from onboard.runtime import HEALTH_DEGRADED, HEALTH_OK, HealthTracker

log = logging.getLogger("oasis.driver.oculus")

HELP = "Oculus M750d/M1200d multibeam sonar: UDP discovery, TCP 52100, publishes sonar/ping"
COMPONENT = "driver_oculus"
RECV_BYTES = 256 * 1024
LOG_EVERY_S = 5.0


@dataclass
class OculusCounters(LoopCounters):
    """Link counts (drivers.loop) plus the sonar's own (monotonic), exposed for health and tests."""

    pings: int = 0
    dummies: int = 0
    other_messages: int = 0
    decode_failures: int = 0  # pings that failed after framing (also in ``errors``)
    status_received: int = 0
    status_invalid: int = 0
    status_ignored: int = 0  # valid status datagrams from another sonar
    status_timeouts: int = 0
    fire_sent: int = 0


class StatusListener:
    """Receives the sonar's UDP status broadcast on a background thread.

    ``bind_host`` "" listens on every interface (needed for broadcasts); tests use 127.0.0.1.
    Once ``expect_address`` is set (or the first valid status picks it), status from other
    addresses is counted and ignored.
    """

    def __init__(
        self, port: int, bind_host: str = "", expect_address: str = "", counters: OculusCounters | None = None
    ) -> None:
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
                log.warning(
                    "a second sonar answers from %s; ignoring it and using %s (sonar.address pins one)",
                    addr,
                    self.expect_address,
                )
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
    """One sonar: discovery, the TCP session and its reconnect rules (drivers.loop), decode and publish."""

    component = COMPONENT

    def __init__(
        self,
        config: OasisConfig,
        publish: Publish,
        clock: Clock,
        *,
        status_bind: str = "",
        connect_timeout_s: float = 3.0,
        poll_s: float = 0.1,
        max_payload: int = proto.DEFAULT_MAX_PAYLOAD,
    ) -> None:
        self.cfg = cfg = config.sonar
        self.clock = clock
        self.status_bind = status_bind
        self.connect_timeout_s = connect_timeout_s
        self.poll_s = poll_s
        self.counters = OculusCounters()
        self.health = HealthTracker(COMPONENT, ("sonar/ping",))
        self.loop = DriverLoop(
            "oculus",
            self,
            publish,
            clock,
            reconnect_max_s=cfg.reconnect_max_s,
            data_timeout_s=cfg.data_timeout_s,
            counters=self.counters,
            health=self.health,
            logger=log,
        )
        self.framer = proto.OculusFramer(max_payload)
        self.listener = StatusListener(cfg.status_port, status_bind, cfg.address, self.counters)
        self.address = cfg.address
        self.last_ping_mono: float | None = None
        self._fire = proto.FireConfig.from_config(cfg)
        self._resend = threading.Event()
        self._link: TcpLink | None = None
        self._t_connect = 0.0
        self._warned_model = False
        self._check_range()

    # configuration -----------------------------------------------------------------------
    @property
    def fire(self) -> proto.FireConfig:
        return self._fire

    @property
    def connected(self) -> bool:
        return self.loop.connected

    @property
    def target(self) -> str:
        return f"{self.address or '(discovering)'}:{self.cfg.tcp_port}"

    def update_config(self, config: OasisConfig) -> None:
        """New acoustic settings (``config.sonar``): the fire message is sent again on the live link."""
        self.cfg = config.sonar
        self._fire = proto.FireConfig.from_config(self.cfg)
        self._check_range()
        self._resend.set()

    def _check_range(self) -> None:
        geo = proto.geometry(self.cfg.model, self.cfg.frequency_mode)
        if geo is not None and self.cfg.range_m > geo.max_range_m:
            log.warning(
                "sonar.range_m %.1f m exceeds the %s maximum of %.0f m in mode %d; the sonar will clamp it",
                self.cfg.range_m,
                self.cfg.model,
                geo.max_range_m,
                self.cfg.frequency_mode,
            )

    @property
    def model(self) -> str:
        """Model family for apertures: from the status part number when known, else the config."""
        status = self.listener.latest
        family = proto.model_family(status.model) if status is not None and status.model else None
        if family is None:
            return self.cfg.model
        if family != self.cfg.model and not self._warned_model:
            self._warned_model = True
            log.warning(
                "sonar reports part number %d (%s) but sonar.model is %s; using %s",
                status.part_number,
                status.model,
                self.cfg.model,
                family,
            )
        return family

    # main loop -----------------------------------------------------------------------------
    def run(self, stop: threading.Event) -> None:
        """Run until ``stop`` is set. Device faults are counted and logged, never raised."""
        try:
            self.listener.start()
        except OSError as exc:
            self.loop.note(f"cannot listen for status on UDP {self.cfg.status_port}: {exc}")
            if not self.cfg.address:
                log.error("no sonar.address configured and no status listener: cannot find the sonar")
                return
        try:
            self.loop.run(stop)
        finally:
            self.listener.stop()

    # the Device of drivers.loop ------------------------------------------------------------
    def connect(self, stop: threading.Event) -> TcpLink:
        host = self._target(stop)
        if host is None:
            raise ConnectionError("stopped while discovering the sonar")
        return TcpLink(
            host,
            self.cfg.tcp_port,
            connect_timeout_s=self.connect_timeout_s,
            poll_s=self.poll_s,
            recv_bytes=RECV_BYTES,
            peer="the sonar",
        )

    def _target(self, stop: threading.Event) -> str | None:
        if self.cfg.address:
            return self.cfg.address
        if not self.listener.found.is_set():
            log.info("waiting for an Oculus status broadcast on UDP port %d", self.cfg.status_port)
        while not stop.is_set():
            self.loop.beat()
            if self.listener.found.wait(0.1):
                self.address = self.listener.source_address
                return self.address
        return None

    def on_connect(self, link: TcpLink) -> None:
        self.framer.reset()
        self._t_connect = time.monotonic()
        self._resend.clear()
        self._send_fire(link)
        self._link = link

    def on_disconnect(self) -> None:
        self._link = None

    def _send_fire(self, link: TcpLink) -> None:
        status = self.listener.latest
        dst = status.header.src_device_id if status is not None else 0
        link.write(proto.encode_fire(self._fire, dst))
        self.counters.fire_sent += 1

    def check(self, now: float) -> str | None:
        """Re-send the fire message after a config update; drop the link when the status broadcast stopped."""
        if self._resend.is_set() and self._link is not None:
            self._resend.clear()
            try:
                self._send_fire(self._link)
            except OSError as exc:
                return f"re-sending the fire message failed: {exc}"
        last_status = self.listener.last_status_mono
        if last_status is not None and now - max(last_status, self._t_connect) > self.cfg.status_timeout_s:
            self.counters.status_timeouts += 1
            if not self.cfg.address:
                self.listener.forget()  # rediscover: the sonar may come back elsewhere
            return f"no status broadcast for {now - last_status:.1f} s"
        return None

    def feed(self, chunk: bytes, rx_ns: int) -> list[tuple[str, Any]]:
        out: list[tuple[str, Any]] = []
        for frame in self.framer.feed(chunk, rx_ns):
            msg_id = frame.header.msg_id
            if msg_id == proto.MessageId.SIMPLE_PING_RESULT:
                try:
                    ping = proto.decode_simple_ping(frame.data)
                    out.append(("sonar/ping", proto.to_sonar_ping(ping, frame.t_ns, self.model)))
                except Exception as exc:  # malformed ping: count, log, skip
                    self.counters.decode_failures += 1
                    self.loop.skip(f"ping decode failed: {exc.__class__.__name__}: {exc}")
                    continue
                self.counters.pings += 1
                self.last_ping_mono = time.monotonic()
            elif msg_id == proto.MessageId.DUMMY:
                self.counters.dummies += 1
            else:
                self.counters.other_messages += 1
        return out

    # health --------------------------------------------------------------------------------
    def health_status(self) -> tuple[int, str]:
        """(state, one line) per onboard.runtime: OK pinging, DEGRADED standby/lost, STARTING."""
        link = self.loop.link_status()
        if link is not None:
            return link
        now = time.monotonic()
        if self.last_ping_mono is not None and now - self.last_ping_mono < 2.0:
            return HEALTH_OK, f"pinging at {self.address} ({self.counters.pings} pings)"
        if self._fire.ping_rate == proto.PING_RATE_STANDBY:
            return HEALTH_OK, f"standby at {self.address} (ping rate 5), {self.counters.dummies} keep-alives"
        return HEALTH_DEGRADED, f"connected to {self.address} but no pings for 2 s"

    def failed_count(self) -> int:
        f = self.framer.counters
        return self.counters.errors + self.counters.status_invalid + f.bad_headers + f.oversize + f.invalid


# --- `oasis driver oculus` ---------------------------------------------------------------------


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--status-bind",
        default="",
        metavar="HOST",
        help="address to listen on for the UDP status broadcast (default: every interface)",
    )


def run_driver(config: Any, bus: Any, stop: threading.Event, args: argparse.Namespace | None = None) -> int:
    """Run the driver on ``bus`` until ``stop``; publishes ``sonar/ping`` and health at 1 Hz."""
    driver = OculusDriver(
        config, bus_publish(bus, ("sonar/ping",)), bus.clock, status_bind=getattr(args, "status_bind", "") or ""
    )
    return serve(driver, bus, stop)
