"""The one driver loop: connect, read, reconnect with backoff, counters, health on the bus.

Every device driver (``drivers/{oculus,dvl,camera,ardusub}``) is built the same way::

    driver = XDriver(config, publish, clock)     # config: OasisConfig; publish(stream, msg); clock: run clock
    driver.run(stop)                             # blocks until stop is set; device faults never raise
    run_driver(config, bus, stop, args)          # = serve(XDriver(config, bus_publish(bus, ...), bus.clock), bus, stop)

and keeps its device knowledge in a :class:`Device` (open the link, what to send on connect, how
bytes become messages, when a live link must be dropped). :class:`DriverLoop` owns the life cycle
around it:

- ``device.connect(stop)`` opens a :class:`Link`; a failure is counted (``connect_failures``) and retried
  after :class:`Backoff` (exponential from ``backoff_start_s``, doubled per failure up to the
  config's ``reconnect_max_s``, with up to ``JITTER_FRACTION`` random extra so that drivers restarted
  together do not dial in step; never longer than ``reconnect_max_s``);
- ``device.on_connect(link)`` (e.g. the Oculus fire message, A50 start-up commands);
- ``link.read()`` until the peer closes (``ConnectionError``/``OSError``), ``data_timeout_s`` passes
  without data, or ``device.check(now)`` names a reason to drop the link; a session that carried data
  resets the backoff; a link that ends with :class:`StreamEnded` after data (a video file) is reopened
  at once;
- ``device.feed(item, rx_ns)`` turns what was read (stamped with the run clock at reception) into
  ``(stream, message)`` outputs, which :meth:`DriverLoop.publish` hands to ``publish``. An exception
  from ``feed`` (a parser bug on hostile input) is counted in ``errors`` and that read is skipped; a
  failing ``publish`` is counted in ``publish_failures``; neither stops the loop.

:func:`serve` runs a driver on the bus for ``oasis driver NAME`` / ``oasis run``: the driver's thread,
and ``health/<component>`` at 1 Hz through :class:`onboard.runtime.HealthPublisher`, which withholds
health when the loop stops making progress (the supervisor then restarts the process).
"""

from __future__ import annotations

import logging
import random
import socket
import threading
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from typing import Any, Protocol

from onboard.clock import Clock
from onboard.runtime import HEALTH_DEGRADED, HEALTH_STARTING, HealthPublisher, HealthTracker, Output

log = logging.getLogger("oasis.driver")

Publish = Callable[[str, Any], None]

BACKOFF_START_S = 0.5
JITTER_FRACTION = 0.25  # random extra wait, as a fraction of the backoff delay (capped at the maximum)
LOG_EVERY_S = 5.0  # a repeating warning is logged at most this often; the counters count every one


class StreamEnded(ConnectionError):
    """The source ended cleanly (end of a file): reopened at once when the session carried data."""


class Link(Protocol):
    """One open connection to a device."""

    name: str

    def read(self) -> Any | None:
        """Data (bytes, a frame, a batch of messages), None when nothing arrived within the poll period.

        Raises ConnectionError/OSError when the link failed or the peer closed it."""
        ...

    def close(self) -> None: ...


class Device(Protocol):
    """What a driver knows about its device; :class:`DriverLoop` does the rest."""

    target: str  # where it connects, for messages

    def connect(self, stop: threading.Event) -> Link:
        """Open the link (raises on failure: refused, absent device, bad URL ...); may wait for ``stop``."""
        ...

    def on_connect(self, link: Link) -> None:
        """Called once the link is open (send configuration); OSError ends the session."""
        ...

    def feed(self, item: Any, rx_ns: int) -> Iterable[Output]:
        """What was read, received at ``rx_ns`` (run clock), as ``(stream, message)`` outputs."""
        ...

    def check(self, now_s: float) -> str | None:
        """Called after every read (``now_s`` = time.monotonic()): a reason to drop the link, or None."""
        ...

    def on_disconnect(self) -> None:
        """The session ended (the link is closed already)."""
        ...


