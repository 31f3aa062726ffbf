"""The odometry EKF component on synthetic dives with known truth."""

from __future__ import annotations

import math

import numpy as np
import pytest

from onboard.bus import types as msgs
from onboard.config import from_dict
from onboard.frames import rot_from_quat, so3_exp, so3_log
from onboard.nav.ekf import EkfComponent
from onboard.harness.synthetic.nav import SensorNoise, run_ekf
from onboard.harness.synthetic.nav import simulate as _simulate
from onboard.runtime import HEALTH_DEGRADED, HEALTH_OK, HEALTH_STARTING


def simulate(duration_s: float, **kw):
    """The synthetic dives of these tests: a 50 Hz IMU to keep them fast, and no compass bias unless asked
    (a constant heading error is a drift the EKF cannot remove, only account for)."""
    kw.setdefault("imu_hz", 50.0)
    kw.setdefault("noise", SensorNoise(heading_bias_sigma=0.0))
    return _simulate(duration_s, **kw)


def position(o) -> np.ndarray:
    p = o.pose.pose.position
    return np.array([p.x, p.y, p.z])


def rotation(o) -> np.ndarray:
    q = o.pose.pose.orientation
    return rot_from_quat(np.array([q.w, q.x, q.y, q.z]))


def pose_cov(o) -> np.ndarray:
    return np.asarray(o.pose.covariance).reshape(6, 6)


def pose_error(dive, o) -> np.ndarray:
    """[dp (world), dphi (world-fixed axes)] of truth relative to the estimate, ROS order."""
    p, _, R = dive.truth_at(msgs.stamp_ns(o))
    return np.concatenate([p - position(o), so3_log(R @ rotation(o).T)])


def nees(dive, o, idx=slice(0, 6)) -> float:
    e = pose_error(dive, o)[idx]
    return float(e @ np.linalg.solve(pose_cov(o)[idx, idx], e))


# --- drift and consistency ---------------------------------------------------------------------


def test_dead_reckoning_drift_is_bounded(lawnmower_dive):
    dive, ekf, run = lawnmower_dive
    assert dive.distance_m > 55.0
    final = run.odometry[-1]
    err = pose_error(dive, final)
    horizontal = float(np.hypot(err[0], err[1]))
    # DVL sigma 1 cm/s, heading 3 deg: well under 0.5 % of the distance travelled
    assert horizontal < 0.005 * dive.distance_m, horizontal
    assert abs(err[2]) < 0.05  # depth from pressure
    assert np.degrees(np.abs(err[3:])).max() < 1.0  # attitude
    # and the filter knows how large its error is
    assert horizontal < 3.0 * math.sqrt(max(np.linalg.eigvalsh(pose_cov(final)[:2, :2])))
    assert ekf.stats.dvl_used > 1100 and ekf.stats.dvl_gated == 0
    assert ekf.health_status()[0] == HEALTH_OK


def test_biases_are_estimated(lawnmower_dive):
    _, ekf, _ = lawnmower_dive
    f = ekf.filter
    for est, true, sl in (
        (f.gyro_bias, (0.002, -0.0015, 0.001), slice(9, 12)),
        (f.accel_bias, (0.03, -0.02, 0.04), slice(12, 15)),
    ):
        sigma = np.sqrt(np.diag(f.P[sl, sl]))
        assert np.all(np.abs(est - np.array(true)) < 3.0 * sigma), (est, true, sigma)
    assert np.sqrt(np.diag(f.P[9:11, 9:11])).max() < 2e-4  # roll/pitch gyro biases pinned by the attitude
    assert np.sqrt(f.P[14, 14]) < 0.01  # vertical accel bias pinned by depth + DVL


def test_pose_covariance_is_consistent_nees():
    """Average NEES of the 6-DoF pose over Monte Carlo runs stays near its dof (chi-square consistency)."""
    values = []
    for seed in range(3):
        dive = simulate(30.0, seed=100 + seed, noise=SensorNoise())  # with a random compass bias
        run = run_ekf(EkfComponent(from_dict({})), dive)
        values.append([nees(dive, o) for o in run.odometry[250::12]])  # after 10 s of convergence
    anees = np.mean(values)
    # 6 dof; the filter may be a little conservative (attitude measurements and the Joseph update with
    # the position gain masked), never optimistic by more than the Monte Carlo spread
    assert 2.0 < anees < 9.0, anees
    per_time = np.mean(values, axis=0)
    assert np.mean(per_time < 16.8) > 0.9  # chi2(6) 99 % for a single run; averaged values sit well below


# --- DVL lock loss ---------------------------------------------------------------------------


