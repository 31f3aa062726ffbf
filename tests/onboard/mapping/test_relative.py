"""Relative motion between odometry messages: pose algebra, covariance convention and conservativeness."""

from __future__ import annotations

import math

import gtsam
import numpy as np
import pytest

from onboard.bus import types as msgs
from onboard.config import OasisConfig
from onboard.frames import quat_from_rot, rot_from_rpy, so3_log
from onboard.mapping.relative import RelativeMotionAccumulator, relative_motion


def odom(stamp_s: float, xyz, rpy, pose_cov=None, twist_cov=None):
    pc = np.eye(6) * 1e-6 if pose_cov is None else pose_cov
    tc = np.eye(6) * 1e-8 if twist_cov is None else twist_cov
    stamp = int(stamp_s * 1e9)
    return msgs.Odometry(
        header=msgs.header(stamp, "world"),
        child_frame_id="body",
        pose=msgs.PoseWithCovariance(
            pose=msgs.Pose(position=msgs.point(xyz), orientation=msgs.quaternion(quat_from_rot(rot_from_rpy(*rpy)))),
            covariance=msgs.f64(pc, 36),
        ),
        twist=msgs.TwistWithCovariance(
            twist=msgs.Twist(linear=msgs.vector3((0, 0, 0)), angular=msgs.vector3((0, 0, 0))),
            covariance=msgs.f64(tc, 36),
        ),
    )


