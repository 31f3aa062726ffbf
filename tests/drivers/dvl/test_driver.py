"""The DVL driver over real sockets on 127.0.0.1: A50 JSON to a real Zenoh bus, commands with response
matching, PD0 (the real dolfyn capture) and PD6 through pyserial URLs, reconnects with no crash."""

from __future__ import annotations

import argparse
import threading
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from drivers.dvl import pd0
from drivers.dvl.driver import DvlDriver, _SerialLink, run_driver
from onboard import config as oconfig
from onboard.bus import types as msgs
from onboard.clock import WallClock

from . import pd0_wire
from .standin import LATENCY_US, StreamServer, a50_line, a50_respond
from .test_pd6 import WL_BLOCK


def _wait(pred: Callable[[], bool], timeout: float = 10.0) -> bool:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if pred():
            return True
        time.sleep(0.02)
    return pred()


def _config(**dvl: Any) -> oconfig.OasisConfig:
    values = {"data_timeout_s": 0.5, "reconnect_max_s": 1.0}
    values.update(dvl)
    return oconfig.from_dict({"dvl": values, "frames": {"body_T_dvl": {"yaw_deg": 180.0}}})


@contextmanager
def _running(driver: DvlDriver) -> Iterator[None]:
    stop = threading.Event()
    t = threading.Thread(target=driver.run, args=(stop,), daemon=True)
    t.start()
    try:
        yield
    finally:
        stop.set()
        t.join(5.0)
        assert not t.is_alive(), "driver did not stop"


class _Collect:
    def __init__(self) -> None:
        self.items: list[tuple[str, Any, int]] = []

    def __call__(self, stream: str, msg: Any) -> None:
        self.items.append((stream, msg, time.time_ns()))

    def of(self, stream: str) -> list[Any]:
        return [m for s, m, _ in self.items if s == stream]


def test_a50_driver_publishes_on_zenoh_and_survives_a_forced_disconnect(zenoh_pair: tuple[Any, Any]) -> None:
    a, b = zenoh_pair
    vel: list[tuple[Any, int]] = []
    dr: list[Any] = []
    health: list[Any] = []
    b.subscribe("dvl/velocity", lambda m: vel.append((m, time.time_ns())))
    b.subscribe("dvl/dead_reckoning", dr.append)
    b.subscribe("health/{component}", health.append, component="driver_dvl")
    with StreamServer(a50_line, respond=a50_respond) as dev:
        cfg = _config(kind="a50", address="127.0.0.1", port=dev.port)
        stop = threading.Event()
        result: list[int] = []
        args = argparse.Namespace(send=[("reset_dead_reckoning", None)])
        t = threading.Thread(target=lambda: result.append(run_driver(cfg, a, stop, args)), daemon=True)
        t.start()
        try:
            assert _wait(
                lambda: sum(m.valid for m, _ in vel) >= 3 and sum(not m.valid for m, _ in vel) >= 1 and len(dr) >= 1
            ), f"velocities {len(vel)}, dead reckoning {len(dr)}"
            good = [(m, t_rx) for m, t_rx in vel if m.valid]
            m, t_rx = good[-1]
            # the DVL faces backwards (yaw 180): forward 0.5 m/s on the DVL is aft in the body frame
            assert m.header.frame_id == "body" and m.source == "a50"
            assert m.velocity.x == pytest.approx(-0.5) and m.velocity.y == pytest.approx(-5.703703573090024e-05)
            cov = m.covariance.reshape(3, 3)
            assert cov[0, 0] == pytest.approx(2.4471841442164077e-08)
            assert cov[0, 2] == pytest.approx(1.6659699175747278e-09)  # sign flipped by the rotation
            assert m.figure_of_merit_mps == pytest.approx(0.00016016385052353144) and m.altitude_m > 0
            # stamped at the time of validity, mapped from the DVL clock (3 s off) by the learnt offset
            age = (t_rx - msgs.stamp_ns(m)) * 1e-9
            assert LATENCY_US * 1e-6 - 0.01 < age < LATENCY_US * 1e-6 + 0.5
            lost = next(m for m, _ in vel if not m.valid)
            assert np.allclose(lost.covariance.reshape(3, 3), np.eye(3) * cfg.dvl.lost_sigma_mps**2)
            assert (lost.velocity.x, lost.altitude_m, lost.figure_of_merit_mps) == (0.0, -1.0, -1.0)
            assert dr[0].header.frame_id == "dvl_odom" and dr[0].pose.covariance[0] == pytest.approx(
                0.001959984190762043**2
            )
            assert dev.received_lines[0] == b'{"command":"reset_dead_reckoning"}'
            # forced disconnect -> reconnect, startup command re-sent, publishing resumes
            n = len(vel)
            dev.drop_after = 3
            assert _wait(lambda: dev.connections >= 2 and len(vel) >= n + 5, 10.0)
            assert dev.received_lines.count(b'{"command":"reset_dead_reckoning"}') >= 2
            assert _wait(lambda: any(h.component == "driver_dvl" and h.failed > 0 for h in health), 5.0)
        finally:
            stop.set()
            t.join(8.0)
        assert not t.is_alive() and result == [0]


