"""Hardware-in-loop: the camera driver against the simulator's MJPEG-over-HTTP camera
(onboard/harness/sim/emulators/mjpeg.py), including a forced disconnect (emulator restart)."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from drivers.camera.driver import CameraDriver
from onboard.bus import types as msgs
from onboard.bus.session import free_tcp_port
from onboard.clock import WallClock
from onboard.config import CameraConfig, OasisConfig
from tests.drivers.camera.test_driver import Collector, wait_until

sim_runner = pytest.importorskip("onboard.harness.sim.runner", reason="simulator (onboard/harness/sim) not available")


def test_camera_driver_against_the_simulated_camera_with_restart() -> None:
    from onboard.harness.sim.scenario import load_scenario

    runner = sim_runner.SimulationRunner(
        load_scenario("run1"), sim_runner.Ports(camera_http=free_tcp_port()), enable=("camera",)
    ).start()
    cfg = CameraConfig(source=runner.camera.url, rate_hz=5.0, timeout_s=1.0, reconnect_max_s=0.5)
    out = Collector()
    cam = CameraDriver(OasisConfig(camera=cfg), out, WallClock()).start()
    try:
        assert wait_until(lambda: len(out.get("camera/image")) >= 3, 20.0), cam.counters
        runner.restart("camera", down_s=1.5)  # the camera stream drops and comes back
        n = len(out.get("camera/image"))
        assert wait_until(lambda: len(out.get("camera/image")) >= n + 3, 20.0), cam.counters
    finally:
        cam.stop()
        runner.stop()
    assert cam.counters.disconnects >= 1 and cam.counters.connects >= 2
    images = out.get("camera/image")
    img = cv2.imdecode(np.asarray(images[-1].data), cv2.IMREAD_COLOR)
    assert img.shape == (cfg.height, cfg.width, 3) and img.std() > 1.0  # a rendered scene, not a blank
    stamps = [msgs.stamp_ns(m) for m in images]
    assert stamps == sorted(stamps)
