"""Hardware-in-loop: the Oculus driver against the simulator's live Oculus emulator on 127.0.0.1, publishing
on a real Zenoh bus; a forced disconnect (emulator power cycle) is survived. Skips while the emulator is absent."""

from __future__ import annotations

import argparse
import math
import threading
import time
from collections.abc import Callable, Iterator
from typing import Any

import numpy as np
import pytest

pytest.importorskip("onboard.harness.sim.emulators.oculus")

from drivers.oculus.driver import OculusDriver, run_driver  # noqa: E402
from onboard.harness.sim.runner import Ports, SimulationRunner  # noqa: E402
from onboard.harness.sim.scenario import load_scenario  # noqa: E402
from onboard import config as oconfig  # noqa: E402
from onboard.bus.session import free_tcp_port  # noqa: E402
from onboard.clock import WallClock  # noqa: E402

from .standin import free_udp_port  # noqa: E402


def _wait(pred: Callable[[], bool], timeout: float = 15.0) -> bool:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if pred():
            return True
        time.sleep(0.02)
    return pred()


@pytest.fixture(scope="module")
def emulator() -> Iterator[SimulationRunner]:
    ports = Ports(oculus_tcp=free_tcp_port(), oculus_status_port=free_udp_port(), dvl_tcp=0, camera_http=0)
    # the driver is tested against an M750d (130/70 deg apertures); Run 3 itself carries the paper's M1200d
    runner = SimulationRunner(
        load_scenario("run3", ["sonar.model=M750d"]), ports, enable=("oculus",), status_period_s=0.2
    )
    runner.start()
    try:
        yield runner
    finally:
        runner.stop()


def _pings(got: list[Any]) -> Any:
    """publish(stream, msg) of the driver: every message is a sonar/ping, collected in ``got``."""

    def publish(stream: str, msg: Any) -> None:
        assert stream == "sonar/ping"
        got.append(msg)

    return publish


def _config(runner: SimulationRunner, **sonar: Any) -> oconfig.OasisConfig:
    values = {
        "address": "",
        "status_port": runner.ports.oculus_status_port,
        "tcp_port": runner.oculus.port,
        "model": "M750d",
        "data_timeout_s": 2.0,
        "status_timeout_s": 2.0,
        "reconnect_max_s": 1.0,
    }
    values.update(sonar)
    return oconfig.from_dict({"sonar": values})


@pytest.mark.slow  # builds the simulated world (~3 s) and runs it live
def test_driver_against_the_emulator_over_zenoh_with_a_power_cycle(
    zenoh_pair: tuple[Any, Any], emulator: SimulationRunner
) -> None:
    a, b = zenoh_pair
    pings: list[Any] = []
    b.subscribe("sonar/ping", pings.append)
    cfg = _config(
        emulator, fire_version=2, frequency_mode=1, range_m=6.0, bits=16, beams=512, gain_rows=True, ping_rate=1
    )
    stop = threading.Event()
    result: list[int] = []
    t = threading.Thread(
        target=lambda: result.append(run_driver(cfg, a, stop, argparse.Namespace(status_bind="127.0.0.1"))), daemon=True
    )
    t.start()
    try:
        assert _wait(lambda: len(pings) >= 3), f"got {len(pings)} pings"
        m = pings[-1]
        assert m.device_model == "M750d" and m.master_mode == 1 and m.n_beams == 512 and m.bytes_per_sample == 2
        assert m.range_m == 6.0 and m.n_ranges * m.range_resolution_m == pytest.approx(6.0, rel=0.02)
        assert m.image.size == m.n_ranges * m.n_beams * 2 and m.row_gains.size == m.n_ranges
        assert m.horizontal_aperture_rad == pytest.approx(math.radians(130.0))
        span = float(m.bearings_rad.max() - m.bearings_rad.min())
        assert span == pytest.approx(math.radians(130.0), abs=math.radians(1.0))
        assert np.frombuffer(m.image.tobytes(), "<u2").max() > 1000  # echoes in the 16-bit image
        ids = [p.ping_id for p in pings]
        assert ids == sorted(ids)
        # forced disconnect: the emulator power-cycles (forgets its configuration), the driver reconnects
        fires = emulator.oculus.counters.fire_messages
        n = len(pings)
        emulator.restart("oculus", down_s=0.5)
        assert _wait(lambda: emulator.oculus.counters.fire_messages > fires and len(pings) >= n + 3)
    finally:
        stop.set()
        t.join(8.0)
    assert not t.is_alive() and result == [0]


@pytest.mark.slow  # builds the simulated world (~3 s) and runs it live
def test_v1_high_frequency_8_bit_against_the_emulator(emulator: SimulationRunner) -> None:
    got: list[Any] = []
    cfg = _config(emulator, fire_version=1, frequency_mode=2, range_m=4.0, bits=8, beams=256, gain_percent=50.0)
    drv = OculusDriver(cfg, _pings(got), WallClock(), status_bind="127.0.0.1")
    stop = threading.Event()
    t = threading.Thread(target=drv.run, args=(stop,), daemon=True)
    t.start()
    try:
        assert _wait(lambda: len(got) >= 2 and got[-1].master_mode == 2 and got[-1].n_beams == 256)
    finally:
        stop.set()
        t.join(5.0)
    m = got[-1]
    assert m.bytes_per_sample == 1 and m.row_gains.size == 0 and m.range_m == 4.0
    assert m.horizontal_aperture_rad == pytest.approx(math.radians(70.0))  # M750d HF
    assert m.gain_percent == pytest.approx(70.0)  # HF echo: 40 + 0.6 x 50 %, as the firmware clamps it
    assert drv.counters.decode_failures == 0 and drv.counters.status_received > 0
