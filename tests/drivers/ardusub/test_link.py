"""ArduSubLink over real sockets on 127.0.0.1 against a pymavlink peer playing ArduSub."""

from __future__ import annotations

import socket
import threading
import time
from collections.abc import Callable

import pytest

from drivers.ardusub import mav as mavmod
from drivers.ardusub.driver import TelemetryPublisher
from drivers.ardusub.link import CONNECTED, LOST, ArduSubLink
from onboard.bus import types as msgs
from onboard.clock import WallClock
from onboard.config import AutopilotConfig, OasisConfig
from tests.drivers.ardusub.peer import FakeAutopilot

ml = mavmod.mavlink


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def wait_until(cond: Callable[[], bool], timeout_s: float = 10.0) -> bool:
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        if cond():
            return True
        time.sleep(0.01)
    return cond()


def fast_config(endpoint: str, **kw: object) -> AutopilotConfig:
    base = dict(
        endpoint=endpoint,
        heartbeat_hz=5.0,
        timesync_hz=10.0,
        heartbeat_timeout_s=0.6,
        interval_refresh_s=30.0,
        reconnect_max_s=0.5,
    )
    base.update(kw)
    return AutopilotConfig(**base)  # type: ignore[arg-type]


@pytest.fixture
def udp_pair():
    port = free_udp_port()
    clock = WallClock()
    link = ArduSubLink(fast_config(f"udpin:127.0.0.1:{port}"), clock).start()
    peer = FakeAutopilot(f"udpout:127.0.0.1:{port}", clock, slow_timesync_fraction=0.3).start()
    try:
        yield link, peer
    finally:
        peer.stop()
        link.stop()


def test_heartbeat_identity_decoded_by_the_autopilot(udp_pair) -> None:
    link, peer = udp_pair
    assert link.wait_connected(10.0)
    assert wait_until(lambda: len(peer.heartbeats) >= 3)
    with peer.lock:
        hb, v2 = peer.heartbeats[-1]
    assert v2, "heartbeat not framed as MAVLink 2"
    assert (hb.get_srcSystem(), hb.get_srcComponent()) == (1, 197)
    assert hb.type == ml.MAV_TYPE_ONBOARD_CONTROLLER and hb.autopilot == ml.MAV_AUTOPILOT_INVALID
    assert hb.system_status == ml.MAV_STATE_ACTIVE
    assert link.autopilot is not None and (link.autopilot.system, link.autopilot.component) == (1, 1)


def test_message_intervals_requested_and_acknowledged(udp_pair) -> None:
    link, peer = udp_pair
    want = {
        ml.MAVLINK_MSG_ID_RAW_IMU: 100.0,
        ml.MAVLINK_MSG_ID_ATTITUDE: 50.0,
        ml.MAVLINK_MSG_ID_SCALED_PRESSURE2: 10.0,
        ml.MAVLINK_MSG_ID_SYSTEM_TIME: 1.0,
    }
    assert wait_until(lambda: want.keys() <= {m for m, _ in peer.interval_requests})
    with peer.lock:
        got = dict(peer.interval_requests)
    for msg_id, hz in want.items():
        assert got[msg_id] == pytest.approx(1e6 / hz)
    assert wait_until(lambda: link.counters.acks[(ml.MAV_CMD_SET_MESSAGE_INTERVAL, ml.MAV_RESULT_ACCEPTED)] >= 4)
    with peer.lock:
        targets = {(c.target_system, c.target_component) for c in peer.commands}
    assert targets == {(1, 1)}


def test_firmware_version_and_capabilities(udp_pair) -> None:
    link, _ = udp_pair
    assert wait_until(lambda: link.firmware is not None)
    assert str(link.firmware) == "4.5.2" and link.has_odometry is True
    assert "MAVLINK2" in link.capability_names()


def test_time_sync_recovers_the_offset(udp_pair) -> None:
    link, peer = udp_pair
    # 30 % of the peer's TIMESYNC answers are held back 20-80 ms: the estimator must ignore them
    assert wait_until(lambda: link.counters.timesync_answers >= 15, 15.0)
    state = link.timesync.state()
    assert state.source == "timesync"
    err_ms = (link.timesync.offset_ns - peer.offset_ns) / 1e6
    assert abs(err_ms) < 5.0, f"offset error {err_ms:.3f} ms (min rtt {state.min_rtt_ns / 1e6:.3f} ms)"


