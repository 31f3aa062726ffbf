"""Nav sensor drift sources: the pool's magnetic heading disturbance, the heading random walk, the DVL scale
error and mounting yaw misalignment; each reproducible by seed and off when its parameter is 0."""

from __future__ import annotations

import math

import numpy as np
import pytest

from onboard.harness.sim.nav_sensors import AttitudeModel, DvlModel, MagneticDisturbance
from onboard.harness.sim.scenario import load_scenario
from onboard.harness.sim.trajectory import Trajectory
from onboard.harness.sim.world import World
from onboard.frames import rot_z

QUIET_HEADING = ["attitude.heading_sigma_deg=0", "attitude.heading_bias_deg=0", "attitude.roll_pitch_sigma_deg=0"]
NO_DRIFT = ["attitude.magnetic_disturbance_deg=0", "attitude.heading_walk_deg_per_sqrt_min=0"]
QUIET_DVL = ["dvl.sigma_mps=0", "dvl.dropout_rate_per_min=0"]
NO_DVL_ERRORS = ["dvl.scale_error_percent=0", "dvl.mount_yaw_error_deg=0"]


def wrap(a: np.ndarray) -> np.ndarray:
    return (np.asarray(a) + math.pi) % (2 * math.pi) - math.pi


def heading_error(overrides: list[str], t: np.ndarray, name: str = "run3") -> np.ndarray:
    sc = load_scenario(name, overrides)
    traj = Trajectory(sc)
    rpy, _R = AttitudeModel(sc, traj).sample(t)
    return wrap(rpy[:, 2] - traj.pose(t)[1][:, 2])


def test_magnetic_field_is_smooth_has_the_rms_and_depends_on_position():
    field = MagneticDisturbance(3.0, 9.0, 4, np.random.default_rng(0))
    g = np.stack(np.meshgrid(np.linspace(-200, 200, 401), np.linspace(-200, 200, 401)), axis=-1).reshape(-1, 2)
    values = field(g)
    assert math.degrees(float(np.sqrt(np.mean(values**2)))) == pytest.approx(3.0, rel=0.1)
    pool = np.stack(np.meshgrid(np.linspace(-6, 6, 25), np.linspace(-3, 3, 13)), axis=-1).reshape(-1, 2)
    assert math.degrees(float(np.std(field(pool)))) > 1.0  # varies over one pool
    # smooth: 10 cm apart, the error changes by at most amplitude x k x 0.1 m
    step = field(pool + np.array([0.1, 0.0])) - field(pool)
    bound = field.amplitude * len(field.phase) * float(np.max(np.linalg.norm(field.k, axis=1))) * 0.1
    assert np.max(np.abs(step)) <= bound + 1e-12 and np.max(np.abs(step)) < math.radians(1.0)


def test_heading_error_follows_the_field_at_the_vehicle_position_and_is_the_pools():
    sc = load_scenario("run3", QUIET_HEADING + ["attitude.heading_walk_deg_per_sqrt_min=0"])
    traj = Trajectory(sc)
    t = np.linspace(0.0, traj.duration_s, 400)
    model = AttitudeModel(sc, traj)
    err = wrap(model.sample(t)[0][:, 2] - traj.pose(t)[1][:, 2])
    np.testing.assert_allclose(err, model.field(traj.pose(t)[0]), atol=1e-9)
    assert np.ptp(err) > math.radians(2.0)
    # the field belongs to the pool: another run seed keeps it, another magnetic seed changes it
    probe = np.array([[0.0, 0.0], [3.0, -2.0], [-4.0, 1.5]])

    def field_of(extra: list[str]) -> np.ndarray:
        other = load_scenario("run3", extra)
        return AttitudeModel(other, Trajectory(other)).field(probe)

    np.testing.assert_array_equal(field_of(["seed=11"]), model.field(probe))
    assert np.max(np.abs(field_of(["attitude.magnetic_seed=11"]) - model.field(probe))) > math.radians(0.5)


