"""The unit ``ros2`` (onboard/service/ros2_bridge.py) on real Zenoh sessions: a plain Zenoh session
playing an rmw_zenoh node finds the node and publisher liveliness tokens, receives the streams on
the rmw_zenoh keys with 33-byte attachments and REP-105 frame ids, the map->odom correction on /tf,
and the latched map by query when it joins late."""

from __future__ import annotations

import math
import threading
import time

import numpy as np
import zenoh

from onboard.bus import Bus, ros2
from onboard.bus import types as m
from onboard.bus.session import free_tcp_port, open_session
from onboard.config import OasisConfig, ZenohConfig
from onboard.frames import quat_from_rpy
from onboard.service.registry import plan
from onboard.service.ros2_bridge import Ros2Bridge

VEHICLE = "bluerov2"


def _odom(stamp: int, ned, yaw: float, frame: str = "world"):
    return m.Odometry(
        header=m.header(stamp, frame),
        child_frame_id="body",
        pose=m.PoseWithCovariance(
            pose=m.Pose(position=m.point(ned), orientation=m.quaternion(quat_from_rpy(0, 0, yaw))),
            covariance=m.f64(np.eye(6).reshape(-1) * 0.01, 36),
        ),
        twist=m.TwistWithCovariance(
            twist=m.Twist(linear=m.vector3((0, 0, 0)), angular=m.vector3((0, 0, 0))), covariance=m.f64(np.zeros(36), 36)
        ),
    )


def _zc(port: int, mode: str) -> ZenohConfig:
    return ZenohConfig(
        mode=mode,
        listen=[f"tcp/127.0.0.1:{port}"] if mode == "router" else [],
        connect=[] if mode == "router" else [f"tcp/127.0.0.1:{port}"],
        multicast_scouting=False,
        gossip_scouting=False,
        shared_memory=False,
    )


def _wait(predicate, timeout: float = 30.0) -> bool:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if predicate():
            return True
        time.sleep(0.05)
    return False


def test_plan_starts_the_bridge_only_when_enabled():
    cfg = OasisConfig()
    assert "ros2" not in [u.name for u in plan(cfg).units]
    cfg.ros2.enabled = True
    assert "ros2" in [u.name for u in plan(cfg).units] and "ros2" not in plan(cfg).missing()