@dataclass
class LoopCounters:
    """Link counts of a driver (monotonic). Drivers extend it with their own fields."""

    bytes_received: int = 0
    messages: int = 0  # published
    errors: int = 0  # reads or items that could not be decoded: counted and skipped
    publish_failures: int = 0
    connects: int = 0
    connect_failures: int = 0
    disconnects: int = 0  # sessions that ended without a stop request (each one is followed by a reconnect)
    data_timeouts: int = 0
    last_error: str = ""

    @property
    def reconnects(self) -> int:
        """Successful connects after the first one."""
        return max(0, self.connects - 1)


class Backoff:
    """Exponential backoff with jitter: ``start_s``, doubled per :meth:`next`, never above ``max_s``."""

    def __init__(
        self, start_s: float, max_s: float, *, jitter: float = JITTER_FRACTION, rng: random.Random | None = None
    ) -> None:
        if not 0 < start_s <= max_s:
            raise ValueError(f"backoff needs 0 < start_s <= max_s (got {start_s}, {max_s})")
        self.start_s = start_s
        self.max_s = max_s
        self.jitter = jitter
        self._rng = rng or random.Random()
        self._base = start_s

    def next(self) -> float:
        """The wait before the next attempt (s); the following one is twice as long, up to ``max_s``."""
        delay = min(self.max_s, self._base * (1.0 + self.jitter * self._rng.random()))
        self._base = min(self._base * 2.0, self.max_s)
        return delay

    def reset(self) -> None:
        self._base = self.start_s


class TcpLink:
    """A TCP client connection as a :class:`Link`: chunks of the stream, None on a poll timeout."""

    def __init__(
        self,
        host: str,
        port: int,
        *,
        connect_timeout_s: float,
        poll_s: float,
        recv_bytes: int = 65536,
        peer: str = "the device",
    ) -> None:
        self.sock = socket.create_connection((host, port), timeout=connect_timeout_s)
        self.sock.settimeout(poll_s)
        self.name = f"{host}:{port}"
        self.recv_bytes = recv_bytes
        self.peer = peer

    def read(self) -> bytes | None:
        """Bytes, None on a poll timeout; raises ConnectionError when the peer closed."""
        try:
            data = self.sock.recv(self.recv_bytes)
        except TimeoutError:
            return None
        if not data:
            raise ConnectionError(f"{self.peer} closed the connection")
        return data

    def write(self, data: bytes) -> None:
        self.sock.sendall(data)

    def close(self) -> None:
        try:
            self.sock.close()
        except OSError:
            pass


def _size(item: Any) -> int:
    nbytes = getattr(item, "nbytes", None)  # a numpy frame
    if isinstance(nbytes, int):
        return nbytes
    try:
        return len(item)
    except TypeError:
        return 0