def test_published_stamps_are_the_measurement_times(udp_pair) -> None:
    link, peer = udp_pair
    got: list = []
    tp = TelemetryPublisher(OasisConfig(), link, lambda n, m: got.append((n, m))).attach()
    assert wait_until(lambda: link.counters.timesync_answers >= 10, 15.0)
    got.clear()
    assert wait_until(lambda: sum(1 for n, _ in got if n == "autopilot/imu") >= 20)
    tp.detach()
    imu = [m for n, m in got if n == "autopilot/imu"]
    errs = []
    for m in imu:
        # the peer stamped RAW_IMU with its boot clock = run clock - offset at measurement
        acc = m.linear_acceleration
        assert acc.z == pytest.approx(-9.80665) and acc.x == pytest.approx(0.049, abs=1e-3)
        errs.append(msgs.stamp_ns(m))
    with peer.lock:
        sent = dict(peer.sent_imu)
    measured = [usec * 1000 + peer.offset_ns for usec in sent]
    for stamp in errs:
        nearest = min(measured, key=lambda t: abs(t - stamp))
        assert abs(stamp - nearest) < 5_000_000  # 5 ms
    assert {n for n, _ in got} >= {"autopilot/imu", "autopilot/attitude", "autopilot/pressure"}
    p = next(m for n, m in got if n == "autopilot/pressure")
    assert p.fluid_pressure == pytest.approx(111_325.0)