def test_ros2_node_sees_oasis_streams_tokens_and_the_correction():
    port = free_tcp_port()
    cfg = OasisConfig()
    cfg.vehicle.id = VEHICLE
    vehicle = Bus.open(cfg, zenoh_cfg=_zc(port, "router"))
    bridge_bus = Bus.open(cfg, zenoh_cfg=_zc(port, "client"))
    bridge = Ros2Bridge(cfg, bridge_bus.session, VEHICLE)
    ros = open_session(_zc(port, "client"))
    got: dict[str, list] = {}
    lock = threading.Lock()

    def on(sample: zenoh.Sample) -> None:
        with lock:
            got.setdefault(str(sample.key_expr), []).append((sample.payload.to_bytes(), sample.attachment.to_bytes()))

    sub = ros.declare_subscriber("0/bluerov2/**", on)
    try:
        odom_key = ros2.topic_key(0, "/bluerov2/nav/odometry", "nav_msgs/msg/Odometry")
        corr_key = ros2.topic_key(0, "/bluerov2/nav/corrected", "nav_msgs/msg/Odometry")
        tf_key = ros2.topic_key(0, "/bluerov2/tf", "tf2_msgs/msg/TFMessage")
        map_key = ros2.topic_key(0, "/bluerov2/map/landmarks", "oasis_msgs/msg/LandmarkMap")
        po, pc = vehicle.publisher("nav/odometry"), vehicle.publisher("nav/corrected")
        pm = vehicle.publisher("map/landmarks")
        t0 = time.time_ns()

        def burst(k: int) -> None:
            stamp = t0 + k * 100_000_000
            po.put(_odom(stamp, (10.0 + k, 5.0, 3.0), 0.3))
            # corrected = the odometry with a correction of +1 m north, -2 m east, +0.1 rad yaw about the world origin
            c, s = math.cos(0.1), math.sin(0.1)
            n, e = 10.0 + k, 5.0
            pc.put(_odom(stamp, (c * n - s * e + 1.0, s * n + c * e - 2.0, 3.0), 0.4))

        lm = m.Landmark(
            id=1,
            position=m.point((1.0, 2.0, 9.0)),
            covariance=m.f64(np.eye(3).reshape(-1), 9),
            semantic_group=0,
            class_id=-1,
            observation_count=3,
            tentative=False,
            embedding_kind="",
            embedding_rows=0,
            embedding=m.f32([]),
        )
        k = 0
        ok = False
        while k < 200 and not ok:
            burst(k)
            if k % 10 == 0:
                pm.put(m.LandmarkMap(header=m.header(t0, "world"), keyframe_count=3, landmarks=[lm]))
            k += 1
            time.sleep(0.12)
            with lock:
                ok = all(len(got.get(key, [])) >= 2 for key in (odom_key, corr_key, tf_key, map_key))
        assert ok, f"keys seen: {sorted(got)}"
        with lock:
            samples = {key: list(v) for key, v in got.items()}
        # attachments: 33 bytes, sequence counting up per publisher, the publisher's GID
        seqs = [ros2.parse_attachment(att)[0] for _, att in samples[odom_key]]
        assert seqs == sorted(seqs) and seqs[0] >= 1 and len(set(seqs)) == len(seqs)
        gids = {ros2.parse_attachment(att)[2] for _, att in samples[odom_key]}
        assert len(gids) == 1
        # frame ids renamed (REP-105 style), payload otherwise the same message
        odom = m.decode(samples[odom_key][-1][0], "nav_msgs/msg/Odometry")
        corr = m.decode(samples[corr_key][-1][0], "nav_msgs/msg/Odometry")
        assert (odom.header.frame_id, odom.child_frame_id) == ("odom_ned", "base_link_frd")
        assert (corr.header.frame_id, corr.child_frame_id) == ("map_ned", "base_link_frd")
        assert odom.pose.pose.position.y == 5.0
        # /tf: map->odom is the correction, odom->body the odometry
        tf = m.decode(samples[tf_key][-1][0], "tf2_msgs/msg/TFMessage")
        pairs = {(t.header.frame_id, t.child_frame_id): t.transform for t in tf.transforms}
        mo = pairs[("map_ned", "odom_ned")]
        assert math.isclose(mo.translation.x, 1.0, abs_tol=1e-9) and math.isclose(mo.translation.y, -2.0, abs_tol=1e-9)
        assert math.isclose(2 * math.atan2(mo.rotation.z, mo.rotation.w), 0.1, abs_tol=1e-9)
        assert ("odom_ned", "base_link_frd") in pairs
        # liveliness: the node and one MP token per topic, with the GID of the samples
        tokens = [str(r.ok.key_expr) for r in ros.liveliness().get("@ros2_lv/0/**", timeout=5.0) if r.ok is not None]
        zid = str(bridge_bus.session.zid())
        assert f"@ros2_lv/0/{zid}/0/0/NN/%/%bluerov2/oasis" in tokens
        mp = [t for t in tokens if "/MP/" in t and "%bluerov2%nav%odometry/" in t]
        assert len(mp) == 1 and ros2.gid_of(mp[0]) in gids
        assert mp[0].endswith(
            "/nav_msgs::msg::dds_::Odometry_/" + ros2.type_hash("nav_msgs/msg/Odometry") + "/::,10:,:,:,,"
        )
        assert any("%bluerov2%map%landmarks" in t and t.endswith("/:1:,1:,:,:,,") for t in tokens)
        # transient_local: a late joiner's query gets the newest map
        replies = [r.ok for r in ros.get(map_key, timeout=5.0) if r.ok is not None]
        assert replies and m.decode(replies[0].payload.to_bytes(), "oasis_msgs/msg/LandmarkMap").landmarks[0].id == 1
        assert len(replies[0].attachment.to_bytes()) == 33
        assert bridge.failed == 0
    finally:
        sub.undeclare()
        bridge.close()
        ros.close()
        bridge_bus.close()
        vehicle.close()


def test_the_header_is_read_from_cdr_without_decoding():
    from onboard.service.ros2_bridge import header_of

    raw = m.encode(
        m.FluidPressure(header=m.header(1_700_000_000_250_000_000, "sonar"), fluid_pressure=1e5, variance=0.0),
        "sensor_msgs/msg/FluidPressure",
    )
    assert header_of(raw) == (1_700_000_000_250_000_000, "sonar")
    assert header_of(raw[:10]) is None and header_of(b"\x00\x00\x00\x00" + raw[4:]) is None  # short; big-endian