class DriverLoop:
    """Runs one :class:`Device` until stopped (see the module docstring)."""

    def __init__(
        self,
        name: str,
        device: Device,
        publish: Publish,
        clock: Clock,
        *,
        reconnect_max_s: float,
        data_timeout_s: float | None,
        counters: LoopCounters | None = None,
        health: HealthTracker | None = None,
        backoff_start_s: float = BACKOFF_START_S,
        logger: logging.Logger | None = None,
        rng: random.Random | None = None,
    ) -> None:
        self.name = name
        self.device = device
        self._publish = publish
        self.clock = clock
        self.data_timeout_s = data_timeout_s
        self.counters = counters if counters is not None else LoopCounters()
        self.health = health
        self.backoff = Backoff(backoff_start_s, max(backoff_start_s, reconnect_max_s), rng=rng)
        self.log = logger or log
        self.connected = False
        self.link: Link | None = None
        self.last_data_s: float | None = None  # time.monotonic() of the newest read that carried data
        self.beat: Callable[[], None] = lambda: None  # progress signal (serve() wires the health publisher's)
        self._last_log = 0.0

    # --- the loop -----------------------------------------------------------------------------------
    def run(self, stop: threading.Event) -> None:
        """Connect, read, reconnect until ``stop`` is set. Device faults are counted and logged, never raised."""
        c = self.counters
        while not stop.is_set():
            self.beat()
            try:
                link = self.device.connect(stop)
            except Exception as exc:  # OSError, serial.SerialException, cv2.error, a bad URL ...
                if stop.is_set():
                    break
                c.connect_failures += 1
                delay = self.backoff.next()
                self.note(f"{self.name}: connect to {self.device.target} failed: {exc}; retry in {delay:.1f} s")
                self._wait(stop, delay)
                continue
            c.connects += 1
            self.log.info("%s: connected to %s", self.name, link.name)
            got_data, ended = False, False
            try:
                got_data, ended = self._session(link, stop)
            finally:
                self.connected = False
                self.link = None
                try:
                    link.close()
                except Exception:  # closing a vanished device
                    pass
                try:
                    self.device.on_disconnect()
                except Exception as exc:
                    self.note(f"{self.name}: on_disconnect failed: {exc.__class__.__name__}: {exc}")
            if stop.is_set():
                break
            c.disconnects += 1
            if got_data:
                self.backoff.reset()
                if ended:
                    continue  # a file that played to its end loops at once
            delay = self.backoff.next()
            self.log.info("%s: reconnecting in %.1f s", self.name, delay)
            self._wait(stop, delay)

    def _wait(self, stop: threading.Event, delay_s: float) -> None:
        end = time.monotonic() + delay_s
        while not stop.is_set():
            left = end - time.monotonic()
            if left <= 0:
                return
            self.beat()
            stop.wait(min(left, 0.5))

    def _session(self, link: Link, stop: threading.Event) -> tuple[bool, bool]:
        """One connection; returns (any data arrived, it ended with StreamEnded)."""
        try:
            self.device.on_connect(link)
        except Exception as exc:  # OSError from the link, or a device bug: the session ends, the loop goes on
            self.note(f"{self.name}: setting up {link.name} failed: {exc.__class__.__name__}: {exc}")
            return False, False
        self.link = link
        self.connected = True
        got = False
        last = time.monotonic()
        while not stop.is_set():
            self.beat()
            try:
                item = link.read()
            except StreamEnded:
                return got, True
            except (OSError, ConnectionError) as exc:
                self.note(f"{self.name}: link {link.name}: {exc}")
                return got, False
            now = time.monotonic()
            if item is not None:
                got = True
                last = self.last_data_s = now
                self.counters.bytes_received += _size(item)
                self._feed(item, self.clock.now_ns())
            elif self.data_timeout_s is not None and now - last > self.data_timeout_s:
                self.counters.data_timeouts += 1
                self.note(f"{self.name}: no data from {link.name} for {now - last:.1f} s")
                return got, False
            try:
                reason = self.device.check(now)
            except Exception as exc:  # a device bug must not take the driver down
                reason = f"check failed: {exc.__class__.__name__}: {exc}"
            if reason:
                self.note(f"{self.name}: {reason}")
                return got, False
        return got, False

    def _feed(self, item: Any, rx_ns: int) -> None:
        try:
            outputs = list(self.device.feed(item, rx_ns))
        except Exception as exc:  # a parser bug on hostile input must not take the driver down
            self.skip(f"decode error: {exc.__class__.__name__}: {exc}")
            self.log.debug("%s: decode error", self.name, exc_info=True)
            return
        for stream, msg in outputs:
            self.publish(stream, msg)

    def link_status(self) -> tuple[int, str] | None:
        """Health while there is no link: STARTING before the first connect, DEGRADED after a drop; None
        while connected (the device judges its data then)."""
        if self.connected:
            return None
        if self.counters.connects == 0:
            return HEALTH_STARTING, f"connecting to {self.device.target}"
        return HEALTH_DEGRADED, f"link lost, reconnecting ({self.counters.disconnects} drops)"

    # --- what devices call --------------------------------------------------------------------------
    def publish(self, stream: str, msg: Any) -> bool:
        """Hand one message to ``publish``; a failure is counted and logged, never raised.

        A published message counts as processed in ``health``, and as an arrival when its stream is one of
        the tracker's inputs (a driver reports the rate of what it publishes)."""
        try:
            self._publish(stream, msg)
        except Exception as exc:
            self.counters.publish_failures += 1
            self.note(f"{self.name}: publish {stream} failed: {exc.__class__.__name__}: {exc}")
            return False
        self.counters.messages += 1
        if self.health is not None:
            if stream in self.health.inputs:
                self.health.arrived(stream, time.monotonic())
            self.health.processed += 1
        return True

    def skip(self, message: str) -> None:
        """Malformed input: counted in ``errors``, logged (rate limited), skipped."""
        self.counters.errors += 1
        self.note(message)

    def note(self, message: str) -> None:
        """Remember ``message`` as ``last_error`` and log it, at most every ``LOG_EVERY_S``."""
        self.counters.last_error = message
        now = time.monotonic()
        if now - self._last_log >= LOG_EVERY_S:
            self._last_log = now
            self.log.warning(message)