def test_lock_loss_grows_covariance_without_jumps():
    loss = (30.0, 45.0)
    dive = simulate(60.0, seed=3, dvl_lost=[loss], noise=SensorNoise())
    ekf = EkfComponent(from_dict({}))
    run = run_ekf(ekf, dive)
    t = np.array(run.stamps) / 1e9
    sig_xy = np.array([np.trace(pose_cov(o)[:2, :2]) for o in run.odometry])
    vel_var = np.array([np.trace(np.asarray(o.twist.covariance).reshape(6, 6)[:3, :3]) for o in run.odometry])
    during = (t > loss[0] + 0.2) & (t < loss[1])
    # nothing corrects the velocity: its covariance only grows. (The position covariance grows overall but
    # not monotonically: its heading part shrinks while the vehicle heads back towards the origin.)
    assert np.all(np.diff(vel_var[during]) >= -1e-12), "velocity covariance shrank during lock loss"
    assert vel_var[during][-1] > 30.0 * vel_var[during][0]
    assert sig_xy[during][-1] > 4.0 * sig_xy[during][0]
    i_end = int(np.searchsorted(t, loss[1]))
    assert vel_var[i_end - 1] > 10 * vel_var[i_end + 25]  # regaining lock shrinks the velocity covariance
    # no jump in position when lock returns: steps stay those of a 0.5 m/s vehicle at 25 Hz (2 cm)
    pos = np.array([position(o) for o in run.odometry])
    steps = np.linalg.norm(np.diff(pos[:, :2], axis=0), axis=1)
    around = (t[1:] > loss[1] - 1.0) & (t[1:] < loss[1] + 3.0)
    assert steps[around].max() < 0.03, steps[around].max()
    assert ekf.stats.dvl_invalid == pytest.approx(150, abs=2)
    # the accumulated error stays inside the (grown) covariance
    final = run.odometry[-1]
    e = pose_error(dive, final)[:2]
    assert float(e @ np.linalg.solve(pose_cov(final)[:2, :2], e)) < 13.8  # chi2(2) 99.9 %


def test_lock_loss_reported_in_health():
    dive = simulate(20.0, seed=4, dvl_lost=[(10.0, 20.0)])
    ekf = EkfComponent(from_dict({}))
    run_ekf(ekf, dive)
    state, text = ekf.health_status()
    assert state == HEALTH_DEGRADED and "lock lost" in text


def test_figure_of_merit_and_invalid_are_rejected():
    bad = [15.0, 15.5, 22.0]
    dive = simulate(30.0, seed=5, dvl_bad_fom=bad)
    ekf = EkfComponent(from_dict({}))
    run = run_ekf(ekf, dive)
    assert ekf.stats.dvl_fom_rejected == len(bad)
    # the corrupted velocities (1.5 m/s off) never reached the estimate
    for o in run.odometry[::10]:
        _, v_true, R = dive.truth_at(msgs.stamp_ns(o))
        v = o.twist.twist.linear
        assert np.linalg.norm(np.array([v.x, v.y, v.z]) - R.T @ v_true) < 0.1


def test_dvl_outlier_without_fom_is_gated():
    dive = simulate(30.0, seed=6)
    msgs_list = []
    for stream, stamp, m in dive.messages:
        if stream == "dvl/velocity" and 20e9 < stamp < 20.2e9:
            m = msgs.DvlVelocity(
                header=m.header,
                velocity=msgs.vector3((3.0, -2.0, 1.0)),
                covariance=m.covariance,
                valid=True,
                figure_of_merit_mps=-1.0,
                altitude_m=3.0,
                source="sim",
            )
        msgs_list.append((stream, stamp, m))
    dive.messages = msgs_list
    ekf = EkfComponent(from_dict({}))
    run_ekf(ekf, dive)
    assert ekf.stats.dvl_gated >= 1
    assert np.linalg.norm(pose_error(dive, ekf.odometry())[:2]) < 0.1


def test_dvl_in_device_frame_with_mounting_rotation():
    """A DVL mounted yawed 45 deg reporting in its own frame gives the same solution as one reporting in body."""
    yaw = math.radians(45.0)
    cfg = from_dict({"frames": {"body_T_dvl": {"x": -0.05, "z": 0.15, "yaw_deg": 45.0}}})
    dive = simulate(30.0, seed=7)
    dvl_R_body = so3_exp(np.array([0.0, 0.0, yaw])).T
    converted = []
    for stream, stamp, m in dive.messages:
        if stream == "dvl/velocity":
            v = dvl_R_body @ np.array([m.velocity.x, m.velocity.y, m.velocity.z])
            m = msgs.DvlVelocity(
                header=msgs.header(stamp, "dvl"),
                velocity=msgs.vector3(v),
                covariance=m.covariance,
                valid=m.valid,
                figure_of_merit_mps=m.figure_of_merit_mps,
                altitude_m=m.altitude_m,
                source="sim",
            )
        converted.append((stream, stamp, m))
    ref = EkfComponent(cfg)
    run_ekf(ref, dive)
    dive.messages = converted
    rot = EkfComponent(cfg)
    run_ekf(rot, dive)
    np.testing.assert_allclose(position(rot.odometry()), position(ref.odometry()), atol=1e-6)
    assert rot.stats.dvl_used == ref.stats.dvl_used > 250


