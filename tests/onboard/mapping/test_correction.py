"""The applied map->odom correction: planar transform, bounded-rate motion, declared resets, gate hysteresis,
covariance of what is sent, and the component's messages. Hand-worked numbers."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from scipy.stats import chi2

from onboard.bus import types as msgs
from onboard.config import CorrectionConfig, OasisConfig
from onboard.frames import rot_z
from onboard.mapping.correction import (
    CORRECTING,
    HOLDING,
    ODOMETRY,
    AppliedCorrection,
    ConsistencyGate,
    CorrectionComponent,
    CorrectionEstimate,
    PlanarCorrection,
    planar_correction,
)

NS = 1_000_000_000
STEP = NS // 10  # odometry at 10 Hz in these tests


def _cfg(**kw) -> CorrectionConfig:
    """A stationary vehicle in most tests: the hold rates are the rates (the per-metre share is tested on its own)."""
    base = {
        "max_translation_rate_mps": 0.1,
        "max_yaw_rate_deg_s": 1.0,
        "reset_gap_m": 3.0,
        "reset_gap_deg": 20.0,
        "reset_min_interval_s": 100.0,
        "gate_floor_m": 0.5,
        "gate_min_dwell_s": 30.0,
        "translation_per_metre": 0.0,
        "yaw_per_metre_deg": 0.0,
        "reset_confirm_s": 0.0,
        "convergence_time_s": 0.0,  # the budgets alone
        "convergence_deadband_m": 0.0,
        "convergence_deadband_deg": 0.0,
    }
    base.update(kw)
    base.setdefault("hold_translation_rate_mps", base["max_translation_rate_mps"])
    base.setdefault("hold_yaw_rate_deg_s", base["max_yaw_rate_deg_s"])
    return dataclasses.replace(CorrectionConfig(), **base)


def _estimate(
    stamp_ns: int,
    t=(0.0, 0.0, 0.0),
    yaw: float = 0.0,
    odom_pos=(0.0, 0.0, 0.0),
    map_sigma: float = 0.1,
    odom_sigma: float = 0.5,
    valid: bool = True,
) -> CorrectionEstimate:
    return CorrectionEstimate(
        stamp_ns,
        valid,
        PlanarCorrection(np.array(t, float), yaw),
        np.diag([map_sigma**2] * 3 + [1e-4]),
        np.array(odom_pos, float),
        np.diag([odom_sigma**2] * 3 + [1e-4]),
    )


def _odom_cov(sigma: float = 0.5) -> np.ndarray:
    return np.diag([sigma**2] * 3 + [1e-4, 1e-4, 4e-4])


def test_planar_correction_maps_the_odometry_pose_onto_the_map_pose():
    # odometry at (1, 0, 0) heading north, the map says (0, 1, 0) heading east: a pure 90 deg turn about the origin
    c = planar_correction(np.array([0.0, 1.0, 0.0]), math.pi / 2, np.array([1.0, 0.0, 0.0]), 0.0)
    assert c.yaw == pytest.approx(math.pi / 2)
    assert np.allclose(c.t, 0.0, atol=1e-12)
    assert np.allclose(c.position([1.0, 0.0, 0.0]), [0.0, 1.0, 0.0])
    assert np.allclose(c.position([2.0, 0.0, 5.0]), [0.0, 2.0, 5.0])  # depth is untouched by a yaw
    R = c.rotation(np.eye(3))
    assert np.allclose(R, rot_z(math.pi / 2))
    d = planar_correction(np.array([3.0, -1.0, 2.5]), 0.1, np.array([2.0, -1.0, 2.0]), 0.1)
    assert d.yaw == pytest.approx(0.0) and np.allclose(d.t, [1.0, 0.0, 0.5])


def test_the_applied_correction_moves_at_the_bounded_rate_and_converges():
    f = AppliedCorrection(_cfg(max_translation_rate_mps=0.1))
    f.on_estimate(_estimate(0, t=(1.0, 0.0, 0.0)))  # 1 m north, 2 sigma: consistent
    assert f.state == CORRECTING
    p = np.array([5.0, 0.0, 3.0])
    sent = [f.step(i * STEP, p, np.eye(3), _odom_cov()) for i in range(151)]
    xs = np.array([s.position[0] for s in sent])
    assert xs[0] == pytest.approx(5.0)  # the first sample only anchors the clock
    assert np.allclose(np.diff(xs[:100]), 0.01)  # 0.1 m/s at 10 Hz: 1 cm per sample
    assert xs[10] == pytest.approx(5.1) and xs[100] == pytest.approx(6.0) and xs[150] == pytest.approx(6.0)
    assert f.reset_count == 0 and not any(s.reset for s in sent)


def test_while_moving_the_correction_is_spread_over_the_distance_travelled():
    """hold 0.005 m/s + 0.01 m per metre: at 0.5 m/s a 0.1 s step may move the correction 0.5 mm + 0.5 mm, capped
    by the maximum rate (0.05 m/s = 5 mm per step)."""
    f = AppliedCorrection(
        _cfg(max_translation_rate_mps=0.05, hold_translation_rate_mps=0.005, translation_per_metre=0.01)
    )
    assert f.step_limits(0.1, 0.05)[0] == pytest.approx(0.0005 + 0.0005)
    assert f.step_limits(0.1, 2.0)[0] == pytest.approx(0.005)  # the cap
    g = AppliedCorrection(
        _cfg(max_translation_rate_mps=0.05, hold_translation_rate_mps=0.005, odometry_growth_factor=3.0)
    )
    assert g.step_limits(0.1, 0.0, 0.001)[0] == pytest.approx(0.0005 + 3 * 0.001)  # following the odometry's drift
    f.on_estimate(_estimate(0, t=(0.0, 1.0, 0.0), odom_sigma=1.0))
    sent = [f.step(i * STEP, np.array([0.05 * i, 0.0, 3.0]), np.eye(3), _odom_cov(1.0)) for i in range(101)]
    offsets = np.array([s.position[1] for s in sent])
    assert np.allclose(np.diff(offsets), 0.001)  # 1 mm per step, 10 cm over 5 m travelled
    assert offsets[-1] == pytest.approx(0.1)


def test_a_significant_step_in_the_map_closes_with_the_time_constant_down_to_the_deadband():
    """A 1 m step of the map's correction, its 1-sigma 0.1 m per axis (0.1 sqrt(3) = 0.173 m), time constant 10 s, a
    1 mm/s slow budget, cap 0.1 m/s: each 0.1 s step closes 1 % of the gap beyond the deadband (0.827 m -> 8.3 mm,
    below the 10 mm cap), so after n steps the gap is 0.173 + 0.827 * 0.99**n while that term beats the budget."""
    f = AppliedCorrection(
        _cfg(
            max_translation_rate_mps=0.1,
            hold_translation_rate_mps=0.001,
            convergence_time_s=10.0,
            convergence_deadband_sigma=1.0,
            estimate_max_age_s=3600.0,
        )
    )
    f.on_estimate(_estimate(0, t=(1.0, 0.0, 0.0), map_sigma=0.1))
    p = np.array([5.0, 0.0, 3.0])
    sent = [f.step(i * STEP, p, np.eye(3), _odom_cov()) for i in range(401)]
    xs = np.array([s.position[0] for s in sent])
    assert np.isfinite(xs).all()
    band = 0.1 * math.sqrt(3.0)
    assert xs[1] - xs[0] == pytest.approx((1.0 - band) * 0.01)
    for n in (100, 300):  # 10 s: 63 % of the excess closed; 30 s: 95 %
        assert 6.0 - xs[n] == pytest.approx(band + (1.0 - band) * 0.99**n, rel=1e-9)
    assert np.all(np.diff(xs) <= 0.1 * 0.1 + 1e-12) and np.all(np.diff(xs) >= 0.0)  # never beyond the cap, no overshoot
    # without the convergence term the same step closes at the 1 mm/s budget: 4 cm in 40 s
    g = AppliedCorrection(
        _cfg(max_translation_rate_mps=0.1, hold_translation_rate_mps=0.001, estimate_max_age_s=3600.0)
    )
    g.on_estimate(_estimate(0, t=(1.0, 0.0, 0.0), map_sigma=0.1))
    last = [g.step(i * STEP, p, np.eye(3), _odom_cov()) for i in range(401)][-1]
    assert last.position[0] - 5.0 == pytest.approx(0.04)


def test_a_large_gap_converges_at_the_capped_rate_and_a_gap_within_the_deadband_at_the_budget():
    f = AppliedCorrection(
        _cfg(
            max_translation_rate_mps=0.05,
            hold_translation_rate_mps=0.002,
            convergence_time_s=10.0,
            convergence_deadband_sigma=2.0,
            reset_gap_m=10.0,
            gate_floor_m=5.0,
        )
    )
    # 2.5 m: (2.5 - 2 * 0.173) / 10 s = 0.215 m/s wanted, 0.05 m/s allowed: 5 mm per 0.1 s step, a straight line
    f.on_estimate(_estimate(0, t=(0.0, 2.5, 0.0), map_sigma=0.1))
    p = np.array([0.0, 0.0, 3.0])
    ys = np.array([f.step(i * STEP, p, np.eye(3), _odom_cov()).position[1] for i in range(201)])
    assert np.allclose(np.diff(ys), 0.005)
    # a 0.3 m gap to an estimate of 1-sigma 0.1 per axis lies within 2 sigma (0.346 m): only the 2 mm/s budget
    g = AppliedCorrection(
        _cfg(
            max_translation_rate_mps=0.05,
            hold_translation_rate_mps=0.002,
            convergence_time_s=10.0,
            convergence_deadband_sigma=2.0,
        )
    )
    g.on_estimate(_estimate(0, t=(0.3, 0.0, 0.0), map_sigma=0.1))
    xs = np.array([g.step(i * STEP, p, np.eye(3), _odom_cov()).position[0] for i in range(51)])
    assert np.allclose(np.diff(xs), 0.0002)
    assert g.step_limits(0.1, 0.0, gap_m=0.3, map_sigma=(0.173, 0.0))[0] == pytest.approx(0.0002)
    assert g.step_limits(0.1, 0.0, gap_m=0.746, map_sigma=(0.173, 0.0))[0] == pytest.approx(0.004)
    # a fixed deadband (ArduSub's VISO_POS_M_NSE) when it is the larger: 0.5 m gap, 0.2 m band, 10 s -> 3 mm per step
    h = AppliedCorrection(
        _cfg(
            max_translation_rate_mps=0.05,
            hold_translation_rate_mps=0.0,
            convergence_time_s=10.0,
            convergence_deadband_m=0.2,
            convergence_deadband_sigma=1.0,
        )
    )
    assert h.step_limits(0.1, 0.0, gap_m=0.5, map_sigma=(0.1, 0.0))[0] == pytest.approx(0.003)
    assert h.step_limits(0.1, 0.0, gap_m=0.5, map_sigma=(0.4, 0.0))[0] == pytest.approx(0.001)
    assert h.step_limits(0.1, 0.0, gap_m=0.15, map_sigma=(0.1, 0.0))[0] == 0.0


def test_a_significant_heading_gap_closes_with_the_time_constant_without_swinging_the_position():
    """2 deg of heading at 100 m from the origin, 0.1 deg 1-sigma, deadband 1 sigma, 10 s: 0.019 deg per 0.1 s step
    (under the 1 deg/s cap) while the position, 3.3 m through the lever arm, moves at most the 5 cm/s cap."""
    f = AppliedCorrection(
        _cfg(
            max_translation_rate_mps=0.05,
            max_yaw_rate_deg_s=1.0,
            hold_yaw_rate_deg_s=0.0,
            convergence_time_s=10.0,
            convergence_deadband_sigma=1.0,
            gate_floor_m=5.0,
            reset_gap_m=10.0,
        )
    )
    p = np.array([100.0, 0.0, 3.0])
    f.on_estimate(
        CorrectionEstimate(
            0,
            True,
            PlanarCorrection(np.zeros(3), math.radians(2.0)),
            np.diag([0.01] * 3 + [math.radians(0.1) ** 2]),
            p,
            np.diag([4.0] * 3 + [1e-3]),
        )
    )
    prev = f.step(0, p, np.eye(3), _odom_cov())
    s = f.step(STEP, p, np.eye(3), _odom_cov())
    assert math.degrees(f.applied.yaw) == pytest.approx(1.9 * 0.01)
    for i in range(2, 300):
        assert np.linalg.norm(s.position - prev.position) <= 0.05 * 0.1 + 1e-9
        prev, s = s, f.step(i * STEP, p, np.eye(3), _odom_cov())
    assert math.degrees(f.applied.yaw) == pytest.approx(2.0 - 0.1 - 1.9 * 0.99**299, rel=1e-6)
    assert np.isfinite(s.position).all()


def test_a_heading_correction_far_from_the_origin_does_not_swing_the_position():
    """1 deg of yaw at 100 m from the origin is 1.75 m through the lever arm: the position still moves at the
    bounded rate, the heading at its own."""
    f = AppliedCorrection(_cfg(max_translation_rate_mps=0.05, max_yaw_rate_deg_s=0.5))
    p = np.array([100.0, 0.0, 3.0])
    f.on_estimate(
        CorrectionEstimate(
            0,
            True,
            PlanarCorrection(np.zeros(3), math.radians(1.0)),
            np.diag([0.5] * 3 + [1e-4]),
            p,
            np.diag([4.0] * 3 + [1e-3]),
        )
    )
    prev = first = f.step(0, p, np.eye(3), _odom_cov())
    for i in range(1, 40):
        s = f.step(i * STEP, p, np.eye(3), _odom_cov())
        assert np.linalg.norm(s.position - prev.position) <= 0.05 * 0.1 + 1e-9
        prev = s
    assert f.applied.yaw == pytest.approx(math.radians(1.0))  # 0.5 deg/s: there after 2 s
    assert np.linalg.norm(prev.position - first.position) == pytest.approx(0.05 * 3.9)  # still closing 1.75 m
    assert f.reset_count == 0


def test_a_large_gap_is_a_declared_reset_at_most_once_per_interval():
    f = AppliedCorrection(_cfg(reset_gap_m=3.0, reset_min_interval_s=100.0, gate_floor_m=5.0))
    p = np.zeros(3)
    f.step(0, p, np.eye(3), _odom_cov())
    f.on_estimate(_estimate(STEP, t=(5.0, 0.0, 0.0)))
    s = f.step(STEP, p, np.eye(3), _odom_cov())
    assert s.reset and f.reset_count == 1 and f.reset_stamp_ns == STEP
    assert np.allclose(s.position, [5.0, 0.0, 0.0])  # closed at once
    f.on_estimate(_estimate(2 * STEP, t=(0.0, 0.0, 0.0)))  # 5 m back, 0.2 s later: too soon for another reset
    s2 = f.step(2 * STEP, p, np.eye(3), _odom_cov())
    assert not s2.reset and f.reset_count == 1
    assert s2.position[0] == pytest.approx(5.0 - 0.01)  # closing at the bounded rate instead
    t_late = STEP + 100 * NS
    f.on_estimate(_estimate(t_late - STEP, t=(0.0, 0.0, 0.0)))
    f.step(t_late - STEP, p, np.eye(3), _odom_cov())
    s3 = f.step(t_late, p, np.eye(3), _odom_cov())
    assert s3.reset and f.reset_count == 2 and np.allclose(s3.position, 0.0)


def test_a_reset_needs_the_gap_to_last():
    """reset_confirm_s: a map that jumps 5 m for 10 s and comes back is closed toward at the bounded rate, never
    stepped to; one that stays 5 m away for 20 s is a reset."""
    f = AppliedCorrection(_cfg(reset_confirm_s=20.0, gate_floor_m=5.0, max_translation_rate_mps=0.01))
    p = np.zeros(3)
    f.on_estimate(_estimate(0, t=(5.0, 0.0, 0.0)))
    for i in range(100):  # 10 s away
        assert not f.step(i * STEP, p, np.eye(3), _odom_cov()).reset
    f.on_estimate(_estimate(100 * STEP, t=(0.0, 0.0, 0.0)))  # back
    for i in range(100, 400):
        assert not f.step(i * STEP, p, np.eye(3), _odom_cov()).reset
    f.on_estimate(_estimate(400 * STEP, t=(5.0, 0.0, 0.0)))  # away for good
    resets = [i for i in range(400, 700) if f.step(i * STEP, p, np.eye(3), _odom_cov()).reset]
    assert resets == [600] and f.reset_count == 1


def test_the_gate_has_hysteresis_and_a_dwell_before_trusting_again():
    g = ConsistencyGate(0.999, 0.99999, 30.0)
    enter, leave = chi2.ppf(0.999, 3), chi2.ppf(0.99999, 3)
    assert enter == pytest.approx(16.27, abs=0.01) and leave == pytest.approx(25.90, abs=0.01)
    assert not g.update(0, 20.0)  # between the thresholds: not trusted yet
    assert g.update(1 * NS, 10.0)  # within the enter quantile
    assert g.update(2 * NS, 20.0)  # between: stays trusted (hysteresis)
    assert not g.update(3 * NS, 30.0)  # beyond the leave quantile: leaves at once
    assert not g.update(10 * NS, 1.0)  # consistent again, but within the dwell
    assert not g.update(32 * NS, 20.0)  # after the dwell, but not within the enter quantile
    assert g.update(33 * NS, 16.0)
    assert (g.enter_count, g.leave_count) == (2, 1)
    assert not g.update(34 * NS, math.nan)  # a NaN statistic is never trusted
    with pytest.raises(ValueError):
        ConsistencyGate(0.99999, 0.999, 1.0)


def test_an_inconsistent_map_holds_the_applied_correction_instead_of_dropping_it():
    f = AppliedCorrection(_cfg(max_translation_rate_mps=10.0))
    p = np.array([2.0, 0.0, 3.0])
    f.step(0, p, np.eye(3), _odom_cov())
    f.on_estimate(_estimate(0, t=(0.5, 0.0, 0.0)))
    s = f.step(STEP, p, np.eye(3), _odom_cov())
    assert np.allclose(s.position, [2.5, 0.0, 3.0]) and s.state == CORRECTING
    f.on_estimate(_estimate(2 * STEP, t=(20.0, 0.0, 0.0)))  # the map jumps 20 m: inconsistent with 0.5 m odometry
    assert f.state == HOLDING and f.gate.leave_count == 1
    s = f.step(3 * STEP, p + [0.1, 0.0, 0.0], np.eye(3), _odom_cov())
    assert np.allclose(s.position, [2.6, 0.0, 3.0])  # odometry motion + the held 0.5 m, no step
    f.on_estimate(_estimate(4 * STEP, valid=False))  # a restarted mapper with an empty map: still held
    s = f.step(5 * STEP, p + [0.2, 0.0, 0.0], np.eye(3), _odom_cov())
    assert np.allclose(s.position, [2.7, 0.0, 3.0]) and s.state == HOLDING


def test_a_stale_estimate_holds():
    f = AppliedCorrection(_cfg(estimate_max_age_s=30.0))
    f.on_estimate(_estimate(0, t=(0.2, 0.0, 0.0)))
    f.step(0, np.zeros(3), np.eye(3), _odom_cov())
    assert f.step(29 * NS, np.zeros(3), np.eye(3), _odom_cov()).state == CORRECTING
    assert f.step(31 * NS, np.zeros(3), np.eye(3), _odom_cov()).state == HOLDING


def test_the_sent_covariance_is_the_odometry_before_and_the_map_after_convergence():
    f = AppliedCorrection(_cfg(max_translation_rate_mps=0.1))
    p = np.array([5.0, 0.0, 3.0])
    s = f.step(0, p, np.eye(3), _odom_cov(0.5))
    assert f.state == ODOMETRY and np.allclose(s.cov_ros, _odom_cov(0.5))
    f.on_estimate(_estimate(0, t=(0.3, 0.0, 0.0), map_sigma=0.1, odom_sigma=0.5))
    s = f.step(STEP, p, np.eye(3), _odom_cov(0.5))  # 1 cm applied, 29 cm to go
    # bounds: odometry 0.25 + 0.01^2 per axis on x (trace 0.7501) or map 0.01 + 0.29^2 on x (trace 0.1141): the map's
    assert s.cov_ros[0, 0] == pytest.approx(0.01 + 0.29**2) and s.cov_ros[1, 1] == pytest.approx(0.01)
    for i in range(2, 40):
        s = f.step(i * STEP, p, np.eye(3), _odom_cov(0.6))
    # converged: the map's keyframe variance plus the odometry's growth since (0.36 - 0.25)
    assert s.cov_ros[0, 0] == pytest.approx(0.01 + 0.11)
    assert s.cov_ros[2, 2] == pytest.approx(0.01 + 0.11)
    assert s.cov_ros[3, 3] == pytest.approx(1e-4)  # roll/pitch are the odometry's
    assert np.all(np.linalg.eigvalsh(s.cov_ros) > 0)


def test_a_checkpointed_correction_resumes_without_a_jump():
    f = AppliedCorrection(_cfg(max_translation_rate_mps=10.0))
    f.on_estimate(_estimate(0, t=(0.7, -0.2, 0.0), yaw=0.01))
    f.step(0, np.zeros(3), np.eye(3), _odom_cov())
    before = f.step(STEP, np.ones(3), np.eye(3), _odom_cov())
    g = AppliedCorrection(_cfg())
    g.load_state(f.state_dict())
    after = g.step(2 * STEP, np.ones(3), np.eye(3), _odom_cov())
    assert np.allclose(after.position, before.position) and after.state == HOLDING


def _odometry(stamp_ns: int, xyz, yaw: float = 0.0, sigma: float = 0.5):
    from onboard.frames import quat_from_rot

    return msgs.Odometry(
        header=msgs.header(stamp_ns, "world"),
        child_frame_id="body",
        pose=msgs.PoseWithCovariance(
            pose=msgs.Pose(position=msgs.point(xyz), orientation=msgs.quaternion(quat_from_rot(rot_z(yaw)))),
            covariance=msgs.f64(_odom_cov(sigma), 36),
        ),
        twist=msgs.TwistWithCovariance(
            twist=msgs.Twist(linear=msgs.vector3((0.3, 0, 0)), angular=msgs.vector3((0, 0, 0))),
            covariance=msgs.f64(np.eye(6) * 1e-4, 36),
        ),
    )


def test_the_component_sends_every_odometry_sample_and_reports_its_state():
    cfg = OasisConfig()
    comp = CorrectionComponent(cfg)
    out = comp.handle("nav/odometry", _odometry(NS, (1.0, 2.0, 3.0), yaw=0.3))
    corrected = [m for s, m in out if s == "nav/corrected"]
    status = [m for s, m in out if s == "nav/correction_status"]
    assert len(corrected) == 1 and status[0].state == ODOMETRY
    p = corrected[0].pose.pose.position
    assert (p.x, p.y, p.z) == pytest.approx((1.0, 2.0, 3.0)) and corrected[0].twist.twist.linear.x == pytest.approx(0.3)
    mc = msgs.MapCorrection(
        header=msgs.header(NS, "world"),
        valid=True,
        landmarks=3,
        keyframe=4,
        translation=msgs.vector3((0.2, 0.0, 0.0)),
        yaw=0.0,
        covariance=msgs.f64(np.diag([0.01] * 3 + [1e-4]), 16),
        odometry_position=msgs.point((1.0, 2.0, 3.0)),
        odometry_covariance=msgs.f64(np.diag([0.25] * 3 + [1e-4]), 16),
    )
    out = comp.handle("nav/map_correction", msgs.decode(msgs.encode(mc), "oasis_msgs/msg/MapCorrection"))
    assert [m.state for s, m in out if s == "nav/correction_status"] == [CORRECTING]
    comp.handle("nav/odometry", _odometry(NS + STEP, (1.0, 2.0, 3.0), yaw=0.3))
    out = comp.handle("nav/odometry", _odometry(NS + 2 * STEP, (1.0, 2.0, 3.0), yaw=0.3))
    p = next(m for s, m in out if s == "nav/corrected").pose.pose.position
    assert p.x == pytest.approx(1.0 + 2 * comp.filter.step_limits(0.1, 0.0)[0])  # holding station
    bad = msgs.MapCorrection(
        header=msgs.header(NS, "world"),
        valid=True,
        landmarks=3,
        keyframe=4,
        translation=msgs.vector3((math.nan, 0.0, 0.0)),
        yaw=0.0,
        covariance=msgs.f64(np.eye(4), 16),
        odometry_position=msgs.point((1.0, 2.0, 3.0)),
        odometry_covariance=msgs.f64(np.eye(4), 16),
    )
    assert comp.handle("nav/map_correction", bad) == [] and comp.counters["map_correction_bad"] == 1
    assert comp.handle("nav/odometry", _odometry(NS, (1.0, 2.0, 3.0))) == []  # out of order
    ticked = comp.tick(NS + 5 * NS)
    assert [s for s, _ in ticked] == ["nav/correction_status"]
    msgs.encode(ticked[0][1])  # a valid CDR message
