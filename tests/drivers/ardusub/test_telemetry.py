"""Telemetry conversion: hand-worked unit cases, and the real ArduSub tlog through the link."""

from __future__ import annotations

import math

import numpy as np
import pytest

from drivers.ardusub import mav as mavmod
from drivers.ardusub import telemetry as tm
from drivers.ardusub.driver import TelemetryPublisher
from drivers.ardusub.link import ArduSubLink
from onboard.bus import types as msgs
from onboard.clock import ManualClock
from onboard.config import OasisConfig
from onboard.frames import rot_from_quat, rot_from_rpy

ml = mavmod.mavlink


def _mav() -> object:
    return ml.MAVLink(None, srcSystem=1, srcComponent=1)


def _decode(msg: object) -> object:
    """Round-trip a message through MAVLink 2 bytes so it looks exactly like a received one."""
    m = _mav()
    return m.parse_buffer(msg.pack(m))[0]


def test_scaled_imu_units_mg_and_mrad() -> None:
    msg = _decode(ml.MAVLink_scaled_imu2_message(12_345, 10, -20, -1000, 100, -200, 300, 0, 0, 0, 0))
    s = tm.imu_sample(msg)
    assert s is not None and s.t_autopilot_ns == 12_345_000_000
    assert s.accel_mps2 == pytest.approx((0.0980665, -0.196133, -9.80665))
    assert s.gyro_rps == pytest.approx((0.1, -0.2, 0.3))


def test_raw_imu_uses_configured_count_scale() -> None:
    msg = _decode(ml.MAVLink_raw_imu_message(5_000_000, 0, 0, -1000, 50, 0, 0, 0, 0, 0, 0, 0))
    ardupilot = tm.imu_sample(msg)  # ArduPilot: mG and mrad/s
    assert ardupilot.t_autopilot_ns == 5_000_000_000
    assert ardupilot.accel_mps2[2] == pytest.approx(-9.80665)
    assert ardupilot.gyro_rps[0] == pytest.approx(0.05)
    counts = tm.imu_sample(msg, raw_accel_scale=9.80665 / 2048, raw_gyro_scale=math.radians(1 / 16.4))
    assert counts.accel_mps2[2] == pytest.approx(-1000 * 9.80665 / 2048)


def test_highres_imu_is_already_si() -> None:
    msg = _decode(
        ml.MAVLink_highres_imu_message(
            7_000_000, 0.1, 0.2, -9.81, 0.01, 0.02, 0.03, 0, 0, 0, 1013.0, 0, 0, 20.0, 0x3F, 0
        )
    )
    s = tm.imu_sample(msg)
    assert s.accel_mps2 == pytest.approx((0.1, 0.2, -9.81), rel=1e-6)
    assert s.gyro_rps == pytest.approx((0.01, 0.02, 0.03), rel=1e-6)


def test_all_zero_second_imu_and_absurd_values_are_rejected() -> None:
    assert tm.imu_sample(_decode(ml.MAVLink_scaled_imu2_message(1000, 0, 0, 0, 0, 0, 0, -289, 162, 223, 0))) is None
    assert tm.imu_sample(_decode(ml.MAVLink_scaled_imu2_message(1000, 0, 0, -32000, 0, 0, 0, 0, 0, 0, 0))) is not None
    assert (
        tm.imu_sample(_decode(ml.MAVLink_highres_imu_message(1, math.nan, 0, -9.8, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0)))
        is None
    )
    assert (
        tm.imu_sample(_decode(ml.MAVLink_highres_imu_message(1, 0, 0, -1e4, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0)))
        is None
    )


def test_attitude_quaternion_is_zyx_body_in_ned() -> None:
    roll, pitch, yaw = 0.1, -0.2, 2.5
    s = tm.attitude_sample(_decode(ml.MAVLink_attitude_message(42, roll, pitch, yaw, 0, 0, 0)))
    out = tm.attitude_message(s, 99)
    q = out.quaternion
    R = rot_from_quat(np.array([q.w, q.x, q.y, q.z]))
    np.testing.assert_allclose(R, rot_from_rpy(roll, pitch, yaw), atol=1e-6)
    assert msgs.stamp_ns(out) == 99


def test_pressure_hpa_to_pa_and_depth() -> None:
    s = tm.pressure_sample(_decode(ml.MAVLink_scaled_pressure2_message(10, 1113.25, 0.0, 1234, 0)))
    assert s.pressure_pa == pytest.approx(111_325.0)
    assert s.temperature_c == pytest.approx(12.34)
    # 10 000 Pa over the atmosphere in fresh water: 10000 / (997 * 9.80665) = 1.0228 m
    assert tm.depth_m(s.pressure_pa, 997.0, 101_325.0) == pytest.approx(1.02278, abs=1e-4)
    assert tm.pressure_sample(_decode(ml.MAVLink_scaled_pressure2_message(10, 0.0, 0.0, 0, 0))) is None


def test_imu_message_fields_follow_the_registry() -> None:
    s = tm.ImuSample("RAW_IMU", 1, (0.1, 0.2, 0.3), (1.0, 2.0, -9.8))
    m = tm.imu_message(s, 123)
    assert m.header.frame_id == "body" and m.orientation_covariance[0] == -1.0
    raw = msgs.encode(m)
    back = msgs.decode(raw, "sensor_msgs/msg/Imu")
    assert back.linear_acceleration.z == pytest.approx(-9.8)