def test_heading_walk_is_reproducible_batch_independent_and_grows_like_sqrt_time():
    over = QUIET_HEADING + [
        "attitude.magnetic_disturbance_deg=0",
        "attitude.heading_walk_deg_per_sqrt_min=2.0",
        "attitude.heading_walk_correlation_min=0",
    ]
    t = np.arange(0.0, 200.0, 0.05)
    once = heading_error(over, t)
    np.testing.assert_array_equal(once, heading_error(over, t))
    sc = load_scenario("run3", over)
    traj = Trajectory(sc)
    model = AttitudeModel(sc, traj)
    parts = [model.sample(t[:1000])[0][:, 2], model.sample(t[1000:1001])[0][:, 2], model.sample(t[1001:])[0][:, 2]]
    np.testing.assert_allclose(wrap(np.concatenate(parts) - traj.pose(t)[1][:, 2]), once, atol=1e-12)
    # across seeds the spread after 4 min is q sqrt(4 min) = 4 deg
    ends = np.array([heading_error(over + [f"seed={k}"], np.array([0.0, 240.0]))[-1] for k in range(120)])
    assert math.degrees(float(np.std(ends))) == pytest.approx(4.0, rel=0.2)


def test_heading_walk_with_a_correlation_time_stays_bounded():
    over = QUIET_HEADING + [
        "attitude.magnetic_disturbance_deg=0",
        "attitude.heading_walk_deg_per_sqrt_min=2.0",
        "attitude.heading_walk_correlation_min=2.0",
    ]
    # stationary spread q sqrt(tau / 2) = 2 deg/sqrt(min) x 1 sqrt(min), after 1 h as after 20 min
    for t_end in (1200.0, 3600.0):
        ends = np.array([heading_error(over + [f"seed={k}"], np.array([0.0, t_end]))[-1] for k in range(120)])
        assert math.degrees(float(np.std(ends))) == pytest.approx(2.0, rel=0.2)


def test_disabled_heading_drift_is_the_white_noise_and_bias_model():
    t = np.arange(0.0, 120.0, 0.05)
    plain = heading_error(NO_DRIFT, t)
    sc = load_scenario("run3")
    assert math.degrees(float(np.mean(plain))) == pytest.approx(sc.attitude.heading_bias_deg, abs=0.1)
    assert math.degrees(float(np.std(plain))) == pytest.approx(sc.attitude.heading_sigma_deg, rel=0.1)
    # the drift sources only add their own error: the white noise stream is unchanged
    traj = Trajectory(sc)
    model = AttitudeModel(sc, traj)
    full = wrap(model.sample(t)[0][:, 2] - traj.pose(t)[1][:, 2])
    drift = AttitudeModel(sc, traj).heading_error(t, traj.pose(t)[0])
    np.testing.assert_allclose(wrap(full - plain - drift), 0.0, atol=1e-9)


def dvl_sample(overrides: list[str], t: np.ndarray):
    sc = load_scenario("run3", overrides)
    traj = Trajectory(sc)
    model = DvlModel(sc, traj, World(sc))
    smp = model.sample(t)
    st = traj.state(t)
    v_true = st.velocity_body + np.cross(st.omega_body, model.body_T_dvl.t)
    return smp, v_true, model


def test_dvl_scale_error_scales_the_speed():
    t = np.linspace(20.0, 150.0, 200)
    smp, v_true, _ = dvl_sample(QUIET_DVL + ["dvl.mount_yaw_error_deg=0", "dvl.scale_error_percent=1.0"], t)
    assert smp.valid.all()
    np.testing.assert_allclose(smp.velocity_body, 1.01 * v_true, atol=1e-12)
    off, v_true, _ = dvl_sample(QUIET_DVL + NO_DVL_ERRORS, t)
    np.testing.assert_allclose(off.velocity_body, v_true, atol=1e-12)