def test_lever_arm_is_modelled():
    """A 1 m DVL lever arm through the turns: the EKF with the right lever arm beats one told it is zero."""
    lever = (-1.0, 0.0, 0.5)
    dive = simulate(40.0, seed=8, dvl_lever_m=lever)
    errors = []
    for arm in (lever, (0.0, 0.0, 0.0)):
        cfg = from_dict({"frames": {"body_T_dvl": {"x": arm[0], "y": arm[1], "z": arm[2]}}})
        ekf = EkfComponent(cfg)
        run = run_ekf(ekf, dive)
        errors.append(max(np.linalg.norm(pose_error(dive, o)[:2]) for o in run.odometry[::50]))
    assert errors[0] < 0.15 and errors[1] > 2 * errors[0], errors


# --- absolute mode ---------------------------------------------------------------------------


def test_absolute_mode_converges_to_fixes_and_gates_outliers():
    cfg = from_dict({"ekf": {"mode": "absolute"}})
    dive = simulate(60.0, seed=9, fix_hz=1.0, dvl_hz=0.0, fix_outliers={20: 15.0, 35: -12.0})
    ekf = EkfComponent(cfg)
    run = run_ekf(ekf, dive)
    assert ekf.stats.fix_gated == 2 and ekf.stats.fix_forced == 0
    assert ekf.stats.fix_used >= 56
    t = np.array(run.stamps) / 1e9
    errs = np.array([np.linalg.norm(pose_error(dive, o)[:2]) for o in run.odometry])
    sig = np.array([math.sqrt(np.trace(pose_cov(o)[:2, :2])) for o in run.odometry])
    assert sig[0] > 100.0  # unknown before the first fix
    assert errs[t > 10].max() < 1.0  # fix sigma 0.3 m, no DVL
    assert np.sqrt(np.mean(errs[t > 10] ** 2)) < 0.4
    assert sig[-1] < 0.6
    # the outliers made no jump: the estimate stayed within a metre of the truth around them
    near = (t > 19.5) & (t < 23.0)
    assert errs[near].max() < 1.0
    assert ekf.health_status()[0] == HEALTH_OK


def test_absolute_mode_recovers_from_a_persistent_offset():
    """Fixes that all disagree (e.g. a USBL re-surveyed) are forced in after max_consecutive_rejections."""
    cfg = from_dict({"ekf": {"mode": "absolute"}})
    shift = {i: 25.0 for i in range(20, 60)}
    dive = simulate(50.0, seed=10, fix_hz=1.0, fix_outliers=shift)
    ekf = EkfComponent(cfg)
    run_ekf(ekf, dive)
    assert ekf.stats.fix_forced >= 1
    p_true, _, _ = dive.truth_at(msgs.stamp_ns(ekf.odometry()))
    assert abs(position(ekf.odometry())[0] - (p_true[0] + 25.0)) < 1.0


def test_compass_bias_is_carried_with_dvl_and_estimated_with_fixes():
    """A compass off by 3 deg: with the DVL alone the heading bias keeps its prior (unobservable) and the
    position covariance covers the drift it causes; add fixes and the bias is estimated."""
    bias = math.radians(3.0)

    def dive(fix_hz: float):
        d = _simulate(60.0, seed=18, imu_hz=50.0, fix_hz=fix_hz, noise=SensorNoise(heading_bias_sigma=0.0))
        msgs_list = []
        for stream, stamp, m in d.messages:  # add the constant compass error to every attitude message
            if stream == "autopilot/attitude":
                q = m.quaternion
                R = so3_exp(np.array([0.0, 0.0, bias])) @ rot_from_quat(np.array([q.w, q.x, q.y, q.z]))
                from onboard.frames import quat_from_rot

                m = msgs.QuaternionStamped(header=m.header, quaternion=msgs.quaternion(quat_from_rot(R)))
            msgs_list.append((stream, stamp, m))
        d.messages = msgs_list
        return d

    d = dive(0.0)
    dvl_only = EkfComponent(from_dict({}))
    run_ekf(dvl_only, d)
    prior = math.radians(dvl_only.cfg.heading_bias_sigma_deg)  # Gauss-Markov: it stays at its stationary sigma
    assert math.sqrt(dvl_only.filter.P[15, 15]) == pytest.approx(prior, rel=0.05)
    final = dvl_only.odometry()
    e = pose_error(d, final)[:2]
    assert np.linalg.norm(e) > 0.1  # the bias made it drift
    assert float(e @ np.linalg.solve(pose_cov(final)[:2, :2], e)) < 13.8  # ... inside the covariance

    d = dive(1.0)
    both = EkfComponent(from_dict({"ekf": {"mode": "absolute"}}))
    run_ekf(both, d)
    sigma = math.sqrt(both.filter.P[15, 15])
    assert sigma < 0.5 * prior
    assert abs(both.filter.heading_bias - bias) < 3.0 * sigma + math.radians(0.2)