def test_relative_pose_hand_worked():
    # a: at (1, 1, 5) heading east (yaw 90 deg). b: 1 m further east, heading south (yaw 180 deg).
    # In a's body frame b is 1 m straight ahead (x), rotated by +90 deg about z.
    a = odom(0.0, (1.0, 1.0, 5.0), (0.0, 0.0, math.pi / 2))
    b = odom(1.0, (1.0, 2.0, 5.0), (0.0, 0.0, math.pi))
    rel = relative_motion(a, b)
    np.testing.assert_allclose(rel.translation, [1.0, 0.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(so3_log(rel.rotation), [0.0, 0.0, math.pi / 2], atol=1e-12)
    assert rel.dt_s == pytest.approx(1.0)


def test_relative_pose_matches_gtsam_between():
    Ra, Rb = rot_from_rpy(0.1, -0.05, 0.7), rot_from_rpy(-0.08, 0.1, 1.4)
    ta, tb = np.array([3.0, -2.0, 10.0]), np.array([4.2, -1.1, 10.4])
    a = odom(0.0, ta, (0.1, -0.05, 0.7))
    b = odom(2.0, tb, (-0.08, 0.1, 1.4))
    rel = relative_motion(a, b)
    between = gtsam.Pose3(gtsam.Rot3(Ra), ta).between(gtsam.Pose3(gtsam.Rot3(Rb), tb))
    np.testing.assert_allclose(rel.matrix(), between.matrix(), atol=1e-9)


def test_covariance_is_gtsam_ordered_rotation_first():
    """Velocity uncertainty only (no attitude or bias uncertainty): the translation block [3:6] carries it."""
    twist = np.diag([0.01**2] * 3 + [1e-12] * 3)
    a = odom(0.0, (0, 0, 0), (0, 0, 0), twist_cov=twist)
    b = odom(1.0, (0.5, 0, 0), (0, 0, 0), twist_cov=twist)
    acc = RelativeMotionAccumulator(gyro_noise_density_rps=1e-6)
    acc.add(a)
    acc.add(b)
    rel = acc.relative()
    sig = rel.sigmas
    assert sig[3:].min() > 0.01 and sig[:3].max() < 1e-4
    assert rel.bound == "dead-reckoning"
    # T * int Sigma_v = 1 s * 1 s * (0.01)^2, doubled by the inflation: sigma = 0.01 sqrt(2)
    np.testing.assert_allclose(sig[3:], 0.01 * math.sqrt(2.0), rtol=1e-6)


def test_covariance_is_expressed_in_frame_b():
    """A forward-velocity-only uncertainty, with b turned 90 deg: the large variance moves to b's y axis."""
    twist = np.diag([0.02**2, 1e-10, 1e-10] + [1e-12] * 3)
    a = odom(0.0, (0, 0, 0), (0, 0, 0), twist_cov=twist)
    b = odom(1.0, (0.5, 0, 0), (0, 0, math.pi / 2), twist_cov=np.diag([1e-10, 0.02**2, 1e-10] + [1e-12] * 3))
    rel = relative_motion(a, b, gyro_noise_density_rps=1e-6)
    # in a's frame the uncertainty is along a's x; b's y axis points along a's -x
    assert rel.covariance[4, 4] > 100 * rel.covariance[3, 3]


def test_absolute_bound_wins_with_small_absolute_covariances():
    """Tight absolute covariances (fixes) and a loose twist: the absolute bound 2(Sa + Sb) is used."""
    pc = np.diag([0.01, 0.01, 0.01, 1e-6, 1e-6, 1e-6])
    twist = np.eye(6) * 1.0
    a = odom(0.0, (0, 0, 0), (0, 0, 0), pose_cov=pc, twist_cov=twist)
    b = odom(10.0, (5, 0, 0), (0, 0, 0), pose_cov=pc, twist_cov=twist)
    rel = relative_motion(a, b)
    assert rel.bound == "absolute"
    # translation of b relative to a: 2 (0.01 + 0.01) plus the lever of a's rotation error over 5 m
    assert rel.covariance[3, 3] == pytest.approx(0.04, rel=1e-3)
    assert rel.covariance[4, 4] == pytest.approx(0.04 + 2 * 25 * 1e-6, rel=1e-3)


def test_take_reanchors():
    acc = RelativeMotionAccumulator(0.002)
    assert acc.take() is None
    for k in range(5):
        acc.add(odom(0.1 * k, (0.1 * k, 0, 0), (0, 0, 0)))
    first = acc.take()
    for k in range(5, 9):
        acc.add(odom(0.1 * k, (0.1 * k, 0, 0), (0, 0, 0)))
    second = acc.take()
    assert first.translation[0] == pytest.approx(0.4) and second.translation[0] == pytest.approx(0.4)
    assert second.dt_s == pytest.approx(0.4)


@pytest.mark.parametrize("mode", ["dvl", "lock_loss"])
def test_relative_covariance_is_conservative_on_ekf_output(mode):
    """Relative-pose NEES of 1 s keyframes over EKF runs: below its 6 dof (conservative), not absurdly so."""
    from onboard.nav.ekf import EkfComponent
    from onboard.harness.synthetic.nav import run_ekf, simulate

    cfg = OasisConfig()
    values = []
    for seed in range(2):
        dive = simulate(35.0, seed=40 + seed, imu_hz=50.0, dvl_lost=[(15.0, 27.0)] if mode == "lock_loss" else None)
        run = run_ekf(EkfComponent(cfg), dive)
        acc = RelativeMotionAccumulator.from_config(cfg)
        start = None
        for stamp, o in zip(run.stamps, run.odometry):
            if stamp < 5e9:
                continue
            acc.add(o)
            if start is None:
                start = stamp
                continue
            if stamp - start >= 1e9 - 1:
                rel = acc.take()
                pa, _, Ra = dive.truth_at(start)
                pb, _, Rb = dive.truth_at(stamp)
                xi = np.concatenate(
                    [so3_log(rel.rotation.T @ Ra.T @ Rb), rel.rotation.T @ (Ra.T @ (pb - pa) - rel.translation)]
                )
                if mode == "dvl" or 15e9 <= start <= 27e9:
                    values.append(float(xi @ np.linalg.solve(rel.covariance, xi)))
                start = stamp
    values = np.array(values)
    assert len(values) >= 20
    assert 0.5 < values.mean() < 6.0, values.mean()
    assert np.percentile(values, 95) < 16.8  # chi2(6) 99 %
