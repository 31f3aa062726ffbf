"""The EKF over short simulated dives (onboard/harness/sim offline MCAP) in the LockstepPipeline, against ground truth."""

from __future__ import annotations

import math

import numpy as np
import pytest

from onboard.bus.recording import RecordingReader
from onboard.harness.eval.metrics import Trajectory, ape_translation
from onboard.nav.ekf import EkfComponent
from onboard.runtime import HEALTH_OK, LockstepPipeline

pytestmark = pytest.mark.slow(seconds=40)  # simulates whole dives through the EKF

offline = pytest.importorskip(
    "onboard.harness.sim.offline", reason="the simulator (onboard/harness/sim) is not available"
)
scenario_mod = pytest.importorskip("onboard.harness.sim.scenario")

NAV_STREAMS = ["autopilot/imu", "autopilot/attitude", "autopilot/pressure", "dvl/velocity", "nav/fix", "sim/truth_pose"]


def _trajectory(odoms: list) -> Trajectory:
    stamps = [o[0] for o in odoms]
    pos = [(m.pose.pose.position.x, m.pose.pose.position.y, m.pose.pose.position.z) for _, m in odoms]
    q = [
        (m.pose.pose.orientation.w, m.pose.pose.orientation.x, m.pose.pose.orientation.y, m.pose.pose.orientation.z)
        for _, m in odoms
    ]
    return Trajectory.sorted_unique(stamps, pos, q)


# the simulator's unmodelled drift sources (pool magnetic field, heading walk, DVL scale and mount yaw errors),
# switched off where a test checks the EKF against the error model it has (white noise + constant compass error)
NO_UNMODELLED_DRIFT = [
    "attitude.magnetic_disturbance_deg=0",
    "attitude.heading_walk_deg_per_sqrt_min=0",
    "dvl.scale_error_percent=0",
    "dvl.mount_yaw_error_deg=0",
]


def run_dive(tmp_path, name: str, duration_s: float, overrides: tuple[str, ...] = ()):
    # camera and sonar at their lowest rates: this test is about navigation, they only cost time
    sc = scenario_mod.load_scenario(
        name, [f"duration_s={duration_s}", "camera.rate_hz=0.1", "sonar.rate_hz=0.5", *overrides]
    )
    path = tmp_path / f"{name}.mcap"
    offline.write_recording(sc, path)
    ekf = EkfComponent(sc.oasis_config())
    est, truth = [], []

    def tap(stream: str, stamp: int, msg) -> None:
        if stream == "nav/odometry":
            est.append((stamp, msg))
        elif stream == "sim/truth_pose":
            truth.append((stamp, msg))

    pipe = LockstepPipeline([ekf])
    pipe.taps.append(tap)
    with RecordingReader(path) as reader:
        pipe.run(reader.decoded(NAV_STREAMS))
    return sc, ekf, _trajectory(est), _trajectory(truth), est


def test_dvl_dead_reckoning_on_a_simulated_pool_dive(tmp_path):
    """Run 1 (pool, DVL at 8 Hz with lock losses, compass off by a constant 1.5 deg), first 60 s."""
    sc, ekf, est, ref, odoms = run_dive(tmp_path, "run1", 60.0, tuple(NO_UNMODELLED_DRIFT))
    assert ekf.stats.stale == 0 and ekf.stats.imu_out_of_order == 0 and ekf.stats.malformed == 0
    assert ekf.stats.dvl_used > 400
    ape = ape_translation(ref, est, align="origin", max_diff_s=0.02, sync="interpolate")
    distance = ref.path_length_m()
    print(f"run1 60 s, {distance:.1f} m: APE (origin-aligned) RMSE {ape.rmse:.3f} m, max {ape.stats.max:.3f} m")
    assert distance > 15.0
    assert ape.rmse < 0.02 * distance
    # the error is inside the filter's own (compass-bias aware) covariance
    C = np.asarray(odoms[-1][1].pose.covariance).reshape(6, 6)[:2, :2]
    e = ape.aligned_est.positions[-1, :2] - ape.association.ref.positions[-1, :2]
    assert float(e @ np.linalg.solve(C, e)) < 13.8  # chi2(2) 99.9 %
    assert ekf.health_status()[0] == HEALTH_OK


def test_absolute_fixes_on_a_simulated_tank_dive(tmp_path):
    """Run 5 (outdoor tank, 1 Hz absolute fixes of 0.15 m, no DVL): the EKF follows the fixes in their frame."""
    sc, ekf, est, ref, _ = run_dive(tmp_path, "run5", 40.0)
    assert ekf.absolute and ekf.stats.fix_used >= 35
    settled = est.between(est.stamps_ns[0] + 5_000_000_000)
    ape = ape_translation(ref, settled, align="none", max_diff_s=0.02, sync="interpolate")
    print(f"run5 40 s absolute: APE (unaligned, after 5 s) RMSE {ape.rmse:.3f} m, max {ape.stats.max:.3f} m")
    assert ape.rmse < 0.4
    assert math.isfinite(ape.stats.max) and ape.stats.max < 1.0
