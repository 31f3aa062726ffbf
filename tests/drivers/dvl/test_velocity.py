"""DVL solution -> body-frame DvlVelocity and dead-reckoning pose, by hand-worked cases."""

from __future__ import annotations

import math

import numpy as np
import pytest

from drivers.dvl.velocity import Solution, body_velocity, dead_reckoning_msg, dvl_velocity_msg
from onboard.bus import types as msgs
from onboard.config import Transform
from onboard.frames import RigidTransform


def _R(yaw_deg: float = 0.0, roll_deg: float = 0.0) -> np.ndarray:
    return RigidTransform.from_config(Transform(yaw_deg=yaw_deg, roll_deg=roll_deg)).R


def test_identity_mount_passes_velocity_and_covariance_through() -> None:
    cov = np.array([[4.0, 1.0, 0.0], [1.0, 9.0, 0.5], [0.0, 0.5, 1.0]]) * 1e-6
    v, c, ok = body_velocity(
        Solution(np.array([0.5, -0.1, 0.02]), True, cov), _R(), default_sigma_mps=0.01, lost_sigma_mps=10.0
    )
    assert ok and np.allclose(v, [0.5, -0.1, 0.02]) and np.allclose(c, cov)


def test_dvl_mounted_backwards_negates_x_and_y() -> None:
    # BlueROV2 Heavy standard mount: the A50 faces backwards (yaw 180 deg, docs/protocols.md 2.1)
    cov = np.array([[4.0, 1.0, 2.0], [1.0, 9.0, 0.5], [2.0, 0.5, 1.0]]) * 1e-6
    v, c, ok = body_velocity(
        Solution(np.array([0.5, -0.1, 0.02]), True, cov), _R(yaw_deg=180.0), default_sigma_mps=0.01, lost_sigma_mps=10.0
    )
    assert ok and np.allclose(v, [-0.5, 0.1, 0.02])
    # var(x), var(y), cov(x, y) unchanged; cov(x, z), cov(y, z) change sign
    want = np.array([[4.0, 1.0, -2.0], [1.0, 9.0, -0.5], [-2.0, -0.5, 1.0]]) * 1e-6
    assert np.allclose(c, want)


def test_yaw_90_mount() -> None:
    v, _, _ = body_velocity(
        Solution(np.array([1.0, 0.0, 0.0]), True, None), _R(yaw_deg=90.0), default_sigma_mps=0.01, lost_sigma_mps=10.0
    )
    assert np.allclose(v, [0.0, 1.0, 0.0])  # DVL x points to starboard


@pytest.mark.parametrize("cov", [None, np.full((3, 3), np.nan), -np.eye(3), np.zeros((3, 3))])
def test_missing_or_unusable_covariance_takes_the_configured_sigma(cov: np.ndarray | None) -> None:
    _, c, ok = body_velocity(
        Solution(np.array([0.1, 0.0, 0.0]), True, cov), _R(), default_sigma_mps=0.02, lost_sigma_mps=10.0
    )
    assert ok and np.allclose(c, np.eye(3) * 4e-4)


def test_lock_loss_message() -> None:
    m = dvl_velocity_msg(
        Solution(np.array([0.0, 0.0, 0.0]), False, None, fom_mps=2.5, altitude_m=-1.0),
        10,
        "a50",
        _R(),
        default_sigma_mps=0.01,
        lost_sigma_mps=10.0,
    )
    assert not m.valid and m.header.frame_id == "body" and m.source == "a50"
    assert (m.velocity.x, m.velocity.y, m.velocity.z) == (0.0, 0.0, 0.0)
    assert np.allclose(m.covariance.reshape(3, 3), np.eye(3) * 100.0)
    assert m.figure_of_merit_mps == -1.0 and m.altitude_m == -1.0
    back = msgs.decode(msgs.encode(m), "oasis_msgs/msg/DvlVelocity")
    assert back.valid is False and msgs.stamp_ns(back) == 10


def test_valid_message_fields() -> None:
    m = dvl_velocity_msg(
        Solution(np.array([0.3, 0.0, 0.0]), True, np.eye(3) * 1e-6, fom_mps=0.002, altitude_m=1.5),
        5,
        "pd0",
        _R(),
        default_sigma_mps=0.01,
        lost_sigma_mps=10.0,
    )
    assert m.valid and m.velocity.x == 0.3 and m.altitude_m == 1.5
    assert m.figure_of_merit_mps == pytest.approx(0.002)


def test_dead_reckoning_pose() -> None:
    m = dead_reckoning_msg(1.0, 2.0, 3.0, 0.0, 0.0, 90.0, 0.1, 99)
    assert m.header.frame_id == "dvl_odom" and msgs.stamp_ns(m) == 99
    p, q = m.pose.pose.position, m.pose.pose.orientation
    assert (p.x, p.y, p.z) == (1.0, 2.0, 3.0)
    assert (q.w, q.z) == (pytest.approx(math.sqrt(0.5)), pytest.approx(math.sqrt(0.5))) and abs(q.x) < 1e-12
    cov = m.pose.covariance.reshape(6, 6)
    assert np.allclose(np.diag(cov), [0.01, 0.01, 0.01, -1, -1, -1])
