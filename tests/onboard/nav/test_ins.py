"""The inertial filter's math: SO(3) maps, mechanisation, measurement models and their Jacobians."""

from __future__ import annotations

import math

import numpy as np
import pytest

from onboard.frames import rot_from_rpy, so3_exp, so3_log
from onboard.nav.ins import ImuStep, InsEkf, InsNoise, _euler_jacobian, euler_from_rot

NOISE = InsNoise(0.002, 0.02, 1e-5, 1e-4, 0.5, 0.05)
G = 9.80665


def make_filter(rot: np.ndarray | None = None, v: np.ndarray | None = None) -> InsEkf:
    rot = np.eye(3) if rot is None else rot
    v = np.zeros(3) if v is None else v
    f = InsEkf(NOISE, G, rate_smoothing_s=0.0)
    f.initialise(np.zeros(3), v, rot, np.zeros(3), np.zeros(3), np.full(16, 0.1))
    return f


@pytest.mark.parametrize(
    "phi",
    [
        np.zeros(3),
        np.array([1e-9, -2e-9, 0.0]),
        np.array([0.3, -0.2, 0.1]),
        np.array([0.0, 0.0, math.pi - 1e-4]),
        np.array([2.0, 1.0, -0.5]),
    ],
)
def test_so3_exp_log_round_trip(phi):
    R = so3_exp(phi)
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)
    np.testing.assert_allclose(so3_exp(so3_log(R)), R, atol=1e-9)
    if np.linalg.norm(phi) < math.pi:
        np.testing.assert_allclose(so3_log(R), phi, atol=1e-9)


def test_so3_exp_matches_hand_worked_rotation():
    # 90 deg about z takes x to y
    np.testing.assert_allclose(so3_exp(np.array([0, 0, math.pi / 2])) @ [1, 0, 0], [0, 1, 0], atol=1e-12)


def test_at_rest_and_level_nothing_moves():
    """A level IMU at rest reads f = (0, 0, -g) in FRD; integrating 2 s keeps v = 0, p = 0."""
    f = make_filter()
    for _ in range(200):
        f.propagate(ImuStep(0.01, np.zeros(3), np.array([0.0, 0.0, -G])))
    np.testing.assert_allclose(f.velocity, 0.0, atol=1e-12)
    np.testing.assert_allclose(f.position, 0.0, atol=1e-12)


def test_constant_yaw_rate_and_forward_acceleration():
    """Yaw at 0.1 rad/s for 10 s turns the heading by 1 rad; 0.2 m/s^2 forward while level gives 2 m/s."""
    f = make_filter()
    for _ in range(1000):
        f.propagate(ImuStep(0.01, np.array([0.0, 0.0, 0.1]), np.array([0.0, 0.0, -G])))
    assert euler_from_rot(f.rot)[2] == pytest.approx(1.0, abs=1e-9)
    f = make_filter()
    for _ in range(1000):
        f.propagate(ImuStep(0.01, np.zeros(3), np.array([0.2, 0.0, -G])))
    np.testing.assert_allclose(f.velocity, [2.0, 0.0, 0.0], atol=1e-9)
    assert f.position[0] == pytest.approx(10.0, abs=1e-9)  # 0.5 a t^2


def test_covariance_grows_without_measurements():
    f = make_filter()
    p0 = np.trace(f.P[0:3, 0:3])
    for _ in range(100):
        f.propagate(ImuStep(0.01, np.zeros(3), np.array([0.0, 0.0, -G])))
    assert np.trace(f.P[0:3, 0:3]) > p0
    np.testing.assert_allclose(f.P, f.P.T, atol=1e-15)


def test_dvl_model_hand_worked():
    """Vehicle heading east (yaw 90 deg) moving north at 1 m/s while yawing at 0.5 rad/s, DVL 5 cm aft and
    15 cm below: body velocity R^T v = (0, -1, 0); omega x r = (0, 0, 0.5) x (-0.05, 0, 0.15) = (0, -0.025, 0);
    the DVL point moves at (0, -1.025, 0) in body FRD."""
    f = make_filter(rot=rot_from_rpy(0.0, 0.0, math.pi / 2), v=np.array([1.0, 0.0, 0.0]))
    f.omega_lp = np.array([0.0, 0.0, 0.5])
    hx, _ = f.dvl_model(np.array([-0.05, 0.0, 0.15]))
    np.testing.assert_allclose(hx, [0.0, -1.025, 0.0], atol=1e-12)


