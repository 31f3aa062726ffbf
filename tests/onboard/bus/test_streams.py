"""The stream registry: one definition per stream, keys built only from it."""

from __future__ import annotations

import pytest

from onboard.bus.streams import KEY_ROOT, STREAMS, stream, stream_of_key
from onboard.bus.types import msg_class


def test_every_stream_type_is_known_to_the_typestore() -> None:
    for s in STREAMS.values():
        assert msg_class(s.msgtype).__msgtype__ == s.msgtype


def test_names_follow_the_conventions() -> None:
    for name in (
        "sonar/ping",
        "camera/image",
        "dvl/velocity",
        "autopilot/imu",
        "nav/odometry",
        "perception/objects",
        "map/landmarks",
        "nav/corrected",
        "health/{component}",
    ):
        assert name in STREAMS
    for s in STREAMS.values():
        assert s.rate_hz >= 0 and s.description and s.producer


def test_key_is_oasis_vehicle_stream() -> None:
    assert stream("sonar/ping").key("rov7") == f"{KEY_ROOT}/rov7/sonar/ping"
    assert stream("health/{component}").key("rov7", component="mapper") == "oasis/rov7/health/mapper"
    assert stream("health/{component}").key("rov7", component="*") == "oasis/rov7/health/*"


def test_parameters_are_checked() -> None:
    with pytest.raises(KeyError):
        stream("health/{component}").key("rov7")
    with pytest.raises(KeyError):
        stream("sonar/ping").key("rov7", component="x")
    with pytest.raises(ValueError):
        stream("health/{component}").key("rov7", component="a/b")
    with pytest.raises(ValueError):
        stream("sonar/ping").key("bad vehicle")


def test_unknown_stream_names_the_known_ones() -> None:
    with pytest.raises(KeyError, match="sonar/ping"):
        stream("sonar/pings")


def test_keys_map_back_to_streams() -> None:
    found = stream_of_key("oasis/rov7/health/ekf")
    assert found is not None and found[0].name == "health/{component}" and found[1:] == ("rov7", "health/ekf")
    assert stream_of_key("oasis/rov7/sonar/ping")[0].name == "sonar/ping"
    assert stream_of_key("oasis/rov7/no/such") is None
    assert stream_of_key("other/rov7/sonar/ping") is None
