"""The one driver loop (drivers/loop.py) against a real TCP peer on 127.0.0.1: reconnect after the peer drops,
bounded backoff, counters, a malformed input counted and skipped, health published through HealthPublisher."""

from __future__ import annotations

import random
import socket
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any

import pytest

from drivers.loop import Backoff, DriverLoop, LoopCounters, StreamEnded, TcpLink, serve
from onboard.clock import WallClock
from onboard.runtime import HEALTH_DEGRADED, HEALTH_OK, HEALTH_STARTING, HEALTH_STOPPED, HealthTracker


def wait_until(cond: Any, timeout_s: float = 10.0) -> bool:
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        if cond():
            return True
        time.sleep(0.01)
    return bool(cond())


class LinePeer:
    """A TCP server on 127.0.0.1 that the test feeds lines to, and can drop (close the connection) or stop."""

    def __init__(self, port: int = 0) -> None:
        self.server = socket.create_server(("127.0.0.1", port))
        self.server.settimeout(0.1)
        self.port = self.server.getsockname()[1]
        self.accepted = 0
        self.sent = 0
        self._conn: socket.socket | None = None
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._accept, daemon=True)
        self._thread.start()

    def _accept(self) -> None:
        while not self._stop.is_set():
            try:
                conn, _ = self.server.accept()
            except (TimeoutError, OSError):
                continue
            with self._lock:
                if self._conn is not None:
                    self._conn.close()
                self._conn = conn
                self.accepted += 1

    def send(self, data: bytes) -> bool:
        with self._lock:
            if self._conn is None:
                return False
            try:
                self._conn.sendall(data)
            except OSError:
                return False
        self.sent += len(data)
        return True

    def drop(self) -> None:
        with self._lock:
            if self._conn is not None:
                self._conn.close()
                self._conn = None

    def close(self) -> None:
        self._stop.set()
        self._thread.join(2.0)
        self.drop()
        self.server.close()


class LineDriver:
    """A minimal device on the loop: newline-terminated integers -> ("test/value", int).

    A line that is not an integer is counted and skipped by the device (``loop.skip``); a line "boom" makes
    ``feed`` raise, which the loop counts and skips."""

    component = "driver_test"

    def __init__(self, port: int, *, reconnect_max_s: float = 1.0, data_timeout_s: float | None = None) -> None:
        self.port = port
        self.target = f"127.0.0.1:{port}"
        self.got: list[tuple[str, int]] = []
        self.health = HealthTracker(self.component, ("test/value",))
        self.loop = DriverLoop(
            "test",
            self,
            lambda s, m: self.got.append((s, m)),
            WallClock(),
            reconnect_max_s=reconnect_max_s,
            data_timeout_s=data_timeout_s,
            counters=LoopCounters(),
            health=self.health,
        )
        self._partial = b""

    def run(self, stop: threading.Event) -> None:
        self.loop.run(stop)

    def connect(self, stop: threading.Event) -> TcpLink:
        return TcpLink("127.0.0.1", self.port, connect_timeout_s=2.0, poll_s=0.05, peer="the peer")

    def on_connect(self, link: TcpLink) -> None:
        self._partial = b""

    def on_disconnect(self) -> None: ...

    def check(self, now: float) -> str | None:
        return None

    def feed(self, data: bytes, rx_ns: int) -> list[tuple[str, int]]:
        *lines, self._partial = (self._partial + data).split(b"\n")
        out = []
        for line in lines:
            if line == b"boom":
                raise RuntimeError("parser bug")
            try:
                out.append(("test/value", int(line)))
            except ValueError:
                self.loop.skip(f"not a number: {line!r}")
        return out

    def health_status(self) -> tuple[int, str]:
        if not self.loop.connected:
            return (HEALTH_STARTING if self.loop.counters.connects == 0 else HEALTH_DEGRADED), "not connected"
        return HEALTH_OK, "connected"

    def failed_count(self) -> int:
        return self.loop.counters.errors


