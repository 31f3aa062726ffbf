"""Fixtures for the simulator tests: shared scenarios and simulations (session scope), small cameras."""

from __future__ import annotations

import pytest

from onboard.harness.sim.scenario import load_scenario

SMALL_CAMERA = [
    "camera.width=320",
    "camera.height=240",
    "camera.fx=190.7",
    "camera.fy=192.05",
    "camera.cx=160.0",
    "camera.cy=120.0",
]
TINY_CAMERA = [
    "camera.width=160",
    "camera.height=120",
    "camera.fx=95.35",
    "camera.fy=96.025",
    "camera.cx=80.0",
    "camera.cy=60.0",
]


@pytest.fixture(scope="session")
def run3():
    return load_scenario("run3")


@pytest.fixture(scope="session")
def run3_sim(run3):
    """run3 at full camera size, shared (rendering is a pure function of time and frame index)."""
    from onboard.harness.sim.core import Simulation

    return Simulation(run3)


@pytest.fixture(scope="session")
def small_sim():
    """run3 with a 320x240 camera, for emulator tests (cheap frames)."""
    from onboard.harness.sim.core import Simulation

    return Simulation(load_scenario("run3", SMALL_CAMERA))
