"""The Oculus driver over real sockets on 127.0.0.1: discovery, fire message, decode, publish on a real
Zenoh bus, and the reconnect rules (forced disconnect, data timeout, status timeout, standby)."""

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

from drivers.oculus import protocol as P
from drivers.oculus.driver import OculusDriver, run_driver
from onboard import config as oconfig
from onboard.clock import WallClock

from . import wire
from .standin import OculusStandIn, free_udp_port


def _wait(pred: Callable[[], bool], timeout: float = 10.0) -> bool:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if pred():
            return True
        time.sleep(0.02)
    return pred()


@pytest.fixture(scope="module")
def capture(shared_data: Path) -> list[bytes]:
    return wire.capture_messages(shared_data)


def _pings(got: list[Any]) -> Any:
    """publish(stream, msg) of the driver: every message is a sonar/ping, collected in ``got``."""

    def publish(stream: str, msg: Any) -> None:
        assert stream == "sonar/ping"
        got.append(msg)

    return publish


def _config(standin: OculusStandIn, **sonar: Any) -> oconfig.OasisConfig:
    values = {
        "address": "",
        "status_port": standin.status_port,
        "tcp_port": standin.tcp_port,
        "model": "M1200d",
        "frequency_mode": 2,
        "range_m": 2.0,
        "data_timeout_s": 0.5,
        "status_timeout_s": 0.5,
        "reconnect_max_s": 1.0,
    }
    values.update(sonar)
    return oconfig.from_dict({"sonar": values})


@contextmanager
def _running(driver: OculusDriver) -> Iterator[threading.Thread]:
    stop = threading.Event()
    t = threading.Thread(target=driver.run, args=(stop,), daemon=True)
    t.start()
    try:
        yield t
    finally:
        stop.set()
        t.join(5.0)
        assert not t.is_alive(), "driver did not stop"


def test_driver_publishes_real_pings_on_zenoh_and_survives_a_forced_disconnect(
    zenoh_pair: tuple[Any, Any], capture: list[bytes]
) -> None:
    a, b = zenoh_pair
    pings: list[Any] = []
    health: list[Any] = []
    b.subscribe("sonar/ping", pings.append)
    b.subscribe("health/{component}", health.append, component="driver_oculus")
    with OculusStandIn(capture, free_udp_port()) as dev:
        cfg = _config(dev)
        stop = threading.Event()
        result: list[int] = []
        t = threading.Thread(
            target=lambda: result.append(run_driver(cfg, a, stop, argparse.Namespace(status_bind="127.0.0.1"))),
            daemon=True,
        )
        t.start()
        try:
            assert _wait(lambda: len(pings) >= 3), f"got {len(pings)} pings"
            # what arrived over Zenoh is the real capture, decoded
            by_id = {P.decode_simple_ping(m).ping_id: P.decode_simple_ping(m) for m in capture}
            for msg in pings[:3]:
                ref = by_id[msg.ping_id]
                assert msg.n_beams == 256 and msg.n_ranges == 703 and msg.device_model == "M1200d"
                assert np.array_equal(msg.image.reshape(703, 256), ref.image)
                assert np.allclose(msg.bearings_rad, ref.bearings_rad, atol=1e-6)
                assert msg.header.frame_id == "sonar"
            stamps = [m.header.stamp.sec * 10**9 + m.header.stamp.nanosec for m in pings[:3]]
            assert stamps == sorted(stamps) and abs(stamps[0] - time.time_ns()) < 30 * 10**9
            # the fire message the sonar received is the configured one, v2
            f = wire.fire_fields(dev.fire_messages[0])
            assert f["length"] == 89 and f["version"] == 2 and f["master_mode"] == 2 and f["range"] == 2.0
            # forced disconnect: the driver reconnects, re-sends the configuration and keeps publishing
            before = len(pings)
            dev.drop_after = 1
            assert _wait(lambda: dev.connections >= 2 and len(dev.fire_messages) >= 2, 10.0)
            assert _wait(lambda: len(pings) >= before + 3, 10.0)
            assert dev.fire_messages[1] == dev.fire_messages[0]
            assert _wait(lambda: any(h.component == "driver_oculus" and h.processed > 0 for h in health), 5.0)
        finally:
            stop.set()
            t.join(8.0)
        assert not t.is_alive() and result == [0]