@contextmanager
def running(driver: Any) -> Iterator[threading.Event]:
    stop = threading.Event()
    t = threading.Thread(target=driver.run, args=(stop,), daemon=True)
    t.start()
    try:
        yield stop
    finally:
        stop.set()
        t.join(5.0)
        assert not t.is_alive(), "the loop did not stop"


def _values(driver: LineDriver) -> list[int]:
    return [v for _, v in list(driver.got)]


def test_backoff_doubles_with_jitter_and_never_exceeds_the_maximum() -> None:
    b = Backoff(0.5, 4.0, rng=random.Random(7))
    delays = [b.next() for _ in range(8)]
    bases = [0.5, 1.0, 2.0, 4.0, 4.0, 4.0, 4.0, 4.0]
    for d, base in zip(delays, bases):
        assert base <= d <= min(4.0, base * 1.25)
    assert max(delays) <= 4.0 and delays[-1] == 4.0  # capped: jitter cannot push it past the maximum
    assert len({round(d, 6) for d in delays[:3]}) == 3
    b.reset()
    assert 0.5 <= b.next() <= 0.625
    with pytest.raises(ValueError):
        Backoff(2.0, 1.0)


def test_reconnects_after_the_peer_drops_and_counts_bytes_messages_and_reconnects() -> None:
    peer = LinePeer()
    drv = LineDriver(peer.port)
    try:
        with running(drv):
            assert wait_until(lambda: peer.accepted == 1 and drv.loop.connected)
            assert peer.send(b"1\n2\n3")  # "3" completes with the next chunk
            assert peer.send(b"\n")
            assert wait_until(lambda: _values(drv) == [1, 2, 3])
            peer.drop()  # the device goes away ...
            assert wait_until(lambda: peer.accepted == 2 and drv.loop.connected, 10.0)  # ... and is dialled again
            assert peer.send(b"4\n")
            assert wait_until(lambda: _values(drv) == [1, 2, 3, 4])
    finally:
        peer.close()
    c = drv.loop.counters
    assert c.connects == 2 and c.reconnects == 1 and c.disconnects == 1 and c.connect_failures == 0
    assert c.bytes_received == peer.sent == len(b"1\n2\n3\n4\n") and c.messages == 4 and c.errors == 0
    assert all(stream == "test/value" for stream, _ in drv.got)
    assert drv.health.processed == 4 and drv.health.rate("test/value", time.monotonic()) > 0


def test_a_malformed_input_is_counted_and_skipped_and_a_feed_exception_does_not_stop_the_loop() -> None:
    peer = LinePeer()
    drv = LineDriver(peer.port)
    try:
        with running(drv):
            assert wait_until(lambda: peer.accepted == 1 and drv.loop.connected)
            assert peer.send(b"5\nfive\n6\n")
            assert wait_until(lambda: _values(drv) == [5, 6])
            assert peer.send(b"boom\n")  # feed raises: that read is skipped, the link stays
            assert wait_until(lambda: drv.loop.counters.errors == 2)
            assert peer.send(b"7\n")
            assert wait_until(lambda: _values(drv) == [5, 6, 7])
    finally:
        peer.close()
    c = drv.loop.counters
    assert c.errors == 2 and c.connects == 1 and "parser bug" in c.last_error


def test_a_refused_connection_backs_off_without_raising_and_a_silent_peer_times_out() -> None:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]  # nothing listens here
    drv = LineDriver(port, reconnect_max_s=0.5)
    with running(drv):
        assert wait_until(lambda: drv.loop.counters.connect_failures >= 3, 10.0)
    assert drv.loop.counters.connects == 0 and f"127.0.0.1:{port}" in drv.loop.counters.last_error
    assert drv.loop.backoff.next() <= 0.5  # bounded by reconnect_max_s

    peer = LinePeer()
    drv = LineDriver(peer.port, data_timeout_s=0.3)
    try:
        with running(drv):
            assert wait_until(lambda: drv.loop.counters.data_timeouts >= 1 and peer.accepted >= 2, 10.0)
    finally:
        peer.close()


class _EndingLink:
    name = "file"

    def __init__(self) -> None:
        self.items = [b"x"]

    def read(self) -> bytes | None:
        if self.items:
            return self.items.pop()
        raise StreamEnded("end of file")

    def close(self) -> None: ...


