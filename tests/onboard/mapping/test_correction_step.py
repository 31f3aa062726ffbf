"""The correction filter's step detector (correction.StepDetector, CUSUM on normalised innovations): the threshold
from the false-alarm rate, a persistent step closed faster than with the fixed gain but never faster than the
maximum rate, alternating flips keep the gain low, never NaN. Hand-worked numbers."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from onboard.config import CorrectionConfig
from onboard.mapping.correction import (
    AppliedCorrection,
    CorrectionEstimate,
    CorrectionFilter,
    PlanarCorrection,
    StepDetector,
    cusum_run_length,
    cusum_threshold,
)

NS = 1_000_000_000
STEP = NS // 10
COV = np.diag([0.25] * 3 + [1e-4] * 3)


def _cfg(**kw) -> CorrectionConfig:
    base = {
        "filter_map_noise_m": 0.3,
        "filter_map_noise_deg": 2.0,
        "filter_drift_m_per_sqrt_m": 0.0,
        "filter_drift_m_per_sqrt_s": 0.01,
        "filter_drift_deg_per_sqrt_m": 0.0,
        "filter_drift_deg_per_sqrt_s": 0.0,
        "filter_step_false_alarm_updates": 3600.0,
        "filter_step_shift_sigma": 1.0,
        "max_translation_rate_mps": 0.05,
        "hold_translation_rate_mps": 0.005,
        "reset_gap_m": 50.0,
    }
    base.update(kw)
    return dataclasses.replace(CorrectionConfig(), **base)


def _estimate(stamp_ns: int, t=(0.0, 0.0, 0.0), yaw: float = 0.0, map_sigma: float = 0.1) -> CorrectionEstimate:
    return CorrectionEstimate(
        stamp_ns,
        True,
        PlanarCorrection(np.array(t, float), yaw),
        np.diag([map_sigma**2] * 3 + [1e-4]),
        np.zeros(3),
        np.diag([0.1**2] * 3 + [1e-4]),
    )


def test_the_threshold_gives_the_designed_false_alarm_rate():
    """Siegmund: k 0.5, h 5 -> (e^6.166 - 6.166 - 1) / 0.5 = 938 samples; the threshold inverts it. On white unit
    noise one axis's two one-sided sums alarm once per ~run length: 8 000 samples at 50 each -> ~160 alarms."""
    assert cusum_run_length(0.5, 5.0) == pytest.approx((math.exp(6.166) - 7.166) / 0.5)
    assert cusum_run_length(0.5, 5.0) == pytest.approx(938, abs=1)
    assert cusum_threshold(0.5, cusum_run_length(0.5, 5.0)) == pytest.approx(5.0)
    det = StepDetector(1, 1.0, 50.0)  # 2 one-sided tests of 100 samples each
    rng = np.random.default_rng(1)
    alarms = sum(det.update(np.array([x])) for x in rng.standard_normal(8_000))
    assert 100 < alarms < 260


def test_alternating_flips_do_not_raise_the_gain():
    """The map's correction flipping +-0.4 m (1.3 sigma of the 0.3 m noise) about zero for 300 updates: each flip
    cancels the last in the sums, no alarm, and the filter stays near zero at its low gain."""
    f = CorrectionFilter(_cfg())
    p = np.zeros(3)
    xs = []
    for n in range(300):
        f.advance(1.0, 0.0)
        xs.append(f.update(_estimate(n * NS, t=(0.4 if n % 2 else -0.4, 0.0, 0.0)), p, PlanarCorrection()).t[0])
        assert not f.step_detected
    assert f.detector is not None and f.detector.alarms == 0
    assert np.max(np.abs(xs[50:])) < 0.1


