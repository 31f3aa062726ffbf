"""The monitor's model (stream statistics, decoded picture, events) and the pure dashboard renderer."""

from __future__ import annotations

import math
import re

import numpy as np
import pytest

from onboard.bus import types as m
from onboard.frames import quat_from_rpy
from onboard.monitor.dashboard import DashboardInput, render
from onboard.monitor.state import MonitorState, PoseView, StreamTable, cdr_stamp_ns
from onboard.runtime import HEALTH_DEGRADED, HEALTH_OK


def odometry(
    stamp_ns: int, ned=(1.0, 2.0, 3.0), rpy_deg=(5.0, -10.0, 120.0), sigma=(0.3, 0.4, 0.05), sigma_yaw_deg=2.0
):
    q = quat_from_rpy(*(math.radians(a) for a in rpy_deg))
    cov = np.zeros(36)
    cov[0], cov[7], cov[14] = (s * s for s in sigma)
    cov[35] = math.radians(sigma_yaw_deg) ** 2
    return m.Odometry(
        header=m.header(stamp_ns, "world"),
        child_frame_id="body",
        pose=m.PoseWithCovariance(
            pose=m.Pose(position=m.point(ned), orientation=m.quaternion(q)), covariance=m.f64(cov, 36)
        ),
        twist=m.TwistWithCovariance(
            twist=m.Twist(linear=m.vector3((0.3, 0.4, 0.0)), angular=m.vector3((0, 0, 0))),
            covariance=m.f64(np.zeros(36), 36),
        ),
    )


def health(name: str, state: int = HEALTH_OK, status: str = "running", failed: int = 0, last_error: str = "") -> object:
    return m.Health(
        header=m.header(0),
        component=name,
        state=state,
        status=status,
        input_names=[],
        input_rates_hz=m.f32([]),
        latency_ms=2.0,
        processed=1,
        dropped=0,
        failed=failed,
        last_error=last_error,
    )


def test_the_stamp_is_read_from_raw_cdr_without_decoding():
    payload = m.encode(odometry(1_700_000_000_123_456_789))
    assert cdr_stamp_ns(payload) == 1_700_000_000_123_456_789
    assert cdr_stamp_ns(b"\x00\x00\x00") is None
    assert cdr_stamp_ns(b"\x00\x00" + bytes(20)) is None  # big-endian encapsulation: not ours


def test_stream_rates_ages_bandwidth_and_delay():
    t = StreamTable()
    payload = m.encode(odometry(1_000_000_000))
    for k in range(50):  # 10 Hz for 5 s
        t.observe("nav/odometry", payload, now=100.0 + 0.1 * k, wall_ns=1_000_000_000 + 20_000_000)
    st = t.snapshot()["nav/odometry"]
    assert st.count == 50
    assert st.rate(104.9) == pytest.approx(10.0, rel=0.03)
    assert st.bandwidth(104.9) == pytest.approx(10 * len(payload), rel=0.03)
    assert st.delay_s == pytest.approx(0.02)
    assert st.rate(200.0) == 0.0
    t.observe("nav/odometry", payload, now=300.0, wall_ns=10**19)  # a replayed clock: no delay shown
    assert t.snapshot()["nav/odometry"].delay_s is None


def test_pose_view_from_odometry_hand_worked():
    p = PoseView.from_odometry(odometry(5))
    assert p.ned == (1.0, 2.0, 3.0)
    assert p.rpy_deg == pytest.approx((5.0, -10.0, 120.0), abs=1e-9)
    assert p.sigma_ned == pytest.approx((0.3, 0.4, 0.05))
    assert p.sigma_yaw_deg == pytest.approx(2.0)
    assert p.speed_mps == pytest.approx(0.5)


