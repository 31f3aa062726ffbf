"""MAVLink position output: real MAVLink 2 bytes over UDP on 127.0.0.1, decoded by a pymavlink peer."""

from __future__ import annotations

import dataclasses
import math
import os
import socket

import gtsam
import numpy as np
import pytest

os.environ["MAVLINK20"] = "1"
from pymavlink import mavutil  # noqa: E402

from onboard.autopilot.output import (
    UT_DIAG,
    AutopilotOutput,
    ardupilot_entry,
    ardupilot_sigma,  # noqa: E402
    pose_covariance_for_ardupilot,
    upper_triangle,
)
from onboard.bus import types as msgs  # noqa: E402
from onboard.clock import ManualClock  # noqa: E402
from onboard.config import OasisConfig  # noqa: E402
from onboard.mapping.odometry import odometry_msg  # noqa: E402
from tests.onboard.autopilot.udp_link import UdpLink  # noqa: E402

NS = 1_000_000_000
T0 = 1_700_000_000 * NS  # an epoch-based run clock, as WallClock gives


def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture
def link():
    """(receiver: the autopilot side, udpin) and (our ArduSubLink, udpout, sysid 1 compid 197)."""
    port = _free_port()
    rx = mavutil.mavlink_connection(
        f"udpin:127.0.0.1:{port}", source_system=1, source_component=1, dialect="ardupilotmega"
    )
    tx = UdpLink(f"udpout:127.0.0.1:{port}", 1, 197)
    try:
        yield rx, tx
    finally:
        tx.close()
        rx.close()


def _drain(rx, timeout: float = 0.5) -> list:
    out = []
    while True:
        m = rx.recv_match(blocking=True, timeout=timeout)
        if m is None:
            return out
        if m.get_type() != "BAD_DATA":
            out.append(m)
        timeout = 0.1


def _config(**output) -> OasisConfig:
    cfg = OasisConfig()
    cfg.output = dataclasses.replace(cfg.output, **output)
    return cfg


def _corrected(
    t_ns: int, xyz=(10.0, -4.0, 3.0), yaw=0.5, sigma_xy=(0.3, 0.2), sigma_yaw=0.05, v=(0.0, 0.0, 0.0), rate=(0, 0, 0)
):
    pose = gtsam.Pose3(gtsam.Rot3.Ypr(yaw, 0.02, -0.01), np.array(xyz, dtype=float))
    R = pose.rotation().matrix()
    cov_ros = np.diag([sigma_xy[0] ** 2, sigma_xy[1] ** 2, 0.01, 1e-4, 1e-4, sigma_yaw**2])
    from onboard.mapping.odometry import gtsam_cov_from_ros

    msg = odometry_msg(
        t_ns,
        pose,
        gtsam_cov_from_ros(R, cov_ros),
        linear=np.array(v, float),
        angular=np.array(rate, float),
        twist_cov=np.eye(6) * 1e-4,
    )
    return msg


def test_ardupilot_cube_root_rule_recovers_sigma():
    for sigma in (0.05, 0.5, 2.0):
        c = ardupilot_entry(sigma)
        assert ardupilot_sigma(c, c, c) == pytest.approx(sigma)
    assert ardupilot_entry(0.5) == pytest.approx(0.204, abs=1e-3)  # docs/protocols.md 3.1
    cov = pose_covariance_for_ardupilot(0.5, 0.1)
    assert [i for i, v in enumerate(cov) if v] == list(UT_DIAG)
    M = np.arange(36).reshape(6, 6)
    ut = upper_triangle(M)
    assert len(ut) == 21 and [ut[i] for i in UT_DIAG] == [0, 7, 14, 21, 28, 35]


