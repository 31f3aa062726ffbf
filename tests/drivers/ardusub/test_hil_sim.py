"""Hardware-in-loop: the ArduSub link and driver against the simulator's ArduSub-like emulator
(onboard/harness/sim/emulators/ardusub.py) over UDP on 127.0.0.1, including a forced disconnect."""

from __future__ import annotations

import numpy as np
import pytest

from drivers.ardusub import mav as mavmod
from drivers.ardusub.driver import TelemetryPublisher
from drivers.ardusub.link import CONNECTED, ArduSubLink
from onboard.bus import types as msgs
from onboard.clock import WallClock
from onboard.config import OasisConfig
from tests.drivers.ardusub.test_link import fast_config, free_udp_port, wait_until

sim_runner = pytest.importorskip("onboard.harness.sim.runner", reason="simulator (onboard/harness/sim) not available")
ml = mavmod.mavlink


@pytest.fixture(scope="module")
def hil():
    from onboard.harness.sim.scenario import load_scenario

    port = free_udp_port()
    runner = sim_runner.SimulationRunner(
        load_scenario("run1"), sim_runner.Ports(mavlink=f"udpout:127.0.0.1:{port}"), enable=("mavlink",)
    ).start()
    link = ArduSubLink(fast_config(f"udpin:127.0.0.1:{port}", heartbeat_timeout_s=1.5), WallClock()).start()
    out: list = []
    tp = TelemetryPublisher(OasisConfig(), link, lambda n, m: out.append((n, m, link.clock.now_ns()))).attach()
    try:
        yield runner, link, tp, out
    finally:
        tp.detach()
        link.stop()
        runner.stop()


def test_identity_intervals_and_version_against_the_emulator(hil) -> None:
    runner, link, _, _ = hil
    emu = runner.mavlink
    assert link.wait_connected(10.0)
    assert wait_until(lambda: emu.count("HEARTBEAT") >= 2, 10.0)
    hb = emu.last("HEARTBEAT")
    assert (hb.src_system, hb.src_component) == (1, 197)
    assert hb.fields["type"] == ml.MAV_TYPE_ONBOARD_CONTROLLER and hb.fields["autopilot"] == ml.MAV_AUTOPILOT_INVALID
    # the emulator applied our MAV_CMD_SET_MESSAGE_INTERVAL requests
    want = {
        ml.MAVLINK_MSG_ID_RAW_IMU: 0.01,
        ml.MAVLINK_MSG_ID_ATTITUDE: 0.02,
        ml.MAVLINK_MSG_ID_SCALED_PRESSURE2: 0.1,
        ml.MAVLINK_MSG_ID_SYSTEM_TIME: 1.0,
    }
    assert wait_until(lambda: all(abs((emu.intervals.get(k) or 0) - v) < 1e-9 for k, v in want.items()), 10.0), (
        emu.intervals
    )
    assert wait_until(lambda: link.firmware is not None, 10.0)
    assert str(link.firmware) == "4.5.1" and link.has_odometry


def test_telemetry_values_and_stamps(hil) -> None:
    _, link, tp, out = hil
    assert wait_until(lambda: sum(1 for n, _, _ in out if n == "autopilot/imu") >= 50, 15.0)
    imu = [m for n, m, _ in out if n == "autopilot/imu"]
    acc = np.array([[m.linear_acceleration.x, m.linear_acceleration.y, m.linear_acceleration.z] for m in imu])
    assert np.median(np.linalg.norm(acc, axis=1)) == pytest.approx(9.81, abs=0.5)
    pressures = [m.fluid_pressure for n, m, _ in out if n == "autopilot/pressure"]
    assert pressures and all(100_000 < p < 500_000 for p in pressures)  # a few metres of water
    for n, m, recv in out[-200:]:
        lat = (recv - msgs.stamp_ns(m)) * 1e-9
        assert -1e-4 < lat < 0.5, f"{n}: stamp {lat:.4f} s before arrival"
    # (the emulator answers TIMESYNC on the Unix clock while its telemetry uses the boot clock:
    #  the link notices and keeps the receipt-bound offset instead of a wrong one)
    assert link.timesync.state().source in ("timesync", "receipt (timesync inconsistent)")


def test_vision_position_estimate_reaches_the_emulator(hil) -> None:
    runner, link, _, _ = hil
    assert link.wait_connected(10.0)
    for i in range(3):
        assert link.send(
            "vision_position_estimate", 1_000_000 + i, 1.0, 2.0, 3.0, 0.0, 0.0, 0.1, [float("nan")] + [0.0] * 20, 0
        )
    assert runner.mavlink.wait_for("VISION_POSITION_ESTIMATE", 3, timeout_s=5.0)
    got = runner.mavlink.last("VISION_POSITION_ESTIMATE")
    assert (got.src_system, got.src_component) == (1, 197) and got.fields["x"] == pytest.approx(1.0)


def test_forced_disconnect_and_reconnect(hil) -> None:
    runner, link, _, out = hil
    assert link.wait_connected(10.0)
    losses = link.counters.heartbeat_losses
    runner.restart("mavlink", down_s=2.5)  # the autopilot drops off the link (power cycle)
    assert link.counters.heartbeat_losses == losses + 1  # noticed while it was down (timeout 1.5 s)
    assert wait_until(lambda: link.state == CONNECTED, 10.0)
    n = len(out)
    assert wait_until(lambda: len(out) > n + 20, 10.0)  # telemetry flows again, nothing crashed
    assert link.counters.parse_failures == 0 and link.counters.callback_failures == 0
