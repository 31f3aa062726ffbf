"""DVL altitude -> DISTANCE_SENSOR (onboard/autopilot/rangefinder.py) through the MAVLink output's shared link,
decoded by pymavlink on the simulator's ArduSub emulator; the auto mode's Water Linked extension probe."""

from __future__ import annotations

import json
import math
import threading
import time
from http.server import BaseHTTPRequestHandler, HTTPServer

import numpy as np
import pytest

from drivers.ardusub.link import ArduSubLink
from onboard.autopilot.rangefinder import DistanceSensorOutput, distance_sensor_wanted
from onboard.bus import types as m
from onboard.bus.session import free_tcp_port
from onboard.clock import WallClock
from onboard.config import OasisConfig
from onboard.harness.sim.core import Simulation
from onboard.harness.sim.emulators.ardusub import ML, ArduSubEmulator
from onboard.harness.sim.emulators.base import SimClock
from onboard.harness.sim.scenario import load_scenario
from onboard.service.factories import autopilot_output


def _dvl(altitude: float, valid: bool = True):
    return m.DvlVelocity(
        header=m.header(time.time_ns(), "body"),
        velocity=m.vector3((0.2, 0.0, 0.0)),
        covariance=m.f64(np.eye(3).reshape(-1) * 1e-4, 9),
        valid=valid,
        figure_of_merit_mps=0.004,
        altitude_m=altitude,
        source="test",
    )


class _Recorder:
    def __init__(self) -> None:
        self.sent = []

    def send(self, msg) -> bool:
        self.sent.append(msg)
        return True


def test_only_valid_finite_in_range_altitudes_go_out_at_most_at_the_rate():
    cfg = OasisConfig()
    cfg.rangefinder.rate_hz = 2.0
    clock = [100.0]
    out = DistanceSensorOutput(cfg, rec := _Recorder(), monotonic=lambda: clock[0])
    for alt, valid in ((4.8, False), (float("nan"), True), (0.02, True), (60.0, True)):
        assert not out.handle(_dvl(alt, valid))
    assert out.skipped == 4 and not rec.sent
    assert out.handle(_dvl(4.83))
    clock[0] += 0.2
    assert not out.handle(_dvl(4.9)) and out.thinned == 1
    clock[0] += 0.4
    assert out.handle(_dvl(4.91))
    assert [s.current_distance for s in rec.sent] == [483, 491]
    s = rec.sent[0]
    assert (s.orientation, s.min_distance, s.max_distance, s.type) == (
        ML.MAV_SENSOR_ROTATION_PITCH_270,
        5,
        5000,
        ML.MAV_DISTANCE_SENSOR_ULTRASOUND,
    )


def _serve(body: dict) -> HTTPServer:
    class H(BaseHTTPRequestHandler):
        def do_GET(self) -> None:
            data = json.dumps(body).encode()
            self.send_response(200)
            self.send_header("Content-Length", str(len(data)))
            self.end_headers()
            self.wfile.write(data)

        def log_message(self, *a) -> None:
            pass

    srv = HTTPServer(("127.0.0.1", 0), H)
    threading.Thread(target=srv.serve_forever, daemon=True).start()
    return srv


def test_auto_stays_quiet_while_the_water_linked_extension_runs():
    cfg = OasisConfig()
    cfg.rangefinder.wl_extension_url = f"http://127.0.0.1:{free_tcp_port()}/register_service"  # nothing there
    assert distance_sensor_wanted(cfg)
    srv = _serve({"name": "DVL", "description": "Water Linked DVL A-50", "company": "Blue Robotics"})
    try:
        cfg.rangefinder.wl_extension_url = f"http://127.0.0.1:{srv.server_address[1]}/register_service"
        assert not distance_sensor_wanted(cfg)
        cfg.rangefinder.distance_sensor = "on"
        assert distance_sensor_wanted(cfg)
    finally:
        srv.shutdown()
        srv.server_close()
    other = _serve({"name": "Ping Viewer"})
    try:
        cfg.rangefinder.distance_sensor = "auto"
        cfg.rangefinder.wl_extension_url = f"http://127.0.0.1:{other.server_address[1]}/register_service"
        assert distance_sensor_wanted(cfg)
    finally:
        other.shutdown()
        other.server_close()


@pytest.mark.slow
def test_the_output_unit_sends_distance_sensor_that_the_autopilot_decodes():
    port = free_tcp_port()
    sim = Simulation(
        load_scenario(
            "run3",
            [
                "camera.width=160",
                "camera.height=120",
                "camera.fx=95.35",
                "camera.fy=96.025",
                "camera.cx=80.0",
                "camera.cy=60.0",
            ],
        )
    )
    emu = ArduSubEmulator(sim, SimClock(), endpoint=f"udpout:127.0.0.1:{port}")
    emu.start()
    cfg = OasisConfig()
    cfg.autopilot.endpoint = f"udpin:127.0.0.1:{port}"
    cfg.rangefinder.distance_sensor = "on"
    link = ArduSubLink(cfg.autopilot, WallClock()).start()
    comp = autopilot_output(cfg, link)
    try:
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline and not emu.count("DISTANCE_SENSOR"):
            comp.handle("dvl/velocity", _dvl(3.27))
            time.sleep(0.25)
        got = emu.last("DISTANCE_SENSOR")
        assert got is not None, "the emulator decoded no DISTANCE_SENSOR"
        assert got.fields["current_distance"] == 327 and got.fields["orientation"] == ML.MAV_SENSOR_ROTATION_PITCH_270
        assert got.src_system == cfg.autopilot.source_system and math.isclose(got.fields["max_distance"], 5000)
    finally:
        link.stop()
        emu.stop()
