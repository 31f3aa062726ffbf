"""CDR encoding of every registered message type through the rosbags typestore."""

from __future__ import annotations

import numpy as np
import pytest

from onboard.bus import types as t
from onboard.bus.streams import STREAMS

from .sample_messages import equal, sample

TYPES = sorted({s.msgtype for s in STREAMS.values()})


@pytest.mark.parametrize("msgtype", TYPES)
def test_cdr_round_trip(msgtype: str) -> None:
    rng = np.random.default_rng(42)
    for _ in range(5):
        msg = sample(msgtype, rng)
        raw = t.encode(msg)
        assert raw[:4] == b"\x00\x01\x00\x00"  # CDR little-endian encapsulation, as rmw/rosbag2 write it
        assert equal(t.decode(raw, msgtype), msg)


@pytest.mark.parametrize("msgtype", TYPES)
def test_msgdef_is_a_ros2_schema(msgtype: str) -> None:
    text = t.msgdef(msgtype)
    assert "builtin_interfaces/Time stamp" in text or "header" not in text.split("\n")[0]
    assert "time stamp" not in text  # the ROS 1 form mcap_ros2 cannot write


def test_stamp_helpers() -> None:
    h = t.header(1_700_000_000_123_456_789, "body")
    assert (h.stamp.sec, h.stamp.nanosec, h.frame_id) == (1_700_000_000, 123_456_789, "body")
    assert t.ns_from_time(h.stamp) == 1_700_000_000_123_456_789


def test_quaternion_helper_takes_wxyz() -> None:
    q = t.quaternion((1.0, 0.1, 0.2, 0.3))
    assert (q.w, q.x, q.y, q.z) == (1.0, 0.1, 0.2, 0.3)


def test_covariance_helper_checks_length() -> None:
    assert t.f64(np.eye(3), 9).shape == (9,)
    with pytest.raises(ValueError):
        t.f64([1.0, 2.0], 9)


def test_truncated_payload_raises_on_decode() -> None:
    raw = t.encode(sample("oasis_msgs/msg/SonarPing"))
    with pytest.raises(Exception):  # noqa: B017 (whichever error rosbags gives, as long as it raises)
        t.decode(raw[: len(raw) // 2], "oasis_msgs/msg/SonarPing")
