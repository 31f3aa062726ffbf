"""Real Zenoh sessions on 127.0.0.1: typed publish/subscribe of every stream, failure counting."""

from __future__ import annotations

import queue
import time
from typing import Any

import numpy as np
import pytest

from onboard.bus import STREAMS, Bus
from onboard.bus import types as t

from .sample_messages import equal, sample


def _wait(pred, timeout: float = 5.0) -> bool:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if pred():
            return True
        time.sleep(0.02)
    return pred()


def _connected(pub_bus: Bus, sub_bus: Bus) -> None:
    """App-level handshake: matching_status is not trustworthy at start-up (dependencies.md)."""
    got: list[Any] = []
    sub = sub_bus.subscribe("health/{component}", got.append, component="handshake")
    pub = pub_bus.publisher("health/{component}", component="handshake")
    ping = sample("oasis_msgs/msg/Health")
    assert _wait(lambda: (pub.put(ping), bool(got))[1], 10.0), "sessions did not connect"
    sub.close()
    pub.close()


def _concrete(name: str) -> dict[str, str]:
    return {p: "roundtrip" for p in STREAMS[name].params}


def test_every_stream_round_trips_between_two_sessions(zenoh_pair: tuple[Bus, Bus]) -> None:
    a, b = zenoh_pair
    _connected(a, b)
    rng = np.random.default_rng(7)
    for name, spec in STREAMS.items():
        received: list[Any] = []
        sub = b.subscribe(name, received.append, **_concrete(name))
        pub = a.publisher(name, **_concrete(name))
        sent = [sample(spec.msgtype, rng) for _ in range(3)]
        time.sleep(0.05)
        for msg in sent:
            pub.put(msg)
        assert _wait(lambda received=received: len(received) >= 3), f"{name}: got {len(received)} of 3"
        assert all(equal(x, y) for x, y in zip(received, sent)), name
        assert sub.counters.decode_failures == 0
        sub.close()
        pub.close()


def test_decode_failure_is_counted_not_raised(zenoh_pair: tuple[Bus, Bus], caplog: pytest.LogCaptureFixture) -> None:
    a, b = zenoh_pair
    _connected(a, b)
    good: list[Any] = []
    sub = b.subscribe("autopilot/pressure", good.append)
    time.sleep(0.1)
    a.session.put(a.key("autopilot/pressure"), b"\x00\x01garbage")
    pub = a.publisher("autopilot/pressure")
    msg = t.FluidPressure(header=t.header(5, "body"), fluid_pressure=101325.0, variance=1.0)
    pub.put(msg)
    assert _wait(lambda: len(good) == 1 and sub.counters.decode_failures == 1)
    assert good[0].fluid_pressure == 101325.0
    assert "autopilot/pressure" in caplog.text and "decode failed" in caplog.text


def test_callback_exception_is_counted(zenoh_pair: tuple[Bus, Bus]) -> None:
    a, b = zenoh_pair
    _connected(a, b)

    def broken(msg: Any) -> None:
        raise RuntimeError("boom")

    sub = b.subscribe("autopilot/pressure", broken)
    pub = a.publisher("autopilot/pressure")
    time.sleep(0.1)
    pub.put(t.FluidPressure(header=t.header(1, "body"), fluid_pressure=1.0, variance=0.0))
    assert _wait(lambda: sub.counters.callback_failures == 1)
    assert "boom" in sub.counters.last_error


def test_queue_mode_keeps_newest_and_counts_drops(zenoh_pair: tuple[Bus, Bus]) -> None:
    a, b = zenoh_pair
    _connected(a, b)
    sub = b.subscribe("autopilot/pressure", queue_size=3)
    pub = a.publisher("autopilot/pressure")
    time.sleep(0.1)
    for i in range(10):
        pub.put(t.FluidPressure(header=t.header(i, "body"), fluid_pressure=float(i), variance=0.0))
    assert _wait(lambda: sub.counters.received == 10)
    values = [m.fluid_pressure for m in sub.drain()]
    assert values == [7.0, 8.0, 9.0] and sub.counters.dropped == 7
    with pytest.raises(queue.Empty):
        sub.recv(timeout=0.01)


def test_publisher_rejects_the_wrong_type(zenoh_pair: tuple[Bus, Bus]) -> None:
    a, _ = zenoh_pair
    pub = a.publisher("autopilot/pressure")
    with pytest.raises(TypeError, match="sensor_msgs/msg/FluidPressure"):
        pub.put(sample("sensor_msgs/msg/Imu"))


def test_subscribe_all_names_each_stream(zenoh_pair: tuple[Bus, Bus]) -> None:
    a, b = zenoh_pair
    _connected(a, b)
    seen: list[tuple[str, str]] = []
    b.subscribe_all(lambda spec, name, msg: seen.append((spec.name, name)))
    time.sleep(0.1)
    a.publisher("health/{component}", component="ekf").put(sample("oasis_msgs/msg/Health"))
    a.publisher("nav/odometry").put(sample("nav_msgs/msg/Odometry"))
    assert _wait(lambda: {("health/{component}", "health/ekf"), ("nav/odometry", "nav/odometry")} <= set(seen))


def test_sequence_gaps_are_counted(zenoh_pair: tuple[Bus, Bus]) -> None:
    a, b = zenoh_pair
    _connected(a, b)
    sub = b.subscribe("autopilot/pressure", lambda m: None)
    pub = a.publisher("autopilot/pressure")
    time.sleep(0.1)
    raw = t.encode(t.FluidPressure(header=t.header(1, "body"), fluid_pressure=1.0, variance=0.0))
    pub.put_raw(raw)
    pub._seq += 4  # four messages "lost" between these two
    pub.put_raw(raw)
    assert _wait(lambda: sub.counters.received == 2)
    assert sub.counters.gaps == 4
