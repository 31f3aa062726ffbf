"""The SO(3)/SE(3) helpers of onboard/frames.py against scipy.spatial.transform.Rotation (an independent
implementation), on random rotations: ZYX Euler angles, quaternions (w, x, y, z), exp/log, skew, Umeyama."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays
from scipy.spatial.transform import Rotation

from onboard import frames

angle = st.floats(-math.pi, math.pi, allow_nan=False)
pitch = st.floats(-1.5, 1.5, allow_nan=False)  # away from the +-90 deg gimbal lock
unit = st.floats(-1.0, 1.0, allow_nan=False)
vec3 = arrays(np.float64, 3, elements=st.floats(-10.0, 10.0, allow_nan=False))


@st.composite
def quaternions(draw: st.DrawFn) -> np.ndarray:
    """Unit quaternions (w, x, y, z), any sign of w."""
    q = np.array([draw(unit) for _ in range(4)])
    assume(np.linalg.norm(q) > 0.1)
    return q / np.linalg.norm(q)


@st.composite
def rotation_vectors(draw: st.DrawFn, max_angle: float = math.pi - 1e-3) -> np.ndarray:
    axis = np.array([draw(unit) for _ in range(3)])
    assume(np.linalg.norm(axis) > 0.1)
    return axis / np.linalg.norm(axis) * draw(st.floats(0.0, max_angle))


def scipy_wxyz(r: Rotation) -> np.ndarray:
    x, y, z, w = r.as_quat()  # scipy: scalar last
    return np.array([w, x, y, z])


@settings(deadline=None)
@given(angle, pitch, angle)
def test_euler_zyx_matches_scipy_and_round_trips(roll: float, p: float, yaw: float) -> None:
    ref = Rotation.from_euler("ZYX", [yaw, p, roll]).as_matrix()  # intrinsic yaw, then pitch, then roll
    R = frames.rot_from_rpy(roll, p, yaw)
    np.testing.assert_allclose(R, ref, atol=1e-12)
    np.testing.assert_allclose(
        frames.rot_from_rpy_batch(np.array([roll]), np.array([p]), np.array([yaw]))[0], ref, atol=1e-12
    )
    r2, p2, y2 = frames.rpy_from_rot(R)
    np.testing.assert_allclose(frames.rot_from_rpy(r2, p2, y2), R, atol=1e-9)
    assert p2 == pytest.approx(p, abs=1e-9)


@settings(deadline=None)
@given(quaternions())
def test_quaternions_match_scipy(q: np.ndarray) -> None:
    r = Rotation.from_quat([q[1], q[2], q[3], q[0]])
    R = frames.rot_from_quat(q)
    np.testing.assert_allclose(R, r.as_matrix(), atol=1e-12)
    np.testing.assert_allclose(frames.rot_from_quats(q[None])[0], R, atol=1e-12)
    back = frames.quat_from_rot(R)
    ref = scipy_wxyz(Rotation.from_matrix(R))
    ref = ref if ref[0] >= 0 else -ref
    assert back[0] >= 0
    np.testing.assert_allclose(back, ref, atol=1e-9)
    np.testing.assert_allclose(frames.quats_from_rot(R[None])[0], back, atol=1e-12)


@settings(deadline=None)
@given(rotation_vectors())
def test_exp_and_log_match_scipy_rotation_vectors(phi: np.ndarray) -> None:
    R = frames.so3_exp(phi)
    np.testing.assert_allclose(R, Rotation.from_rotvec(phi).as_matrix(), atol=1e-12)
    np.testing.assert_allclose(frames.so3_log(R), Rotation.from_matrix(R).as_rotvec(), atol=1e-7)
    np.testing.assert_allclose(frames.so3_log_batch(R[None])[0], phi, atol=1e-6)


def test_log_near_pi_keeps_the_axis() -> None:
    phi = np.array([0.0, 0.6, 0.8]) * (math.pi - 1e-8)
    np.testing.assert_allclose(frames.so3_log(frames.so3_exp(phi)), phi, atol=1e-6)


@given(vec3, vec3)
def test_skew_is_the_cross_product(a: np.ndarray, b: np.ndarray) -> None:
    np.testing.assert_allclose(frames.skew(a) @ b, np.cross(a, b), atol=1e-9)
    np.testing.assert_allclose(frames.skew(np.stack([a, b])), np.stack([frames.skew(a), frames.skew(b)]))


@given(st.floats(-20.0, 20.0, allow_nan=False))
def test_wrap_angle_lands_in_minus_pi_to_pi(a: float) -> None:
    w = frames.wrap_angle(a)
    assert -math.pi <= w < math.pi
    assert math.cos(w) == pytest.approx(math.cos(a), abs=1e-9) and math.sin(w) == pytest.approx(math.sin(a), abs=1e-9)


@settings(deadline=None)
@given(quaternions(), vec3, st.integers(0, 2**31 - 1))
def test_umeyama_recovers_a_rigid_motion_like_scipy_kabsch(q: np.ndarray, t: np.ndarray, seed: int) -> None:
    rng = np.random.default_rng(seed)
    src = rng.normal(size=(12, 3)) * 3.0
    R_true = frames.rot_from_quat(q)
    dst = src @ R_true.T + t + rng.normal(size=src.shape) * 1e-3
    R, t_est = frames.umeyama_se3(src, dst)
    ref, _ = Rotation.align_vectors(dst - dst.mean(axis=0), src - src.mean(axis=0))
    np.testing.assert_allclose(R, ref.as_matrix(), atol=1e-9)
    np.testing.assert_allclose(R, R_true, atol=1e-2)
    np.testing.assert_allclose(t_est, t, atol=1e-2)
    assert np.linalg.det(R) == pytest.approx(1.0)


def test_umeyama_refuses_points_on_a_line() -> None:
    line = np.outer(np.arange(5.0), [1.0, 2.0, 0.5])
    with pytest.raises(ValueError, match="line"):
        frames.umeyama_se3(line, line + 1.0)
    with pytest.raises(ValueError, match="at least 3"):
        frames.umeyama_se3(np.zeros((2, 3)), np.zeros((2, 3)))