def test_a_sustained_flip_leg_within_the_noise_does_not_alarm():
    """Legs of 10 updates at +-0.1 m (a third of the noise, below the reference k = 0.5 sigma): never an alarm."""
    f = CorrectionFilter(_cfg())
    for n in range(400):
        f.advance(1.0, 0.0)
        f.update(_estimate(n * NS, t=(0.1 if (n // 10) % 2 else -0.1, 0.0, 0.0)), np.zeros(3), PlanarCorrection())
        assert not f.step_detected


def _close_step(cfg: CorrectionConfig, map_sigma: float = 0.1) -> tuple[float, np.ndarray]:
    """Vehicle holding at (5, 0, 3); the map says 0 m for 30 s, then a persistent 1 m step in x (estimates at 1 Hz,
    odometry at 10 Hz). Returns the seconds after the step until the sent x is within 0.5 m of it, and sent x."""
    f = AppliedCorrection(cfg)
    p = np.array([5.0, 0.0, 3.0])
    xs = []
    for i in range(0, 1500):
        if i % 10 == 0:
            f.on_estimate(_estimate(i * STEP, t=(1.0 if i >= 300 else 0.0, 0.0, 0.0), map_sigma=map_sigma))
        sent = f.step(i * STEP, p, np.eye(3), COV)
        assert np.isfinite(sent.position).all() and np.isfinite(sent.cov_ros).all()
        xs.append(sent.position[0] - p[0])
    x = np.array(xs)
    closed = np.nonzero(x[300:] >= 0.5)[0]
    return (closed[0] / 10.0 if closed.size else math.inf), x


def test_a_persistent_step_closes_faster_than_with_the_fixed_gain_and_never_faster_than_the_max_rate():
    """Fixed gain (no detector): steady-state P ~ sqrt(q r) = 0.003 m^2, gain ~3 % per update, and the deadband is
    the filter's sigma: the 1 m step is 0.5 m closed after ~56 s. With the detector the step (3.3 sigma)
    alarms after ~3 updates and the sigma deadband is lifted: the 0.8 m beyond the 0.2 m deadband closes with the
    20 s time constant, 0.5 m after ~3 s + 20 ln(0.8 / 0.3) = 20 s, never more than 5 cm/s (5 mm per 0.1 s)."""
    t_fixed, _ = _close_step(_cfg(filter_step_false_alarm_updates=0.0))
    t_adapt, x = _close_step(_cfg())
    assert t_adapt < 30.0 and t_adapt < 0.5 * t_fixed, (t_adapt, t_fixed)
    assert np.max(np.abs(np.diff(x))) <= 0.05 * 0.1 + 1e-12
    assert abs(x[-1] - 1.0) < 0.25 and np.max(x) < 1.0 + 1e-9  # closed, no overshoot


def test_with_the_newest_estimate_as_target_a_detected_step_is_chased_past_the_map_sigma_deadband():
    """filter_as_target False: the target is the map's newest estimate, whose 1.5 m 1-sigma per axis (2.6 m root
    trace) puts the 1 m step inside the sigma deadband: without the detector only the 5 mm/s hold budget closes it
    (0.5 m after ~100 s); the detector (the filter watching in the background) lifts the deadband: ~20 s."""
    t_fixed, _ = _close_step(_cfg(filter_as_target=False, filter_step_false_alarm_updates=0.0), map_sigma=1.5)
    t_adapt, x = _close_step(_cfg(filter_as_target=False), map_sigma=1.5)
    assert t_adapt < 30.0 and t_fixed > 80.0, (t_adapt, t_fixed)
    assert np.max(np.abs(np.diff(x))) <= 0.05 * 0.1 + 1e-12


def test_never_nan_with_the_detector_on_degenerate_covariances():
    f = CorrectionFilter(_cfg())
    est = dataclasses.replace(_estimate(NS, t=(0.4, 0.0, 0.0)), odom_cov=np.zeros((4, 4)), map_cov=np.zeros((4, 4)))
    for n in range(20):
        c = f.update(dataclasses.replace(est, stamp_ns=n * NS), np.zeros(3), PlanarCorrection())
        assert np.isfinite(c.t).all() and math.isfinite(c.yaw) and np.isfinite(f.cov).all()
    det = StepDetector(2, 1.0, 100.0)
    assert not det.update(np.array([math.nan, math.inf]))  # a non-finite innovation adds nothing
    assert np.isfinite(det.high).all() and np.isfinite(det.low).all()
