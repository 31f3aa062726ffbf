"""Hardware-in-loop: the DVL driver against the simulator's live A50 emulator on 127.0.0.1, publishing on a
real Zenoh bus, with commands answered and a forced disconnect survived. Skips while the emulator is absent."""

from __future__ import annotations

import argparse
import threading
import time
from collections.abc import Callable, Iterator
from typing import Any

import pytest

pytest.importorskip("onboard.harness.sim.emulators.a50")

from drivers.dvl.driver import DvlDriver, run_driver  # noqa: E402
from onboard.harness.sim.runner import Ports, SimulationRunner  # noqa: E402
from onboard.harness.sim.scenario import load_scenario  # noqa: E402
from onboard import config as oconfig  # noqa: E402
from onboard.bus import types as msgs  # noqa: E402
from onboard.bus.session import free_tcp_port  # noqa: E402
from onboard.clock import WallClock  # noqa: E402


def _wait(pred: Callable[[], bool], timeout: float = 15.0) -> bool:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if pred():
            return True
        time.sleep(0.02)
    return pred()


@pytest.fixture(scope="module")
def emulator() -> Iterator[SimulationRunner]:
    ports = Ports(oculus_tcp=0, dvl_tcp=free_tcp_port(), camera_http=0)
    runner = SimulationRunner(load_scenario("run3"), ports, enable=("dvl",))
    runner.start()
    try:
        yield runner
    finally:
        runner.stop()


def _config(runner: SimulationRunner) -> oconfig.OasisConfig:
    return oconfig.from_dict(
        {
            "dvl": {
                "kind": "a50",
                "address": "127.0.0.1",
                "port": runner.dvl.port,
                "data_timeout_s": 2.0,
                "reconnect_max_s": 1.0,
            }
        }
    )


@pytest.mark.slow  # builds the simulated world (~3 s) and runs it live
def test_a50_driver_against_the_emulator_over_zenoh_with_a_power_cycle(
    zenoh_pair: tuple[Any, Any], emulator: SimulationRunner
) -> None:
    a, b = zenoh_pair
    vel: list[tuple[Any, int]] = []
    dr: list[Any] = []
    b.subscribe("dvl/velocity", lambda m: vel.append((m, time.time_ns())))
    b.subscribe("dvl/dead_reckoning", dr.append)
    cfg = _config(emulator)
    stop = threading.Event()
    result: list[int] = []
    args = argparse.Namespace(send=[("reset_dead_reckoning", None)])
    t = threading.Thread(target=lambda: result.append(run_driver(cfg, a, stop, args)), daemon=True)
    t.start()
    try:
        assert _wait(lambda: sum(m.valid for m, _ in vel) >= 3 and len(dr) >= 1), f"{len(vel)} velocities"
        m, t_rx = next((m, t_rx) for m, t_rx in reversed(vel) if m.valid)
        assert m.header.frame_id == "body" and m.source == "a50" and 0.5 < m.altitude_m < 3.0
        speed = (m.velocity.x**2 + m.velocity.y**2 + m.velocity.z**2) ** 0.5
        assert speed < 3.0 and m.covariance[0] > 0 and m.figure_of_merit_mps >= 0
        assert 0 <= (t_rx - msgs.stamp_ns(m)) * 1e-9 < 1.0  # time of validity, just before reception
        assert dr[-1].header.frame_id == "dvl_odom"
        assert any(c.get("command") == "reset_dead_reckoning" for c in emulator.dvl.commands_received)
        # forced disconnect: power cycle the emulator; the driver reconnects and resumes
        n = len(vel)
        emulator.restart("dvl", down_s=0.5)
        assert _wait(lambda: len(vel) >= n + 5)
        assert _wait(
            lambda: sum(c.get("command") == "reset_dead_reckoning" for c in emulator.dvl.commands_received) >= 2
        )  # re-sent after the reconnect
    finally:
        stop.set()
        t.join(8.0)
    assert not t.is_alive() and result == [0]


@pytest.mark.slow  # builds the simulated world (~3 s) and runs it live
def test_a50_commands_against_the_emulator(emulator: SimulationRunner) -> None:
    drv = DvlDriver(_config(emulator), lambda s, m: None, WallClock())
    stop = threading.Event()
    t = threading.Thread(target=drv.run, args=(stop,), daemon=True)
    t.start()
    try:
        assert _wait(lambda: drv.connected)
        r = drv.command("get_config", timeout_s=5.0)
        assert r is not None and r.success and r.result["range_mode"] == "auto"
        r = drv.command("set_config", {"dark_mode_enabled": True}, timeout_s=5.0)
        assert r is not None and r.success
        r = drv.command("get_config", timeout_s=5.0)
        assert r is not None and r.result["dark_mode_enabled"] is True
        r = drv.command("trigger_ping", timeout_s=5.0)
        assert r is not None and not r.success and r.error_message  # acoustics are on: refused, reported
        r = drv.command("get_version_info", timeout_s=5.0)
        assert r is not None and r.success and r.result["version_short"]
    finally:
        drv.command("set_config", {"dark_mode_enabled": False}, timeout_s=2.0)
        stop.set()
        t.join(5.0)
    assert drv.counters.responses >= 5 and drv.handler.stream.counters.garbage == 0