def test_a_stream_that_ended_after_data_is_reopened_at_once() -> None:
    drv = LineDriver(0, reconnect_max_s=60.0)
    drv.loop.backoff = Backoff(60.0, 60.0)  # any wait would stall the test for a minute
    drv.connect = lambda stop: _EndingLink()  # type: ignore[method-assign]
    drv.feed = lambda data, rx_ns: [("test/value", len(data))]  # type: ignore[method-assign]
    with running(drv):
        assert wait_until(lambda: drv.loop.counters.connects >= 5, 10.0)
    assert drv.loop.counters.disconnects >= 4 and drv.loop.counters.messages >= 4


def test_serve_publishes_health_transitions_on_the_bus(zenoh_pair) -> None:
    a, b = zenoh_pair
    states: list[int] = []
    b.subscribe("health/{component}", lambda m: states.append(int(m.state)), component="driver_test")
    time.sleep(0.5)  # let the subscription reach the publisher's session
    peer = LinePeer()
    port = peer.port
    peer.close()  # not there yet: STARTING
    drv = LineDriver(port, reconnect_max_s=0.5)
    stop = threading.Event()
    result: list[int] = []
    t = threading.Thread(target=lambda: result.append(serve(drv, a, stop)), daemon=True)
    t.start()
    try:
        assert wait_until(lambda: HEALTH_STARTING in states, 10.0)
        peer = LinePeer(port)  # the device appears: OK
        assert wait_until(lambda: states and states[-1] == HEALTH_OK, 10.0)
        peer.close()  # and goes away: DEGRADED while reconnecting
        assert wait_until(lambda: states[-1] == HEALTH_DEGRADED, 10.0)
    finally:
        stop.set()
        t.join(10.0)
        peer.close()
    assert result == [0]
    assert wait_until(lambda: states[-1] == HEALTH_STOPPED, 5.0)


def test_serve_withholds_health_when_the_driver_stalls(zenoh_pair) -> None:
    a, b = zenoh_pair
    reports: list[float] = []
    b.subscribe("health/{component}", lambda m: reports.append(time.monotonic()), component="driver_test")
    time.sleep(0.5)
    release = threading.Event()
    drv = LineDriver(0)
    drv.run = lambda stop: release.wait(30.0)  # type: ignore[method-assign]  # a hung loop: no beats
    stop = threading.Event()
    t = threading.Thread(target=lambda: serve(drv, a, stop, stall_after_s=3.0), daemon=True)
    t.start()
    try:
        assert wait_until(lambda: len(reports) >= 1, 10.0)  # published while the last beat is recent (1 Hz)
        assert not wait_until(lambda: len(reports) >= 6, 6.0)  # then withheld: the supervisor would restart it
        # withheld for as long as the loop is hung: a silence opens and stays (a publisher still reporting at 1 Hz
        # would send again within the next 3 s; load can delay a report, never invent one)
        assert wait_until(lambda: time.monotonic() - reports[-1] > 2.5, 15.0)
        n = len(reports)
        assert not wait_until(lambda: len(reports) > n, 3.0)
    finally:
        release.set()
        stop.set()
        t.join(10.0)


def test_a_device_that_raises_while_setting_up_a_link_does_not_end_the_loop() -> None:
    drv = LineDriver(0)
    drv.loop.backoff = Backoff(0.01, 0.02)
    calls: list[int] = []

    def on_connect(link: Any) -> None:
        calls.append(1)
        if len(calls) == 1:
            raise AttributeError("a bug in the device")

    drv.connect = lambda stop: _EndingLink()  # type: ignore[method-assign]
    drv.on_connect = on_connect  # type: ignore[method-assign]
    drv.feed = lambda data, rx_ns: [("test/value", 1)]  # type: ignore[method-assign]
    with running(drv):
        assert wait_until(lambda: drv.loop.counters.messages >= 2, 10.0)
    assert len(calls) >= 3 and drv.loop.counters.connects == len(calls)
