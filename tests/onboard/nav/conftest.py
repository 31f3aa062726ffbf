"""Shared synthetic dives for the navigation tests (generated once per session; a few seconds)."""

from __future__ import annotations

import pytest

from onboard.config import OasisConfig
from onboard.nav.ekf import EkfComponent
from onboard.harness.synthetic.nav import SensorNoise, run_ekf, simulate


@pytest.fixture(scope="session")
def lawnmower_dive():
    """120 s lawnmower (two legs and turns, ~59 m) with IMU/DVL/depth/attitude noise but no compass bias (a
    constant heading error is the drift only landmarks remove), and the EKF run over it."""
    dive = simulate(120.0, seed=1, imu_hz=50.0, noise=SensorNoise(heading_bias_sigma=0.0))
    ekf = EkfComponent(OasisConfig())
    run = run_ekf(ekf, dive)
    return dive, ekf, run