def test_fixes_are_ignored_in_dvl_mode():
    dive = simulate(10.0, seed=11, fix_hz=1.0)
    ekf = EkfComponent(from_dict({}))
    run_ekf(ekf, dive)
    assert ekf.stats.fix_ignored == 10 and ekf.stats.fix_used == 0


# --- time handling ---------------------------------------------------------------------------


def test_out_of_order_and_stale_messages_are_counted_and_skipped():
    dive = simulate(20.0, seed=12)
    ref = EkfComponent(from_dict({}))
    run_ekf(ref, dive)
    messy = list(dive.messages)
    imu_idx = [i for i, m in enumerate(messy) if m[0] == "autopilot/imu"]
    # a late duplicate of an IMU sample, two swapped IMU samples, and an old DVL solution
    a, b = imu_idx[700], imu_idx[701]
    messy[a], messy[b] = messy[b], messy[a]
    messy.insert(imu_idx[310], messy[imu_idx[300]])
    dvl = next(m for m in messy if m[0] == "dvl/velocity" and m[1] > 15e9)
    old = msgs.DvlVelocity(
        header=msgs.header(dvl[1] - 1_000_000_000, "body"),
        velocity=msgs.vector3((5.0, 5.0, 5.0)),
        covariance=dvl[2].covariance,
        valid=True,
        figure_of_merit_mps=0.001,
        altitude_m=2.0,
        source="sim",
    )
    messy.insert(messy.index(dvl) + 1, ("dvl/velocity", dvl[1] - 1_000_000_000, old))
    dive.messages = messy
    ekf = EkfComponent(from_dict({}))
    run_ekf(ekf, dive)
    assert ekf.stats.imu_out_of_order == 2
    assert ekf.stats.stale == 1
    assert np.linalg.norm(position(ekf.odometry()) - position(ref.odometry())) < 0.02


def test_measurements_between_imu_samples_are_applied_at_their_stamp():
    """DVL/depth stamps fall inside IMU intervals; the filter splits the interval instead of rounding."""
    dive = simulate(10.0, seed=13)
    ekf = EkfComponent(from_dict({}))
    run_ekf(ekf, dive)
    after_init = sum(1 for m in dive.messages if m[0] == "dvl/velocity" and m[1] > ekf.initialised_at_ns)
    assert ekf.stats.dvl_used == after_init > 95
    assert ekf.stats.stale == 0 and ekf.stats.buffer_overflow == 0


def test_imu_gap_is_coasted():
    dive = simulate(40.0, seed=14, imu_gaps=[(20.0, 21.0)])
    ekf = EkfComponent(from_dict({}))
    run = run_ekf(ekf, dive)
    assert ekf.stats.imu_gaps == 1
    assert ekf.stats.coasted_s == pytest.approx(1.0, abs=0.05)
    # the DVL kept the estimate going during the gap (coasting to each measurement), and it stays on track
    t = np.array(run.stamps) / 1e9
    assert ((t > 20.05) & (t < 20.95)).sum() >= 3
    assert max(np.linalg.norm(pose_error(dive, o)[:2]) for o in run.odometry) < 0.15


def test_silent_imu_coasts_on_dvl():
    """No IMU at all after 5 s: DVL and attitude keep the odometry alive (degraded) by coasting."""
    dive = simulate(20.0, seed=15, imu_gaps=[(5.0, 21.0)])
    ekf = EkfComponent(from_dict({}))
    run = run_ekf(ekf, dive)
    t = np.array(run.stamps) / 1e9
    assert (t > 10).sum() > 20
    assert ekf.health_status()[0] == HEALTH_DEGRADED and "no IMU" in ekf.health_status()[1]
    assert np.linalg.norm(pose_error(dive, run.odometry[-1])[:2]) < 1.0