def test_send_is_thread_safe_and_identifies_us(udp_pair) -> None:
    link, peer = udp_pair
    assert link.wait_connected(10.0) and wait_until(lambda: len(peer.heartbeats) >= 1)
    n_threads, per_thread = 4, 25

    def worker(k: int) -> None:
        for i in range(per_thread):
            assert link.send(
                "vision_position_estimate",
                k * 1000 + i,
                float(k),
                float(i),
                0.0,
                0.0,
                0.0,
                0.0,
                [float("nan")] + [0.0] * 20,
                0,
            )
            time.sleep(0.001)

    threads = [threading.Thread(target=worker, args=(k,)) for k in range(n_threads)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    with link.locked() as mav:
        assert mav is not None
        mav.vision_position_estimate_send(999_999, 9.0, 9.0, 9.0, 0.0, 0.0, 0.0, [0.0] * 21, 1)
    assert wait_until(lambda: len(peer.vision) >= n_threads * per_thread + 1)
    with peer.lock:
        vis = list(peer.vision)
    assert {(v.get_srcSystem(), v.get_srcComponent()) for v in vis} == {(1, 197)}
    assert {v.usec for v in vis} >= {k * 1000 + i for k in range(n_threads) for i in range(per_thread)}
    with pytest.raises(ValueError):
        link.send("no_such_message", 1)


def test_callback_failure_is_isolated(udp_pair) -> None:
    link, _ = udp_pair
    seen: list[str] = []

    def bad(msg: object, recv_ns: int) -> None:
        raise RuntimeError("boom")

    link.on("ATTITUDE", bad)
    link.on("ATTITUDE", lambda m, t: seen.append(m.get_type()))
    assert wait_until(lambda: len(seen) >= 5)
    assert link.counters.callback_failures >= 5


def test_heartbeat_loss_then_recovery_re_requests_streams(udp_pair) -> None:
    link, peer = udp_pair
    assert link.wait_connected(10.0)
    assert wait_until(lambda: len(peer.interval_requests) >= 4)
    peer.paused.set()  # the autopilot goes silent (cable, reboot, router)
    assert wait_until(lambda: link.state == LOST, 5.0)
    assert link.counters.heartbeat_losses == 1
    with peer.lock:
        before = len(peer.interval_requests)
    peer.paused.clear()
    assert wait_until(lambda: link.state == CONNECTED, 5.0)
    assert wait_until(lambda: len(peer.interval_requests) >= before + 4, 5.0)


def test_garbage_datagrams_are_counted_not_fatal(udp_pair) -> None:
    link, peer = udp_pair
    assert link.wait_connected(10.0)
    port = int(link.config.endpoint.rsplit(":", 1)[1])
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        for payload in (b"\xfd" * 300, b"\xfd\x09\x00\x00\x00\x01\x01\x00\x00\x00garbage", b"hello", bytes(range(256))):
            s.sendto(payload, ("127.0.0.1", port))
    assert wait_until(lambda: link.counters.bad_data + link.counters.unknown >= 1)
    n = link.counters.by_type["ATTITUDE"]
    assert wait_until(lambda: link.counters.by_type["ATTITUDE"] > n + 5)  # still parsing
    assert link.state == CONNECTED


def test_udpout_binds_loopback_and_autopilot_replies() -> None:
    """We send first (udpout); the autopilot listens (udpin) and answers to our address."""
    port = free_udp_port()
    clock = WallClock()
    peer = FakeAutopilot(f"udpin:127.0.0.1:{port}", clock).start()
    link = ArduSubLink(fast_config(f"udpout:127.0.0.1:{port}"), clock).start()
    try:
        assert link.wait_connected(10.0)
        assert link._conn.port.getsockname()[0] == "127.0.0.1"
        assert wait_until(lambda: link.counters.by_type["RAW_IMU"] >= 5)
    finally:
        link.stop()
        peer.stop()


class TcpAutopilotServer:
    """A TCP server that hands each accepted connection to a FakeAutopilot-like byte pump."""

    def __init__(self, clock: WallClock) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.listen(4)
        self.port = self.sock.getsockname()[1]
        self.clock = clock
        self.accepted = 0
        self.client: socket.socket | None = None
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._loop, daemon=True)
        self._thread.start()

    def _loop(self) -> None:
        mav = ml.MAVLink(None, srcSystem=1, srcComponent=1)
        self.sock.settimeout(0.1)
        while not self._stop.is_set():
            if self.client is None:
                try:
                    self.client, _ = self.sock.accept()
                    self.accepted += 1
                except (TimeoutError, OSError):
                    continue
            try:
                hb = ml.MAVLink_heartbeat_message(ml.MAV_TYPE_SUBMARINE, ml.MAV_AUTOPILOT_ARDUPILOTMEGA, 0, 0, 4, 3)
                att = ml.MAVLink_attitude_message(int(time.monotonic() * 1000) % 2**31, 0.0, 0.0, 0.0, 0, 0, 0)
                self.client.sendall(hb.pack(mav) + att.pack(mav))
            except OSError:
                self.drop()
            time.sleep(0.05)

    def drop(self) -> None:
        c, self.client = self.client, None
        if c is not None:
            try:
                c.shutdown(socket.SHUT_RDWR)
            except OSError:
                pass
            c.close()

    def close(self) -> None:
        self._stop.set()
        self._thread.join(2.0)
        self.drop()
        self.sock.close()


def test_tcp_disconnect_reopens_the_transport() -> None:
    clock = WallClock()
    server = TcpAutopilotServer(clock)
    link = ArduSubLink(fast_config(f"tcp:127.0.0.1:{server.port}"), clock).start()
    try:
        assert link.wait_connected(10.0)
        server.drop()  # forced disconnect by the peer
        assert wait_until(lambda: server.accepted >= 2, 10.0)
        assert wait_until(lambda: link.counters.connects >= 2)
        n = link.counters.by_type["ATTITUDE"]
        assert wait_until(lambda: link.counters.by_type["ATTITUDE"] > n + 3)
        assert link.counters.transport_failures >= 1
    finally:
        link.stop()
        server.close()


def test_no_autopilot_means_no_crash_and_open_retries() -> None:
    clock = WallClock()
    # nothing listens on this TCP port: every open fails, with backoff, and nothing escapes
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    link = ArduSubLink(fast_config(f"tcp:127.0.0.1:{port}"), clock).start()
    try:
        assert wait_until(lambda: link.counters.connect_failures >= 2, 10.0)
        assert link.state == "waiting" and not link.send("heartbeat", 18, 8, 0, 0, 4)
    finally:
        link.stop()


def test_gcs_system_id_is_refused() -> None:
    with pytest.raises(ValueError):
        ArduSubLink(AutopilotConfig(source_system=255), WallClock())