def _numeric_jacobian(fun, f: InsEkf, eps=1e-7) -> np.ndarray:
    """Jacobian of fun(filter) w.r.t. the 16 error states (attitude as a right perturbation)."""
    base = fun(f)
    J = np.zeros((len(base), 16))
    for k in range(16):
        g = make_filter(f.rot.copy(), f.velocity)
        g.x = f.x.copy()
        g.omega_lp = f.omega_lp.copy()
        dx = np.zeros(16)
        dx[k] = eps
        if 6 <= k < 9:
            g.rot = f.rot @ so3_exp(dx[6:9])
        else:
            g.x = g.x + dx
            if 9 <= k < 12:  # the rate used by the lever arm is corrected by the bias
                g.omega_lp = f.omega_lp - dx[9:12]
        J[:, k] = (fun(g) - base) / eps
    return J


def test_dvl_jacobian_matches_numerical():
    f = make_filter(rot=rot_from_rpy(0.1, -0.2, 2.0), v=np.array([0.4, -0.3, 0.1]))
    f.omega_lp = np.array([0.05, -0.02, 0.3])
    r = np.array([-0.3, 0.1, 0.4])
    _, H = f.dvl_model(r)
    np.testing.assert_allclose(H, _numeric_jacobian(lambda g: g.dvl_model(r)[0], f), atol=1e-6)


@pytest.mark.parametrize("rpy", [(0.0, 0.0, 0.0), (0.3, -0.4, 2.5), (-0.1, 1.2, -3.0), (2.9, 0.2, 0.5)])
def test_euler_jacobian_matches_numerical(rpy):
    f = make_filter(rot=rot_from_rpy(*rpy))
    num = _numeric_jacobian(lambda g: euler_from_rot(g.rot), f)
    num[:, 6:9] = (num[:, 6:9] + np.pi) % (2 * np.pi) - np.pi  # wrap (yaw near +-pi)
    np.testing.assert_allclose(_euler_jacobian(f.rot), num[:, 6:9], atol=1e-5)


def test_attitude_update_pulls_towards_measurement_and_wraps():
    """Estimated yaw 179 deg, measured -179 deg: the residual is +2 deg, not -358 deg."""
    f = make_filter(rot=rot_from_rpy(0.0, 0.0, math.radians(179.0)))
    hx, H = f.euler_model(True)
    R = np.diag(np.radians([1.0, 1.0, 1.0]) ** 2)
    res = f.measure(np.array([0.0, 0.0, math.radians(-179.0)]), hx, H, R, residual=f.angle_residual)
    assert res.accepted
    yaw = math.degrees(euler_from_rot(f.rot)[2])
    assert yaw > 179.0 or yaw < -179.0


def test_masked_gain_leaves_states_and_keeps_joseph_covariance():
    f = make_filter(v=np.array([0.5, 0.0, 0.0]))
    f.P[0, 3] = f.P[3, 0] = 0.009  # correlated position and velocity
    p_before = f.position
    hx, H = f.dvl_model(np.zeros(3))
    mask = np.array([False, False] + [True] * 14)
    f.measure(np.array([0.8, 0.0, 0.0]), hx, H, np.eye(3) * 1e-4, gain_mask=mask)
    assert f.position[0] == p_before[0]  # x not corrected
    assert f.velocity[0] > 0.7  # velocity corrected
    assert f.P[0, 0] == pytest.approx(0.01)  # variance of an uncorrected state is unchanged
    assert np.linalg.eigvalsh(f.P).min() > 0


def test_heading_error_state_is_constant_or_gauss_markov():
    """tau = 0: the compass-error variance stays at its prior. tau > 0: it relaxes to sigma^2 (stationary
    first-order Gauss-Markov), from above and from below, and its correlation with itself decays as exp(-t/tau)."""
    from dataclasses import replace

    from onboard.nav.ins import HB

    level = ImuStep(0.01, np.zeros(3), np.array([0.0, 0.0, -G]))
    f = make_filter()
    for _ in range(500):
        f.propagate(level)
    assert f.P[HB, HB] == pytest.approx(0.01, rel=1e-12)
    sigma, tau = math.radians(3.0), 2.0
    for prior in (0.1, 0.001):
        f = InsEkf(replace(NOISE, heading_bias_sigma=sigma, heading_bias_tau=tau), G, rate_smoothing_s=0.0)
        f.initialise(np.zeros(3), np.zeros(3), np.eye(3), np.zeros(3), np.zeros(3), np.full(16, prior))
        f.x[HB] = 0.02
        for _ in range(200):  # 2 s = one correlation time
            f.propagate(level)
        assert f.x[HB] == pytest.approx(0.02 * math.exp(-1.0), rel=1e-9)
        expected = prior**2 * math.exp(-2.0) + sigma**2 * (1.0 - math.exp(-2.0))
        assert f.P[HB, HB] == pytest.approx(expected, rel=1e-9)