# --- initialisation, output format, bad input --------------------------------------------------


def test_initialises_from_accelerometer_without_attitude():
    dive = simulate(10.0, seed=16, attitude=False)
    ekf = EkfComponent(from_dict({}))
    assert ekf.health_status()[0] == HEALTH_STARTING
    run = run_ekf(ekf, dive)
    assert run.stamps[0] >= 0.5e9  # ekf.init_wait_s of IMU first
    roll, pitch = so3_log(dive.truth_at(run.stamps[-1])[2] @ rotation(run.odometry[-1]).T)[:2]
    assert abs(roll) < math.radians(1.0) and abs(pitch) < math.radians(1.0)


def test_odometry_message_layout(lawnmower_dive):
    dive, ekf, run = lawnmower_dive
    assert abs(len(run.odometry) - ekf.stats.imu / 2) <= 1  # ekf.odometry_decimation = 2
    o = run.odometry[1500]
    assert o.header.frame_id == "world" and o.child_frame_id == "body"
    for cov in (pose_cov(o), np.asarray(o.twist.covariance).reshape(6, 6)):
        np.testing.assert_allclose(cov, cov.T, atol=1e-15)
        assert np.linalg.eigvalsh(cov).min() > -1e-15
    # twist is the body-FRD velocity of the body reference point
    _, v_true, R = dive.truth_at(msgs.stamp_ns(o))
    v = o.twist.twist.linear
    np.testing.assert_allclose([v.x, v.y, v.z], R.T @ v_true, atol=0.03)
    # ROS order: x y z first, then rotations; depth variance small, heading variance of degrees
    d = np.sqrt(np.diag(pose_cov(o)))
    assert d[2] < 0.01 and math.radians(0.05) < d[5] < math.radians(5.0)


def test_malformed_inputs_are_counted():
    ekf = EkfComponent(from_dict({}))
    dive = simulate(2.0, seed=17)
    run_ekf(ekf, dive)
    nan_imu = msgs.Imu(
        header=msgs.header(3_000_000_000, "body"),
        orientation=msgs.quaternion((1, 0, 0, 0)),
        orientation_covariance=msgs.f64([-1.0] + [0.0] * 8),
        angular_velocity=msgs.vector3((math.nan, 0, 0)),
        angular_velocity_covariance=msgs.f64(np.zeros(9)),
        linear_acceleration=msgs.vector3((0, 0, -9.8)),
        linear_acceleration_covariance=msgs.f64(np.zeros(9)),
    )
    bad_pressure = msgs.FluidPressure(header=msgs.header(1_900_000_000, "body"), fluid_pressure=math.nan, variance=0.0)
    assert ekf.handle("autopilot/imu", nan_imu) == []
    assert ekf.handle("autopilot/pressure", bad_pressure) == []
    assert ekf.handle("autopilot/imu", object()) == []
    assert ekf.stats.malformed == 3


def test_non_finite_state_resets_the_filter():
    dive = simulate(4.0, seed=19)
    ekf = EkfComponent(from_dict({}))
    head = [m for m in dive.messages if m[1] < 2e9]
    tail = [m for m in dive.messages if m[1] >= 2e9]
    run_ekf(ekf, type(dive)(head, dive.truth_t_ns, dive.truth_p, dive.truth_v, dive.truth_R, dive.distance_m))
    huge = msgs.Imu(
        header=msgs.header(2_000_000_000 - 1, "body"),
        orientation=msgs.quaternion((1, 0, 0, 0)),
        orientation_covariance=msgs.f64([-1.0] + [0.0] * 8),
        angular_velocity=msgs.vector3((0, 0, 0)),
        angular_velocity_covariance=msgs.f64(np.zeros(9)),
        linear_acceleration=msgs.vector3((1e308, 0, 0)),
        linear_acceleration_covariance=msgs.f64(np.zeros(9)),
    )
    with np.errstate(all="ignore"):
        assert ekf.handle("autopilot/imu", huge) == []
    assert ekf.stats.resets == 1 and not ekf.initialised
    run = run_ekf(ekf, type(dive)(tail, dive.truth_t_ns, dive.truth_p, dive.truth_v, dive.truth_R, dive.distance_m))
    assert ekf.initialised and len(run.odometry) > 40
    assert np.isfinite(position(run.odometry[-1])).all()
    # it continued from the last good position rather than jumping back to the origin
    assert np.linalg.norm(pose_error(dive, run.odometry[0])[:2]) < 0.1