def test_dvl_mount_yaw_error_turns_the_reported_velocity_and_the_config_does_not_know_it():
    t = np.linspace(20.0, 150.0, 200)
    over = QUIET_DVL + ["dvl.scale_error_percent=0", "dvl.mount_yaw_error_deg=2.0"]
    smp, v_true, model = dvl_sample(over, t)
    turn = wrap(np.arctan2(smp.velocity_body[:, 1], smp.velocity_body[:, 0]) - np.arctan2(v_true[:, 1], v_true[:, 0]))
    np.testing.assert_allclose(np.degrees(turn), -2.0, atol=1e-9)  # the device is turned +2 deg: sees the motion -2 deg
    np.testing.assert_allclose(np.linalg.norm(smp.velocity_body, axis=1), np.linalg.norm(v_true, axis=1), atol=1e-12)
    np.testing.assert_allclose(smp.velocity_dvl @ model.body_T_dvl.R.T, smp.velocity_body, atol=1e-12)
    cfg = load_scenario("run3", over).oasis_config()
    assert cfg.frames.body_T_dvl.yaw_deg == load_scenario("run3").dvl.mount.yaw_deg


def test_dvl_errors_do_not_change_the_noise_and_are_reproducible():
    t = np.linspace(0.0, 200.0, 300)
    a, _, _ = dvl_sample([], t)
    b, _, _ = dvl_sample([], t)
    np.testing.assert_array_equal(a.velocity_body, b.velocity_body)
    off, v_true, _ = dvl_sample(NO_DVL_ERRORS, t)
    np.testing.assert_array_equal(a.valid, off.valid)
    sc = load_scenario("run3")
    assert sc.dvl.mount.yaw_deg == 0 and sc.dvl.mount.tilt_down_deg == 0  # so the nominal mount is the identity
    expected = (1 + sc.dvl.scale_error_percent / 100) * v_true @ rot_z(-math.radians(sc.dvl.mount_yaw_error_deg)).T
    ok = a.valid
    # the same unit-variance draws (the sigma grows with altitude, which the turned beams see a hair differently)
    np.testing.assert_allclose(
        ((a.velocity_body - expected) / a.sigma[:, None])[ok],
        ((off.velocity_body - v_true) / off.sigma[:, None])[ok],
        atol=1e-9,
    )


@pytest.mark.slow
def test_odometry_drift_measurement_sees_the_drift_sources():
    """onboard.harness.eval.navdrift over the first 80 s of run 3 (most of a lap): the EKF drifts more with the drift sources than without."""
    from onboard.harness.eval.navdrift import odometry_drift

    on = odometry_drift(load_scenario("run3", ["duration_s=80"]))
    off = odometry_drift(load_scenario("run3", ["duration_s=80", *NO_DRIFT, *NO_DVL_ERRORS]))
    assert on.odometry_count > 1000 and on.path_length_m > 15.0
    assert off.ape_m < 0.1 and off.end_error_m < 0.2
    assert on.end_error_m > 2 * off.end_error_m and on.ape_m > off.ape_m
    assert math.isfinite(on.end_nees) and on.end_sigma_m > 0


def test_oasis_config_gets_a_heading_error_magnitude_not_the_errors():
    sc = load_scenario("run3")
    a, d = sc.attitude, sc.dvl
    ekf = sc.oasis_config().ekf
    rss = math.sqrt(a.heading_bias_deg**2 + a.magnetic_disturbance_deg**2 + d.mount_yaw_error_deg**2)
    assert ekf.heading_bias_sigma_deg == pytest.approx(rss, abs=0.05)
    # without the drift sources the EKF keeps its default compass-error sigma; the DVL mount it is given is nominal
    plain = load_scenario("run3", ["attitude.heading_bias_deg=0", *NO_DRIFT, *NO_DVL_ERRORS]).oasis_config()
    from onboard.config import EkfConfig

    assert plain.ekf.heading_bias_sigma_deg == EkfConfig().heading_bias_sigma_deg
    assert plain.frames.body_T_dvl == sc.oasis_config().frames.body_T_dvl
