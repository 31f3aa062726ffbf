"""``oasis driver ardusub`` end to end: fake ArduSub over UDP -> link -> Zenoh -> a subscriber."""

from __future__ import annotations

import threading
import time

import pytest

from drivers.ardusub import driver
from onboard.bus import types as msgs
from onboard.config import OasisConfig, from_dict
from tests.drivers.ardusub.peer import FakeAutopilot
from tests.drivers.ardusub.test_link import free_udp_port, wait_until


def test_driver_publishes_streams_and_health(zenoh_pair) -> None:
    a, b = zenoh_pair
    port = free_udp_port()
    cfg: OasisConfig = from_dict({"autopilot": {"endpoint": f"udpin:127.0.0.1:{port}", "timesync_hz": 5.0}})
    got: dict[str, list] = {}
    lock = threading.Lock()

    def keep(name: str):
        def cb(msg) -> None:
            with lock:
                got.setdefault(name, []).append(msg)

        return cb

    for name in ("autopilot/imu", "autopilot/attitude", "autopilot/pressure"):
        b.subscribe(name, keep(name))
    b.subscribe("health/{component}", keep("health"), component="driver_ardusub")
    time.sleep(0.5)  # let the subscriptions reach the publisher's session
    peer = FakeAutopilot(f"udpout:127.0.0.1:{port}", a.clock).start()
    stop = threading.Event()
    th = threading.Thread(target=driver.run_driver, args=(cfg, a, stop, None), daemon=True)
    th.start()
    try:
        assert wait_until(
            lambda: (
                all(len(got.get(n, [])) >= 10 for n in ("autopilot/imu", "autopilot/attitude", "autopilot/pressure"))
                and len(got.get("health", [])) >= 2
            ),
            20.0,
        )
    finally:
        stop.set()
        th.join(5.0)
        peer.stop()
    assert not th.is_alive()

    def stopped_reported() -> bool:
        with lock:
            return got["health"][-1].state == 4  # the last report: STOPPED (delivered asynchronously)

    assert wait_until(stopped_reported, 20.0)
    with lock:
        imu = got["autopilot/imu"][-1]
        health = got["health"][-2]
        att = got["autopilot/attitude"][-1]
    assert imu.header.frame_id == "body" and imu.linear_acceleration.z == pytest.approx(-9.80665)
    assert health.component == "driver_ardusub" and health.state == 0, health.status
    assert "connected" in health.status and "ArduSub 4.5.2" in health.status
    rates = dict(zip(health.input_names, health.input_rates_hz))
    assert rates["mavlink/RAW_IMU"] > 10 and rates["mavlink/ATTITUDE"] > 10
    # stamps are measurement times on the bus clock: close to (and not after) now
    assert 0 <= a.clock.now_ns() - msgs.stamp_ns(att) < 5e9