def test_vision_position_estimate_fields_frames_and_covariance(link):
    rx, tx = link
    clock = ManualClock(T0)
    out = AutopilotOutput(_config(message="vision_position_estimate", set_origin=False), tx, clock)
    stamp = T0 - 50_000_000
    out.handle("nav/corrected", _corrected(stamp))
    got = [m for m in _drain(rx) if m.get_type() == "VISION_POSITION_ESTIMATE"]
    assert len(got) == 1
    m = got[0]
    assert m.get_msgbuf()[0] == 0xFD  # MAVLink 2 framing (extension fields kept)
    assert (m.get_srcSystem(), m.get_srcComponent()) == (1, 197)
    assert m.usec == stamp // 1000  # measurement time, not send time
    assert (m.x, m.y, m.z) == pytest.approx((10.0, -4.0, 3.0), abs=1e-5)
    assert (m.roll, m.pitch, m.yaw) == pytest.approx((-0.01, 0.02, 0.5), abs=1e-5)
    c = list(m.covariance)
    assert len(c) == 21
    assert ardupilot_sigma(c[0], c[6], c[11]) == pytest.approx(0.3, rel=1e-4)  # the larger horizontal sigma
    assert ardupilot_sigma(c[15], c[18], c[20]) == pytest.approx(0.05, rel=1e-3)
    assert all(v == 0 for i, v in enumerate(c) if i not in UT_DIAG)
    assert m.reset_counter == 0
    assert out.sent_count == 1 and out.state == "sending"


def _status(stamp_ns: int, reset_count: int, reset_stamp_ns: int):
    return msgs.NavCorrectionStatus(
        header=msgs.header(stamp_ns),
        state="correcting",
        reset_count=reset_count,
        reset_stamp=msgs.time_from_ns(reset_stamp_ns),
        gate_enter_count=1,
        gate_leave_count=0,
        gate_statistic=1.0,
        gap_m=0.0,
        gap_yaw=0.0,
        applied_translation=msgs.vector3((0, 0, 0)),
        applied_yaw=0.0,
    )


def test_rate_limit_and_reset_counter_only_on_declared_resets(link):
    """A step in nav/corrected is not a reset by itself (the correction declares them); a declared reset bumps
    reset_counter on the first fix stamped at or after it, whether its status arrives before or after that fix."""
    rx, tx = link
    clock = ManualClock(T0)
    out = AutopilotOutput(_config(message="vision_position_estimate", set_origin=False, rate_hz=5.0), tx, clock)
    v = 0.5
    out.handle("nav/correction_status", _status(T0, 4, T0 - NS))  # a resumed count: a baseline, not a reset
    for i in range(20):  # 2 s at 10 Hz, moving north at 0.5 m/s (yaw 0)
        t = T0 + i * 100_000_000
        clock.set(t)
        out.handle("nav/corrected", _corrected(t, xyz=(v * i * 0.1, 0.0, 3.0), yaw=0.0, v=(v, 0, 0)))
    clock.set(T0 + 2 * NS)
    out.handle(
        "nav/corrected", _corrected(T0 + 2 * NS, xyz=(v * 2.0 + 1.0, 0.0, 3.0), yaw=0.0, v=(v, 0, 0))
    )  # a 1 m step
    clock.set(T0 + 2_200_000_000)
    out.handle("nav/correction_status", _status(T0 + 2_200_000_000, 5, T0 + 2_200_000_000))  # declared first
    out.handle("nav/corrected", _corrected(T0 + 2_200_000_000, xyz=(v * 2.2 + 1.0, 0.0, 3.0), yaw=0.0, v=(v, 0, 0)))
    clock.set(T0 + 2_400_000_000)
    out.handle("nav/corrected", _corrected(T0 + 2_400_000_000, xyz=(v * 2.4 + 3.0, 0.0, 3.0), yaw=0.0, v=(v, 0, 0)))
    out.handle("nav/correction_status", _status(T0 + 2_400_000_000, 6, T0 + 2_400_000_000))  # declared late
    clock.set(T0 + 2_600_000_000)
    out.handle("nav/corrected", _corrected(T0 + 2_600_000_000, xyz=(v * 2.6 + 3.0, 0.0, 3.0), yaw=0.0, v=(v, 0, 0)))
    got = [m for m in _drain(rx) if m.get_type() == "VISION_POSITION_ESTIMATE"]
    assert len(got) == 14  # 5 Hz of a 10 Hz input, plus the four after
    assert [m.reset_counter for m in got] == [0] * 11 + [1, 1, 2]
    assert all(b.usec > a.usec for a, b in zip(got, got[1:]))