# --- running a driver on the bus ------------------------------------------------------------------


class Driver(Protocol):
    """The shape every device driver has (constructed as ``XDriver(config, publish, clock)``)."""

    component: str  # publishes health/<component>
    health: HealthTracker  # input rates, counts, state; reported at 1 Hz by serve()
    loop: DriverLoop

    def run(self, stop: threading.Event) -> None: ...

    def health_status(self) -> tuple[int, str]: ...

    def failed_count(self) -> int: ...


def refresh_health(driver: Driver) -> tuple[int, str]:
    """Bring the driver's tracker up to date from its counters; returns its (state, text)."""
    state, text = driver.health_status()
    h = driver.health
    h.failed = driver.failed_count()
    h.last_error = driver.loop.counters.last_error
    return state, text


def health_message(driver: Driver, now_ns: int) -> Any:
    """The driver's ``Health`` message now (what :func:`serve` publishes)."""
    driver.health.state, driver.health.status = refresh_health(driver)
    return driver.health.message(now_ns, time.monotonic())


def bus_publish(bus: Any, streams: Iterable[str]) -> Publish:
    """``publish(stream, msg)`` onto the bus publishers of ``streams`` (created now)."""
    pubs = {name: bus.publisher(name) for name in streams}

    def publish(stream: str, msg: Any) -> None:
        pubs[stream].put(msg)

    return publish


def serve(
    driver: Driver,
    bus: Any,
    stop: threading.Event,
    *,
    status_line: Callable[[Any], str] | None = None,
    stall_after_s: float = 5.0,
) -> int:
    """Run ``driver`` on its own thread until ``stop``, publishing ``health/<component>`` at 1 Hz.

    Returns 0 after a stop, 1 when the driver's thread ended by itself. ``status_line`` (the CLI's
    ``--status``) formats a line printed after every health report.
    """
    with HealthPublisher(
        bus, driver.component, tracker=driver.health, status=lambda: refresh_health(driver), stall_after_s=stall_after_s
    ) as health:
        driver.loop.beat = health.beat
        worker = threading.Thread(target=driver.run, args=(stop,), name=f"oasis-{driver.component}", daemon=True)
        worker.start()
        while not stop.wait(1.0):
            if not worker.is_alive():
                return 1
            if status_line is not None:
                print(status_line(health.tracker.message(bus.clock.now_ns(), time.monotonic())), flush=True)
        worker.join(5.0)
    return 0


__all__ = [
    "Backoff",
    "Device",
    "Driver",
    "DriverLoop",
    "Link",
    "LoopCounters",
    "Publish",
    "StreamEnded",
    "TcpLink",
    "bus_publish",
    "health_message",
    "refresh_health",
    "serve",
]