def test_a50_commands_are_matched_to_their_responses() -> None:
    out = _Collect()
    with StreamServer(a50_line, respond=a50_respond) as dev:
        drv = DvlDriver(_config(kind="a50", address="127.0.0.1", port=dev.port), out, WallClock())
        with _running(drv):
            assert _wait(lambda: drv.connected)
            resp = drv.command("get_config", timeout_s=3.0)
            assert resp is not None and resp.success and resp.result["speed_of_sound"] == 1475.0
            resp = drv.command("set_config", {"dark_mode_enabled": True}, timeout_s=3.0)
            assert resp is not None and resp.response_to == "set_config" and resp.success
            assert b'{"command":"set_config","parameters":{"dark_mode_enabled":true}}' in dev.received_lines
            assert drv.command("calibrate_gyro", timeout_s=0.3) is None  # no answer in time
            pending = drv.send_command("calibrate_gyro")
            dev.drop_after = 0  # the link drops: the waiter is released without a response
            assert pending.wait(5.0) is None and pending.done.is_set()
    assert drv.counters.responses >= 2 and drv.handler.stream.counters.garbage >= 1


def test_a50_silence_reconnects() -> None:
    out = _Collect()
    with StreamServer(a50_line, respond=a50_respond) as dev:
        drv = DvlDriver(_config(kind="a50", address="127.0.0.1", port=dev.port), out, WallClock())
        with _running(drv):
            assert _wait(lambda: len(out.of("dvl/velocity")) >= 1)
            dev.pause.set()
            assert _wait(lambda: drv.counters.data_timeouts >= 1, 5.0)
            dev.pause.clear()
            assert _wait(lambda: dev.connections >= 2, 5.0)
            n = len(out.items)
            assert _wait(lambda: len(out.items) > n, 5.0)


