"""Odometry helpers of the mapper: covariance conventions, interpolation, floors."""

from __future__ import annotations

import gtsam
import numpy as np
import pytest

from onboard.bus import types as msgs
from onboard.mapping.odometry import (
    OdometryBuffer,
    compose_covariance,
    gtsam_cov_from_ros,
    interpolate,
    odometry_msg,
    ros_cov_from_gtsam,
    sample_from_msg,
    with_floor,
)


def _pose(yaw=0.7, pitch=0.1, roll=-0.05, t=(3.0, -2.0, 5.0)):
    return gtsam.Pose3(gtsam.Rot3.Ypr(yaw, pitch, roll), np.array(t))


def test_right_perturbation_maps_to_world_axes():
    """A gtsam body-frame tangent step (rot, trans) shows up in the world as (R v, R omega) = ROS order."""
    T = _pose()
    R = T.rotation().matrix()
    xi = np.array([1e-6, -2e-6, 3e-6, 4e-6, 5e-6, -6e-6])
    T2 = T.compose(gtsam.Pose3.Expmap(xi))
    dt_w = np.asarray(T2.translation()) - np.asarray(T.translation())
    dth_w = gtsam.Rot3.Logmap(T2.rotation().compose(T.rotation().inverse()))
    ros = np.concatenate([dt_w, dth_w])
    M = ros_cov_from_gtsam(R, np.outer(xi, xi))
    assert np.allclose(np.outer(ros, ros), M, atol=1e-16)


def test_covariance_conversion_round_trips():
    rng = np.random.default_rng(1)
    A = rng.normal(size=(6, 6))
    C = A @ A.T
    R = _pose().rotation().matrix()
    assert np.allclose(gtsam_cov_from_ros(R, ros_cov_from_gtsam(R, C)), C)


def test_odometry_message_round_trip():
    T = _pose()
    C = np.diag([0.01, 0.02, 0.03, 0.4, 0.5, 0.6])
    msg = odometry_msg(123, T, C, linear=np.array([0.5, 0.0, 0.1]))
    s = sample_from_msg(msgs.decode(msgs.encode(msg), "nav_msgs/msg/Odometry"))
    assert s.stamp_ns == 123 and s.cov_known
    assert s.pose.equals(T, 1e-9)
    assert np.allclose(s.cov, C)
    assert np.allclose(s.linear, [0.5, 0.0, 0.1])


def test_bad_odometry_is_rejected():
    msg = odometry_msg(1, _pose(), np.eye(6))
    msg.pose.pose.position.x = float("nan")
    with pytest.raises(ValueError):
        sample_from_msg(msg)


def test_unknown_covariance_is_flagged():
    msg = odometry_msg(1, _pose(), np.zeros((6, 6)))
    assert not sample_from_msg(msg).cov_known


def test_interpolation_is_geodesic_and_buffer_bounded():
    a = sample_from_msg(odometry_msg(0, _pose(yaw=0.0, t=(0, 0, 0)), np.eye(6) * 1e-2))
    b = sample_from_msg(odometry_msg(1_000_000_000, _pose(yaw=0.4, t=(2, 0, 0)), np.eye(6) * 3e-2))
    m = interpolate(a, b, 250_000_000)
    ypr = m.pose.rotation().ypr()
    assert ypr[0] == pytest.approx(0.1, abs=1e-9)
    assert np.allclose(np.diag(m.cov), 1.5e-2)
    buf = OdometryBuffer(horizon_s=2.0)
    for i in range(400):
        buf.push(sample_from_msg(odometry_msg(i * 50_000_000, _pose(t=(0.05 * i, 0, 0)), np.eye(6))))
    assert len(buf) < 400 and buf.oldest_ns >= (399 * 50_000_000) - 2 * 2_000_000_000  # horizon + amortised slack
    s = buf.at(399 * 50_000_000 - 25_000_000)
    assert s.pose.translation()[0] == pytest.approx(0.05 * 398.5)
    assert buf.at(0) is None  # older than the horizon
    assert buf.at(400 * 50_000_000) is None  # newer than the newest sample
    assert not buf.push(sample_from_msg(odometry_msg(10, _pose(), np.eye(6))))  # out of order


def test_with_floor_bounds_every_direction():
    # rank-one covariance: every diagonal entry is above the floor, yet it is singular
    v = np.array([1.0, 1.0, 0, 0, 0, 0])
    C = np.outer(v, v) * 0.01
    F = with_floor(C, np.full(6, 0.01))
    w = np.linalg.eigvalsh(F - np.eye(6) * 1e-4)
    assert w.min() > -1e-12  # F >= floor^2 I
    assert np.linalg.eigvalsh(F - C).min() > -1e-12  # never below the input either
    assert np.linalg.eigvalsh(F).min() > 0


def test_compose_covariance_matches_monte_carlo():
    rng = np.random.default_rng(3)
    T = _pose()
    D = _pose(yaw=0.3, t=(1.0, 0.5, 0.0))
    Pa = np.diag([1e-4, 2e-4, 3e-4, 1e-3, 2e-3, 1e-3])
    Q = np.diag([2e-4, 1e-4, 1e-4, 4e-4, 1e-4, 2e-4])
    Tb = T.compose(D)
    samples = []
    for _ in range(4000):
        Ta = T.compose(gtsam.Pose3.Expmap(rng.multivariate_normal(np.zeros(6), Pa)))
        Dn = D.compose(gtsam.Pose3.Expmap(rng.multivariate_normal(np.zeros(6), Q)))
        samples.append(gtsam.Pose3.Logmap(Tb.between(Ta.compose(Dn))))
    emp = np.cov(np.array(samples).T)
    pred = compose_covariance(D, Pa, Q)
    assert np.allclose(emp, pred, atol=3e-4 * 0.3 + 0.1 * np.abs(pred).max())