def test_fire_message_reaches_the_sonar_and_garbage_is_counted(capture: list[bytes]) -> None:
    got: list[Any] = []
    with OculusStandIn(capture, free_udp_port()) as dev:
        drv = OculusDriver(
            _config(dev, fire_version=1, bits=16, gain_rows=True, beams=512),
            _pings(got),
            WallClock(),
            status_bind="127.0.0.1",
        )
        with _running(drv):
            assert _wait(lambda: len(got) >= 2)
        f = wire.fire_fields(dev.fire_messages[0])
        assert f["length"] == 53 and f["version"] == 1 and f["flags"] == 0x01 | 0x02 | 0x04 | 0x08 | 0x40
    c = drv.counters
    assert c.pings >= 2 and c.dummies >= 1 and c.decode_failures == 0 and c.status_received >= 1
    assert drv.framer.counters.bytes_skipped > 0  # the stand-in's garbage, skipped and counted
    assert drv.address == "127.0.0.1"  # discovered from the status broadcast


def test_no_tcp_data_for_the_timeout_reconnects(capture: list[bytes]) -> None:
    got: list[Any] = []
    with OculusStandIn(capture, free_udp_port()) as dev:
        drv = OculusDriver(_config(dev), _pings(got), WallClock(), status_bind="127.0.0.1")
        with _running(drv):
            assert _wait(lambda: len(got) >= 1)
            dev.send_data.clear()  # link stays open, the sonar goes silent
            assert _wait(lambda: drv.counters.data_timeouts >= 1, 5.0)
            dev.send_data.set()
            assert _wait(lambda: dev.connections >= 2 and drv.connected, 5.0)
            n = len(got)
            assert _wait(lambda: len(got) > n, 5.0)
    assert drv.counters.status_timeouts == 0


def test_no_status_for_the_timeout_reconnects_after_rediscovery(capture: list[bytes]) -> None:
    got: list[Any] = []
    with OculusStandIn(capture, free_udp_port()) as dev:
        drv = OculusDriver(_config(dev), _pings(got), WallClock(), status_bind="127.0.0.1")
        with _running(drv):
            assert _wait(lambda: len(got) >= 1)
            dev.send_status.clear()
            assert _wait(lambda: drv.counters.status_timeouts >= 1, 5.0)
            time.sleep(0.6)
            assert dev.connections == 1  # no status, no sonar: waiting for a broadcast
            dev.send_status.set()
            assert _wait(lambda: dev.connections >= 2, 5.0)
            n = len(got)
            assert _wait(lambda: len(got) > n, 5.0)


def test_standby_dummies_keep_the_link_alive(capture: list[bytes]) -> None:
    got: list[Any] = []
    with OculusStandIn(capture, free_udp_port()) as dev:
        dev.standby = True
        drv = OculusDriver(_config(dev, ping_rate=5), _pings(got), WallClock(), status_bind="127.0.0.1")
        with _running(drv):
            assert _wait(lambda: drv.counters.dummies >= 10, 5.0)
            time.sleep(1.0)  # twice the data timeout: dummies count as data
            assert drv.counters.data_timeouts == 0 and dev.connections == 1 and drv.connected
            state, text = drv.health_status()
            assert state == 0 and "standby" in text
            assert wire.fire_fields(dev.fire_messages[0])["ping_rate"] == 5
    assert got == []


def test_configured_address_and_a_refused_connection_back_off(capture: list[bytes]) -> None:
    with OculusStandIn(capture, free_udp_port()) as dev:
        cfg = _config(dev, address="127.0.0.1", tcp_port=1)  # nothing listens on port 1
    drv = OculusDriver(cfg, _pings([]), WallClock(), status_bind="127.0.0.1")
    with _running(drv):
        assert _wait(lambda: drv.counters.connect_failures >= 2, 5.0)
    assert drv.counters.connects == 0 and "failed" in drv.counters.last_error


def test_config_update_resends_the_fire_message(capture: list[bytes]) -> None:
    got: list[Any] = []
    with OculusStandIn(capture, free_udp_port()) as dev:
        cfg = _config(dev)
        drv = OculusDriver(cfg, _pings(got), WallClock(), status_bind="127.0.0.1")
        with _running(drv):
            assert _wait(lambda: len(got) >= 1)
            drv.update_config(oconfig.from_dict({"sonar": {**oconfig.asdict(cfg)["sonar"], "gain_percent": 80.0}}))
            assert _wait(lambda: len(dev.fire_messages) >= 2, 5.0)
        assert wire.fire_fields(dev.fire_messages[-1])["gain"] == 80.0 and dev.connections == 1