def test_odometry_message_when_the_firmware_has_it(link):
    rx, tx = link
    tx.has_odometry = True  # what ArduSubLink reports for ArduSub >= 4.5
    clock = ManualClock(T0)
    out = AutopilotOutput(_config(message="auto", set_origin=False), tx, clock)
    out.handle("nav/corrected", _corrected(T0, v=(0.4, 0.1, 0.0), rate=(0.0, 0.0, 0.05)))
    m = [m for m in _drain(rx) if m.get_type() == "ODOMETRY"][0]
    assert (m.frame_id, m.child_frame_id) == (mavutil.mavlink.MAV_FRAME_LOCAL_FRD, mavutil.mavlink.MAV_FRAME_BODY_FRD)
    q = gtsam.Rot3.Ypr(0.5, 0.02, -0.01).toQuaternion()
    assert list(m.q) == pytest.approx([q.w(), q.x(), q.y(), q.z()], abs=1e-6)  # w, x, y, z
    assert (m.vx, m.vy, m.vz, m.yawspeed) == pytest.approx((0.4, 0.1, 0.0, 0.05), abs=1e-6)
    assert ardupilot_sigma(m.pose_covariance[0], m.pose_covariance[6], m.pose_covariance[11]) == pytest.approx(
        0.3, rel=1e-4
    )
    assert m.velocity_covariance[0] == pytest.approx(1e-4)
    assert 1 <= m.quality <= 100 and m.estimator_type == mavutil.mavlink.MAV_ESTIMATOR_TYPE_VIO
    assert out.message_type == "ODOMETRY"
    tx.has_odometry = None  # unknown firmware -> the message every ArduSub takes
    out.handle("nav/corrected", _corrected(T0 + NS))
    assert [m.get_type() for m in _drain(rx) if m.get_type() in ("ODOMETRY", "VISION_POSITION_ESTIMATE")] == [
        "VISION_POSITION_ESTIMATE"
    ]


def test_nan_is_never_sent_and_warns(link):
    rx, tx = link
    clock = ManualClock(T0)
    out = AutopilotOutput(_config(set_origin=False), tx, clock)
    out.handle("nav/corrected", _corrected(T0))
    bad = _corrected(T0 + 300_000_000)
    bad.pose.pose.position.y = float("nan")
    clock.set(T0 + 300_000_000)
    out.handle("nav/corrected", bad)
    huge = _corrected(T0 + 600_000_000, xyz=(1e39, 0, 0))  # finite in float64, inf in float32
    clock.set(T0 + 600_000_000)
    out.handle("nav/corrected", huge)
    got = _drain(rx)
    vpe = [m for m in got if m.get_type() == "VISION_POSITION_ESTIMATE"]
    assert len(vpe) == 1 and all(math.isfinite(v) for v in (vpe[0].x, vpe[0].y, vpe[0].z))
    texts = [m.text for m in got if m.get_type() == "STATUSTEXT"]
    assert any("hold" in t and "non-finite" in t for t in texts)
    assert out.suppressed_count == 2