def test_events_on_transitions_only():
    s = MonitorState(stale_after_s=2.0)
    s.update("health/ekf", health("ekf"), 0.0)  # first sighting OK: silent
    s.update("health/ekf", health("ekf", HEALTH_DEGRADED, "DVL silent"), 1.0)
    s.update("health/ekf", health("ekf", HEALTH_DEGRADED, "DVL silent"), 2.0)  # no repeat
    s.update("health/ekf", health("ekf"), 3.0)
    s.update("health/supervisor", health("supervisor", failed=2), 3.0)  # baseline, not an event
    s.update("health/supervisor", health("supervisor", failed=3, last_error="mapper: exited with code 1"), 4.0)
    texts = [e.text for e in s.snapshot()["events"]]
    assert texts == ["ekf DEGRADED: DVL silent", "ekf OK again", "supervisor restarted mapper: exited with code 1"]
    streams = StreamTable()
    streams.observe("health/ekf", b"", 4.0)
    s.check(10.0, streams)
    texts = [e.text for e in s.snapshot()["events"]]
    assert "ekf: no health for 7 s" in texts and "no data from the vehicle" in texts


def test_map_association_and_output_summaries():
    s = MonitorState()
    lms = [
        m.Landmark(
            id=i,
            position=m.point((i, 0, 0)),
            covariance=m.f64(np.eye(3).reshape(-1), 9),
            semantic_group=i % 2,
            class_id=-1,
            observation_count=4,
            tentative=i == 3,
            embedding_kind="",
            embedding_rows=0,
            embedding=m.f32([]),
        )
        for i in range(4)
    ]
    s.update("map/landmarks", m.LandmarkMap(header=m.header(1), keyframe_count=17, landmarks=lms), 1.0)
    s.update(
        "perception/measurements",
        m.ObjectMeasurements(header=m.header(1), sonar_stamp_ns=1, unranged_count=1, measurements=[]),
        1.0,
    )
    for k, (sent, t) in enumerate(((10, 1.0), (15, 2.0))):
        s.update(
            "autopilot/output",
            m.NavOutputStatus(
                header=m.header(1),
                state="sending" if k == 0 else "holding",
                message_type="ODOMETRY",
                sent_count=sent,
                suppressed_count=0,
                reset_counter=0,
                last_sent_age_s=0.1,
                autopilot_version="4.5.1",
                last_reason="sigma 6.1 m > 5 m",
            ),
            t,
        )
    snap = s.snapshot()
    mv = snap["map"][0]
    assert (mv.confirmed, mv.tentative, mv.groups, mv.keyframes, mv.mean_observations) == (3, 1, 2, 17, 4.0)
    assert snap["association"].ranged_fraction == 0.0
    assert snap["output_rate_hz"] == pytest.approx(5.0)
    assert snap["events"][-1].text == "MAVLink output holding: sigma 6.1 m > 5 m"


def test_render_gives_exact_geometry_with_and_without_colour():
    s = MonitorState()
    s.update("nav/corrected", odometry(5), 99.5)
    s.update("health/ekf", health("ekf", HEALTH_DEGRADED, "DVL silent"), 99.8)
    streams = StreamTable()
    streams.observe("nav/corrected", m.encode(odometry(5)), 99.5)
    d = DashboardInput(
        vehicle="bluerov2",
        endpoint="tcp/1.2.3.4:7448",
        link_state="connected",
        link_losses=0,
        link_returns=0,
        state=s.snapshot(),
        streams=streams.snapshot(),
        now=100.0,
        started=90.0,
        last_rx=99.5,
    )
    plain = render(d, 100, 40, color=False)
    assert len(plain) == 40 and all(len(line) == 100 for line in plain)
    text = "\n".join(plain)
    assert "CORRECTED N     1.00  E     2.00  D    3.00 m   yaw  120.0" in text
    assert "1-sigma N  0.30  E  0.40  D  0.05 m" in text
    assert re.search(r"ekf\s+DEGRADED", text) and "ekf DEGRADED: DVL silent" in text
    assert "NO DATA" not in text
    coloured = render(d, 100, 40, color=True)
    assert [re.sub(r"\x1b\[[0-9;]*m", "", line) for line in coloured] == plain
    wide = render(d, 160, 40, color=False)
    assert any("COMPONENT" in line and "STREAM" in line for line in wide)  # side by side when wide
    d.now = 110.0
    assert "NO DATA FROM THE VEHICLE for 10 s" in "\n".join(render(d, 100, 40, color=False))