def test_pd0_over_a_socket_url_with_the_real_capture(shared_data: Path) -> None:
    data = (shared_data / pd0_wire.DATA_DIR / "vmdas02_os.ENR").read_bytes()
    ensembles, _ = pd0_wire.split_file(data)
    ensembles = ensembles[:60]
    expected = [pd0.bottom_track_solution(pd0.parse_ensemble(e)) for e in ensembles]

    def produce(index: int, i: int) -> bytes:
        return b"\x7f\x7f\x00junk" + ensembles[i % len(ensembles)]

    out = _Collect()
    with StreamServer(produce, rate_hz=100.0) as dev:
        cfg = _config(kind="pd0", serial_port=f"socket://127.0.0.1:{dev.port}")
        drv = DvlDriver(cfg, out, WallClock())
        with _running(drv):
            assert _wait(lambda: len(out.of("dvl/velocity")) >= 20)
            dev.drop_after = 5
            assert _wait(lambda: dev.connections >= 2, 10.0)
            n = len(out.of("dvl/velocity"))
            assert _wait(lambda: len(out.of("dvl/velocity")) >= n + 5, 10.0)
    vels = out.of("dvl/velocity")
    assert all(m.source == "pd0" for m in vels)

    def body(sol: Any) -> tuple[float, float, float]:  # yaw 180 mount: body = (-x, -y, z) of the DVL frame
        return (-sol.velocity[0], -sol.velocity[1], sol.velocity[2])

    # pyserial's socket:// open() discards what is already waiting, so the stream may start at any
    # ensemble: find where, then every following message must be the next ensemble's solution
    first = vels[0]
    k = next(
        i
        for i, ref in enumerate(expected)
        if ref is not None and (first.velocity.x, first.velocity.y, first.velocity.z) == pytest.approx(body(ref))
    )
    for j, m in enumerate(vels[:15]):
        ref = expected[(k + j) % len(expected)]
        assert ref is not None and m.valid == ref.valid
        if ref.valid:
            assert (m.velocity.x, m.velocity.y, m.velocity.z) == pytest.approx(body(ref))
            assert m.altitude_m == pytest.approx(ref.altitude_m)
            assert m.figure_of_merit_mps == pytest.approx(abs(ref.error_mps), rel=1e-6)
            assert np.allclose(m.covariance.reshape(3, 3), np.eye(3) * cfg.dvl.velocity_sigma_mps**2)
    assert drv.handler.framer.counters.bytes_skipped > 0 and drv.counters.disconnects >= 1


def test_pd6_over_a_socket_url() -> None:
    out = _Collect()
    with StreamServer(lambda index, i: WL_BLOCK, rate_hz=40.0) as dev:
        cfg = _config(kind="pd6", pd6_axes="waterlinked", serial_port=f"socket://127.0.0.1:{dev.port}")
        drv = DvlDriver(cfg, out, WallClock())
        with _running(drv):
            assert _wait(lambda: len(out.of("dvl/velocity")) >= 3)
    m = out.of("dvl/velocity")[0]
    assert m.source == "pd6" and m.valid and m.altitude_m == pytest.approx(5.32)
    assert (m.velocity.x, m.velocity.y, m.velocity.z) == pytest.approx((-0.123, 0.42, 2.0))  # yaw 180 mount


def test_a_missing_serial_device_is_retried_not_raised() -> None:
    drv = DvlDriver(_config(kind="pd0", serial_port="/dev/oasis-no-such-dvl"), _Collect(), WallClock())
    with _running(drv):
        assert _wait(lambda: drv.counters.connect_failures >= 2, 5.0)
    assert drv.counters.connects == 0 and "/dev/oasis-no-such-dvl" in drv.counters.last_error


def test_serial_link_reads_everything_waiting_on_a_loop_url() -> None:
    link = _SerialLink("loop://", 115200, 0.1)
    try:
        assert link.read() is None
        link.write(WL_BLOCK)
        got = b""
        while len(got) < len(WL_BLOCK):
            chunk = link.read()
            assert chunk
            got += chunk
        assert got == WL_BLOCK
    finally:
        link.close()


def test_kind_none_is_refused() -> None:
    with pytest.raises(ValueError):
        DvlDriver(_config(kind="none"), _Collect(), WallClock())


def test_a50_dead_reckoning_on_another_time_base_is_stamped_at_reception() -> None:
    from drivers.dvl.driver import _A50Handler

    from . import a50_examples as ex

    drv = DvlDriver(_config(kind="a50"), _Collect(), WallClock())
    handler = drv.handler
    assert isinstance(handler, _A50Handler)
    rx = 1638191471752336 * 1000 + 5_000_000
    out = handler.feed(ex.one_line(ex.VELOCITY) + ex.one_line(ex.DEAD_RECKONING), rx)
    assert [s for s, _ in out] == ["dvl/velocity", "dvl/dead_reckoning"]
    assert msgs.stamp_ns(out[0][1]) == 1638191471563017 * 1000 + 5_000_000  # validity + learnt offset
    assert msgs.stamp_ns(out[1][1]) == rx  # ts 49056.8 s is not Unix time: reception instead