@pytest.fixture(scope="module")
def tlog_streams(shared_data):
    """The real BlueROV2 tlog through ArduSubLink.ingest + TelemetryPublisher (the driver's code)."""
    path = shared_data / "ardusub_tlog" / "small.tlog"
    if not path.is_file():
        pytest.skip(f"{path} missing")
    cfg = OasisConfig()
    clock = ManualClock()
    conn = mavmod.mavutil.mavlink_connection(str(path), dialect=mavmod.DIALECT)
    link = ArduSubLink(cfg.autopilot, clock, connection=conn)
    out: dict[str, list] = {}
    tp = TelemetryPublisher(cfg, link, lambda n, m: out.setdefault(n, []).append((m, clock.now_ns()))).attach()
    while True:
        msg = conn.recv_msg()
        if msg is None:
            break
        t = int(round(msg._timestamp * 1e9))  # the tlog's receive time is this replay's run clock
        clock.set(t)
        link.ingest(msg, t)
    conn.close()
    return link, tp, out


def _stamps(items: list) -> np.ndarray:
    return np.array([msgs.stamp_ns(m) for m, _ in items], dtype=np.int64)


def test_tlog_yields_the_three_streams_at_plausible_rates(tlog_streams) -> None:
    link, tp, out = tlog_streams
    assert set(out) == {"autopilot/imu", "autopilot/attitude", "autopilot/pressure"}
    rates = {}
    for name, items in out.items():
        st = _stamps(items)
        assert np.all(np.diff(st) > 0), f"{name} stamps not increasing"
        rates[name] = (len(st) - 1) / ((st[-1] - st[0]) * 1e-9)
    # QGroundControl asked for EXTRA1 at 20 Hz and RAW_SENSORS at 2 Hz in this log
    assert rates["autopilot/attitude"] == pytest.approx(20.0, rel=0.05)
    assert rates["autopilot/imu"] == pytest.approx(2.0, rel=0.1)
    assert 2.0 <= rates["autopilot/pressure"] <= 3.0
    assert tp.imu_source == "RAW_IMU"  # SCALED_IMU2 is all zeros: no second IMU on this vehicle
    assert tp.absent["SCALED_IMU2"] == 528 and tp.rejected["SCALED_IMU2"] == 0  # absent, not a failure
    assert link.counters.bad_data == 4


def test_tlog_accelerometer_reads_gravity_at_rest(tlog_streams) -> None:
    _, _, out = tlog_streams
    acc = np.array(
        [[m.linear_acceleration.x, m.linear_acceleration.y, m.linear_acceleration.z] for m, _ in out["autopilot/imu"]]
    )
    gyro = np.array(
        [[m.angular_velocity.x, m.angular_velocity.y, m.angular_velocity.z] for m, _ in out["autopilot/imu"]]
    )
    norm = np.linalg.norm(acc, axis=1)
    assert np.median(norm) == pytest.approx(9.81, abs=0.1)
    assert np.median(acc[:, 2]) < -9.5  # FRD: specific force points up = -z
    assert np.all(np.abs(np.median(gyro, axis=0)) < 0.05)  # rad/s, not mrad/s


def test_tlog_pressure_is_near_surface_in_pascal(tlog_streams) -> None:
    _, _, out = tlog_streams
    p = np.array([m.fluid_pressure for m, _ in out["autopilot/pressure"]])
    assert 101_500 <= p.min() and p.max() <= 101_900  # 1015-1018 hPa per SOURCE.txt
    depth = tm.depth_m(float(np.median(p)), 997.0, 101_325.0)
    assert -0.1 < depth < 0.1


def test_tlog_attitude_is_unit_quaternion_matching_roll_pitch(tlog_streams) -> None:
    _, _, out = tlog_streams
    for m, _ in out["autopilot/attitude"][::100]:
        q = np.array([m.quaternion.w, m.quaternion.x, m.quaternion.y, m.quaternion.z])
        assert np.linalg.norm(q) == pytest.approx(1.0, abs=1e-9)
        R = rot_from_quat(q)
        assert abs(math.asin(-R[2, 0])) < math.radians(20)  # a BlueROV2 near the surface: small pitch


def test_tlog_stamps_are_measurement_times_before_arrival(tlog_streams) -> None:
    link, tp, out = tlog_streams
    state = link.timesync.state()
    assert state.source == "receipt" and state.resets == 0  # no TIMESYNC answers in this log
    total = 0
    for name, items in out.items():
        lat = np.array([recv - msgs.stamp_ns(m) for m, recv in items]) * 1e-9
        total += len(lat)
        # the log opens with a burst of backlog logged with one receive time: the few stamps kept
        # strictly increasing there may pass the arrival by microseconds, never more
        assert lat.min() > -100e-6, f"{name}: stamp {lat.min() * 1e3:.3f} ms after arrival"
        assert np.median(lat) < 0.05, f"{name}: median latency {np.median(lat):.3f} s"
    assert tp.unsynced == 0
    assert tp.stamps.corrected < 0.01 * total


def test_tlog_identifies_arduSub_4_1_without_odometry(tlog_streams) -> None:
    link, _, _ = tlog_streams
    assert str(link.firmware) == "4.1.1-beta"
    assert link.has_odometry is False
    assert "MAVLINK2" in link.capability_names()
    assert link.autopilot is not None and link.autopilot.mav_type == ml.MAV_TYPE_SUBMARINE
