"""The Kalman filter on the map->odom offset (correction.CorrectionFilter) and the per-metre convergence: a step,
jitter averaged, no overshoot, the heading's lever arm, never NaN, a gate switch continuous. Hand-worked numbers."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from onboard.config import CorrectionConfig
from onboard.mapping.correction import (
    CORRECTING,
    HOLDING,
    AppliedCorrection,
    CorrectionEstimate,
    CorrectionFilter,
    PlanarCorrection,
)

NS = 1_000_000_000
STEP = NS // 10


def _cfg(**kw) -> CorrectionConfig:
    base = {
        "filter_map_noise_m": 0.3,
        "filter_map_noise_deg": 2.0,
        "filter_drift_m_per_sqrt_m": 0.0,
        "filter_drift_m_per_sqrt_s": 0.0,
        "filter_drift_deg_per_sqrt_m": 0.0,
        "filter_drift_deg_per_sqrt_s": 0.0,
    }
    base.update(kw)
    return dataclasses.replace(CorrectionConfig(), **base)


def _estimate(stamp_ns: int, t=(0.0, 0.0, 0.0), yaw: float = 0.0, odom_sigma: float = 0.5) -> CorrectionEstimate:
    return CorrectionEstimate(
        stamp_ns,
        True,
        PlanarCorrection(np.array(t, float), yaw),
        np.diag([0.1**2] * 3 + [1e-4]),
        np.zeros(3),
        np.diag([odom_sigma**2] * 3 + [1e-4]),
    )


def test_a_step_is_followed_as_a_static_kalman_filter_without_overshoot():
    """Prior: the applied (zero) offset with the odometry's 0.25 m^2; measurement 1 m at 0.09 m^2, no process
    noise: after n updates the estimate is n P0 z / (R + n P0), i.e. 0.735, 0.847, ... monotone, never past 1 m."""
    f = CorrectionFilter(_cfg())
    p = np.array([3.0, 4.0, 2.0])
    xs = []
    for n in range(1, 41):
        c = f.update(_estimate(n * NS, t=(1.0, 0.0, 0.0)), p, PlanarCorrection())
        xs.append(c.position(p)[0] - p[0])
        assert xs[-1] == pytest.approx(n * 0.25 / (0.09 + n * 0.25))
    assert np.all(np.diff(xs) > 0.0) and max(xs) < 1.0
    assert xs[-1] > 0.99


def test_jitter_is_averaged_not_chased():
    """The map's correction alternating 0.3 and 0.7 m (0.2 m jitter about 0.5 m): the filter settles near 0.5 m and
    moves far less than the jitter from one update to the next."""
    f = CorrectionFilter(_cfg(filter_drift_m_per_sqrt_s=0.001))
    p = np.zeros(3)
    xs = []
    for n in range(200):
        z = 0.5 + (0.2 if n % 2 else -0.2)
        f.advance(1.0, 0.0)
        xs.append(f.update(_estimate(n * NS, t=(z, 0.0, 0.0)), p, PlanarCorrection()).t[0])
    tail = np.array(xs[100:])
    assert abs(tail.mean() - 0.5) < 0.02
    assert np.max(np.abs(np.diff(tail))) < 0.05  # vs 0.4 m between consecutive measurements


def test_process_noise_grows_with_distance_and_time():
    """0.05 m/sqrt(m) over 4 m and 0.01 m/sqrt(s) over 100 s: 0.01 + 0.01 m^2 per axis; 1 deg/sqrt(m) over 4 m."""
    f = CorrectionFilter(
        _cfg(filter_drift_m_per_sqrt_m=0.05, filter_drift_m_per_sqrt_s=0.01, filter_drift_deg_per_sqrt_m=1.0)
    )
    f.advance(100.0, 4.0)
    Q = f._process_cov()
    assert np.allclose(np.diag(Q)[:3], 0.02) and Q[3, 3] == pytest.approx(math.radians(1.0) ** 2 * 4)


def test_a_heading_correction_far_from_the_origin_does_not_swing_the_position():
    """The map says: 2 deg of heading, and no position offset at the vehicle (100 m north of the origin). The filter
    moves the heading toward 2 deg and keeps the offset at the vehicle near zero (the lever arm is not swung)."""
    f = CorrectionFilter(_cfg(filter_map_noise_deg=1.0))
    p = np.array([100.0, 0.0, 3.0])
    yaw = math.radians(2.0)
    t = p - PlanarCorrection(np.zeros(3), yaw).position(p)  # Rz(yaw) p + t = p
    est = dataclasses.replace(_estimate(NS, t=t, yaw=yaw), odom_cov=np.diag([0.25] * 3 + [math.radians(2.0) ** 2]))
    c = f.update(est, p, PlanarCorrection())
    assert 0.0 < c.yaw < yaw
    assert c.yaw == pytest.approx(yaw * 4.0 / 5.0)  # prior (2 deg)^2, measurement (1 deg)^2: gain 4/5
    assert np.linalg.norm(c.position(p) - p) < 1e-9


def test_never_nan_on_degenerate_covariances():
    f = CorrectionFilter(_cfg())
    est = dataclasses.replace(_estimate(NS, t=(0.4, 0.0, 0.0)), odom_cov=np.zeros((4, 4)))
    c = f.update(est, np.zeros(3), PlanarCorrection())
    assert np.isfinite(c.t).all() and math.isfinite(c.yaw) and np.isfinite(f.cov).all() and math.isfinite(f.last_nis)


def test_per_metre_convergence_closes_the_gap_over_the_distance_travelled():
    """convergence_distance_m 10: a 1 m gap beyond the deadband, 0.1 m travelled -> 1 cm; no travel -> only the
    hold budget."""
    f = AppliedCorrection(
        _cfg(
            convergence_distance_m=10.0,
            convergence_time_s=0.0,
            convergence_deadband_m=0.0,
            convergence_deadband_sigma=0.0,
            hold_translation_rate_mps=0.0,
            translation_per_metre=0.0,
            max_translation_rate_mps=1.0,
        )
    )
    assert f.step_limits(0.1, 0.1, gap_m=1.0)[0] == pytest.approx(0.01)
    assert f.step_limits(0.1, 0.0, gap_m=1.0)[0] == 0.0


def test_with_the_filter_a_gate_switch_is_continuous_and_the_map_is_followed():
    """The filter between the gate and the applied correction: the sent position converges on the (filtered) map at
    the bounded rate, and when the map turns inconsistent the correction is held, with no step."""
    cfg = _cfg(max_translation_rate_mps=0.1, hold_translation_rate_mps=0.1, gate_floor_m=0.5, reset_confirm_s=0.0)
    f = AppliedCorrection(cfg)
    p = np.array([5.0, 0.0, 3.0])
    f.step(0, p, np.eye(3), np.diag([0.25] * 3 + [1e-4] * 3))
    sent = []
    for i in range(1, 301):
        if i % 10 == 0 and i <= 200:
            f.on_estimate(_estimate(i * STEP, t=(1.0, 0.0, 0.0)))
        if i == 210:
            f.on_estimate(_estimate(i * STEP, t=(40.0, 0.0, 0.0)))  # 40 m: inconsistent, the gate leaves
        sent.append(f.step(i * STEP, p, np.eye(3), np.diag([0.25] * 3 + [1e-4] * 3)))
    xs = np.array([s.position[0] for s in sent])
    assert np.isfinite(xs).all()
    assert np.max(np.abs(np.diff(xs))) <= 0.01 + 1e-12  # 0.1 m/s at 10 Hz, also across the gate switch
    assert sent[199].state == CORRECTING and xs[199] == pytest.approx(6.0, abs=0.02)
    assert sent[-1].state == HOLDING and xs[-1] == pytest.approx(xs[208], abs=1e-9)  # held, not dropped
    assert f.reset_count == 0