def test_stale_and_uncertain_fixes_are_held_with_statustext_and_recovery(link):
    rx, tx = link
    cfg = _config(set_origin=False, max_age_s=0.5, max_sigma_m=2.0)
    clock = ManualClock(T0)
    out = AutopilotOutput(cfg, tx, clock)
    out.handle("nav/corrected", _corrected(T0))
    clock.set(T0 + 2 * NS)
    out.handle("nav/corrected", _corrected(T0 + NS))  # 1 s old on arrival
    out.tick(T0 + 2 * NS)
    status = out.status_msg(T0 + 2 * NS)
    assert status.state == "holding" and "stale" in status.last_reason
    clock.set(T0 + 3 * NS)
    out.handle("nav/corrected", _corrected(T0 + 3 * NS, sigma_xy=(2.5, 0.1)))  # fresh but too uncertain
    clock.set(T0 + 4 * NS)
    out.handle("nav/corrected", _corrected(T0 + 4 * NS))  # healthy again
    got = _drain(rx)
    vpe = [m for m in got if m.get_type() == "VISION_POSITION_ESTIMATE"]
    assert [m.usec for m in vpe] == [T0 // 1000, (T0 + 4 * NS) // 1000]
    assert vpe[1].reset_counter == 0  # a resumed fix is no reset: only the correction declares them (EKF3
    # resets its position itself when external navigation returns after a timeout)
    texts = [(m.severity, m.text) for m in got if m.get_type() == "STATUSTEXT"]
    assert texts[0][0] == mavutil.mavlink.MAV_SEVERITY_WARNING and "stale" in texts[0][1]
    assert texts[-1][0] == mavutil.mavlink.MAV_SEVERITY_NOTICE and "resumed" in texts[-1][1]
    assert out.suppressed_count == 2 and out.state == "sending"


def test_silence_is_detected_by_tick(link):
    rx, tx = link
    clock = ManualClock(T0)
    out = AutopilotOutput(_config(set_origin=False, max_age_s=0.5), tx, clock)
    out.handle("nav/corrected", _corrected(T0))
    clock.set(T0 + NS)
    statuses = out.tick(T0 + NS)
    assert [s for name, s in statuses if name == "autopilot/output"][0].state == "holding"
    texts = [m.text for m in _drain(rx) if m.get_type() == "STATUSTEXT"]
    assert len(texts) == 1 and "stale" in texts[0]


def test_status_heartbeat_and_origin(link):
    rx, tx = link
    cfg = _config(set_origin=True, origin_lat_deg=47.3977419, origin_lon_deg=8.5455938, origin_alt_m=488.0)
    out = AutopilotOutput(cfg, tx, ManualClock(T0))
    outputs = []
    for i in range(25):
        outputs += out.tick(T0 + i * 100_000_000)
    st = [m for name, m in outputs if name == "autopilot/output"]
    assert len(st) == 3  # 1 Hz over 2.4 s
    st = msgs.decode(msgs.encode(st[0]), "oasis_msgs/msg/NavOutputStatus")
    assert st.state == "holding" and st.sent_count == 0
    got = _drain(rx)
    origin = [m for m in got if m.get_type() == "SET_GPS_GLOBAL_ORIGIN"]
    assert len(origin) == 1
    assert (origin[0].latitude, origin[0].longitude, origin[0].altitude) == (473977419, 85455938, 488000)
    asks = [m for m in got if m.get_type() == "COMMAND_LONG" and m.command == mavutil.mavlink.MAV_CMD_REQUEST_MESSAGE]
    assert asks and asks[0].param1 == mavutil.mavlink.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN  # asked before it was set
    assert not [m for m in got if m.get_type() == "HEARTBEAT"]  # the heartbeat is the link's (tests/drivers/ardusub)


def test_vision_position_delta_from_dvl(link):
    rx, tx = link
    cfg = _config(set_origin=False, send_velocity_delta=True)
    out = AutopilotOutput(cfg, tx, ManualClock(T0))
    out.handle("nav/corrected", _corrected(T0, rate=(0.0, 0.0, 0.1)))

    def dvl(t, v, sigma, frame="body", valid=True):
        return msgs.DvlVelocity(
            header=msgs.header(t, frame),
            velocity=msgs.vector3(v),
            covariance=msgs.f64(np.eye(3) * sigma**2, 9),
            valid=valid,
            figure_of_merit_mps=0.01,
            altitude_m=3.0,
            source="sim",
        )

    out.handle("dvl/velocity", dvl(T0, (0.5, 0.1, 0.0), 0.1))  # first: no interval yet
    out.handle("dvl/velocity", dvl(T0 + 200_000_000, (0.5, 0.1, 0.0), 0.1))
    out.handle("dvl/velocity", dvl(T0 + 400_000_000, (0.5, 0.1, 0.0), 0.5))
    out.handle("dvl/velocity", dvl(T0 + 600_000_000, (float("nan"), 0, 0), 0.1))
    out.handle("dvl/velocity", dvl(T0 + 800_000_000, (0.5, 0, 0), 0.1, valid=False))
    got = [m for m in _drain(rx) if m.get_type() == "VISION_POSITION_DELTA"]
    assert len(got) == 2
    a, b = got
    assert a.time_delta_usec == 200_000 and a.time_usec == (T0 + 200_000_000) // 1000
    assert list(a.position_delta) == pytest.approx([0.1, 0.02, 0.0], abs=1e-6)
    assert list(a.angle_delta) == pytest.approx([0.0, 0.0, 0.02], abs=1e-6)
    assert a.confidence == pytest.approx(100.0)  # sigma = EK3_VIS_VERR_MIN
    assert b.confidence == pytest.approx(50.0)  # sigma half way to VERR_MAX


def test_through_the_ardusub_link(link):
    """The shared ArduSubLink as the sender: connected state, autopilot-clock usec, origin asked before set."""
    link_mod = pytest.importorskip("drivers.ardusub.link")
    rx, tx = link
    clock = ManualClock(T0)
    cfg = _config(set_origin=True)
    ap = link_mod.ArduSubLink(cfg.autopilot, clock, connection=tx.conn)
    out = AutopilotOutput(cfg, ap, clock)
    out.handle("nav/corrected", _corrected(T0))
    assert out.state == "disconnected"  # no autopilot heartbeat yet
    boot = rx.mav  # the autopilot's encoder
    hb = boot.heartbeat_encode(mavutil.mavlink.MAV_TYPE_SUBMARINE, mavutil.mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA, 0, 0, 4)
    hb.pack(boot)
    ap.ingest(hb, T0)
    st = boot.system_time_encode(0, 600_000)  # autopilot boot clock: 600 s
    st.pack(boot)
    ap.ingest(st, T0 + 5_000_000)
    assert ap.connected and ap.timesync.offset_ns is not None
    assert ap.output_blocker(True) == "waiting for the autopilot firmware version"  # auto: ODOMETRY or VPE?
    ver = boot.autopilot_version_encode(0, (4 << 24) | (1 << 16) | 255, 0, 0, 0, [0] * 8, [0] * 8, [0] * 8, 0, 0, 0)
    ver.pack(boot)
    ap.ingest(ver, T0 + 6_000_000)  # ArduSub 4.1: VISION_POSITION_ESTIMATE
    out.tick(T0 + 10_000_000)  # asks for the origin
    clock.set(T0 + 100_000_000)
    out.handle("nav/corrected", _corrected(T0 + 100_000_000))
    got = _drain(rx)
    vpe = [m for m in got if m.get_type() == "VISION_POSITION_ESTIMATE"]
    assert len(vpe) == 1
    expected_us = (T0 + 100_000_000 - ap.timesync.offset_ns) // 1000
    assert vpe[0].usec == expected_us and abs(vpe[0].usec - 600_100_000) < 10_000  # on the autopilot's clock
    asks = [m for m in got if m.get_type() == "COMMAND_LONG" and m.command == mavutil.mavlink.MAV_CMD_REQUEST_MESSAGE]
    assert asks and asks[0].param1 == mavutil.mavlink.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN
    assert not [m for m in got if m.get_type() == "SET_GPS_GLOBAL_ORIGIN"]
    # no GPS_GLOBAL_ORIGIN came back within the wait: the origin is set
    out.tick(T0 + 3 * NS)
    assert [m.get_type() for m in _drain(rx) if m.get_type() == "SET_GPS_GLOBAL_ORIGIN"] == ["SET_GPS_GLOBAL_ORIGIN"]
    # ... and not again once the vehicle reports one
    origin = boot.gps_global_origin_encode(0, 0, 0)
    origin.pack(boot)
    ap.ingest(origin, T0 + 3_100_000_000)
    out.tick(T0 + 6 * NS)
    assert not [m for m in _drain(rx) if m.get_type() == "SET_GPS_GLOBAL_ORIGIN"]
