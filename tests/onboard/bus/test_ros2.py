"""rmw_zenoh wire format (onboard/bus/ros2.py) byte for byte against the documented layout
[ros2/rmw_zenoh: docs/design.md, liveliness_utils.cpp, attachment_helpers.cpp]."""

from __future__ import annotations

import struct

import pytest
from zenoh.ext import Int64, z_serialize

from onboard.bus import ros2

STRING_HASH = "RIHS01_df668c740482bbd48fb39d76a70dfd4bd59db1288021743503259e948f6b1a18"  # design.md's example
HEADER_HASH = "RIHS01_f49fb3ae2cf070f793645ff749683ac6b06203e41c891e17701b1cb597ce6a01"
ZID = "a1b2c3d4e5f60718293a4b5c6d7e8f90"


def test_type_names_and_hashes_are_the_ros2_ones():
    assert ros2.dds_type_name("std_msgs/msg/String") == "std_msgs::msg::dds_::String_"
    assert ros2.type_hash("std_msgs/msg/String") == STRING_HASH
    assert ros2.type_hash("std_msgs/msg/Header") == HEADER_HASH
    for t in ("nav_msgs/msg/Odometry", "oasis_msgs/msg/Health", "oasis_msgs/msg/LandmarkMap"):
        h = ros2.type_hash(t)
        assert h.startswith("RIHS01_") and len(h) == 7 + 64 and int(h[7:], 16) >= 0
    assert ros2.type_hash("oasis_msgs/msg/Health") != ros2.type_hash("oasis_msgs/msg/NavOutputStatus")


def test_data_key():
    assert (
        ros2.topic_key(0, "/robot1/chatter", "std_msgs/msg/String")
        == "0/robot1/chatter/std_msgs::msg::dds_::String_/" + STRING_HASH
    )
    topic = ros2.topic_name("bluerov2", "nav/odometry")
    assert topic == "/bluerov2/nav/odometry"
    assert ros2.topic_key(7, topic, "nav_msgs/msg/Odometry").startswith(
        "7/bluerov2/nav/odometry/nav_msgs::msg::dds_::Odometry_/RIHS01_"
    )


def test_attachment_is_33_bytes_in_zenoh_serializer_layout():
    gid = bytes(range(16))
    att = ros2.attachment(5, 1_700_000_000_123_456_789, gid)
    assert len(att) == 33 == ros2.ATTACHMENT_SIZE
    assert att == z_serialize((Int64(5), Int64(1_700_000_000_123_456_789), gid))
    assert att[:8] == struct.pack("<q", 5) and att[8:16] == struct.pack("<q", 1_700_000_000_123_456_789)
    assert att[16] == 16 and att[17:] == gid
    assert ros2.parse_attachment(att) == (5, 1_700_000_000_123_456_789, gid)
    with pytest.raises(ValueError):
        ros2.attachment(1, 1, b"short")
    with pytest.raises(ValueError):  # the old Jazzy <= 0.2.3 layout with field names is not this one
        ros2.parse_attachment(b"\x0fsequence_number" + att)


def test_qos_field_leaves_rmw_zenoh_defaults_empty():
    assert ros2.qos_field(ros2.Qos()) == "::,:,:,:,,"
    assert ros2.qos_field(ros2.Qos(depth=10)) == "::,10:,:,:,,"
    assert (
        ros2.qos_field(ros2.Qos(reliability=ros2.BEST_EFFORT, durability=ros2.TRANSIENT_LOCAL, depth=1))
        == "2:1:,1:,:,:,,"
    )


def test_liveliness_tokens():
    assert ros2.node_token(0, ZID, 0, "", "oasis") == f"@ros2_lv/0/{ZID}/0/0/NN/%/%/oasis"
    assert ros2.node_token(0, ZID, 3, "bluerov2", "oasis") == f"@ros2_lv/0/{ZID}/3/3/NN/%/%bluerov2/oasis"
    token = ros2.publisher_token(
        0,
        ZID,
        0,
        4,
        "bluerov2",
        "oasis",
        "/bluerov2/map/landmarks",
        "oasis_msgs/msg/LandmarkMap",
        ros2.Qos(durability=ros2.TRANSIENT_LOCAL, depth=1),
    )
    parts = token.split("/")
    assert parts[:9] == ["@ros2_lv", "0", ZID, "0", "4", "MP", "%", "%bluerov2", "oasis"]
    assert parts[9:12] == [
        "%bluerov2%map%landmarks",
        "oasis_msgs::msg::dds_::LandmarkMap_",
        ros2.type_hash("oasis_msgs/msg/LandmarkMap"),
    ]
    assert parts[12] == ":1:,1:,:,:,," and len(parts) == 13
    assert len(ros2.gid_of(token)) == 16 and ros2.gid_of(token) != ros2.gid_of(token.replace("/4/", "/5/"))


def test_mcap_channels_offer_their_qos_and_the_map_is_transient_local(tmp_path):
    import yaml
    from mcap.reader import make_reader

    from onboard.bus import types as m
    from onboard.bus.recording import RecordingWriter

    path = tmp_path / "qos.mcap"
    with RecordingWriter(path) as w:
        w.write("map/landmarks", m.LandmarkMap(header=m.header(1, "world"), keyframe_count=0, landmarks=[]), 1)
        w.write(
            "health/ekf",
            m.Health(
                header=m.header(2),
                component="ekf",
                state=0,
                status="",
                input_names=[],
                input_rates_hz=m.f32([]),
                latency_ms=0.0,
                processed=0,
                dropped=0,
                failed=0,
                last_error="",
            ),
            2,
        )
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
    channels = {c.topic: c for c in summary.channels.values()}
    profiles = {topic: yaml.safe_load(c.metadata["offered_qos_profiles"]) for topic, c in channels.items()}
    latched, health = profiles["/map/landmarks"], profiles["/health/ekf"]
    assert isinstance(latched, list) and len(latched) == 1
    assert latched[0]["durability"] == "transient_local" and latched[0]["depth"] == 1
    assert latched[0]["reliability"] == "reliable" and latched[0]["history"] == "keep_last"
    assert health[0]["durability"] == "volatile" and health[0]["depth"] == ros2.STREAM_DEPTH
    keys = {
        "history",
        "depth",
        "reliability",
        "durability",
        "deadline",
        "lifespan",
        "liveliness",
        "liveliness_lease_duration",
        "avoid_ros_namespace_conventions",
    }
    assert set(latched[0]) == keys and latched[0]["deadline"] == {"sec": ros2.INFINITE_S, "nsec": ros2.INFINITE_NS}
