"""A stalled subscriber does not hold up ``nav/corrected`` to the autopilot output.

Real Zenoh sessions on 127.0.0.1 in the supervisor's topology: a router, the vehicle's publisher
and the output as its clients, and a "topside" client subscribed to every stream whose callback
stops reading for 10 s while 250 kB camera frames keep coming at 30 Hz: 75 MB, more than a loopback
TCP connection buffers (tcp_rmem max 32 MB + tcp_wmem max 4 MB by default).
With BLOCK everywhere the router's push to the stalled face blocks for ``wait_before_close`` (5 s)
and then closes that link (security-ecosystem.md 3); with the registry's DROP it must not.
"""

from __future__ import annotations

import threading
import time

import numpy as np

from onboard.bus import Bus
from onboard.bus import types as t
from onboard.bus.session import free_tcp_port, loopback, open_session
from onboard.bus.streams import STREAMS
from tests.onboard.bus.sample_messages import sample

STALL_S = 10.0
FRAME_BYTES = 250_000  # a 1080p JPEG


def _client(port: int) -> Bus:
    return Bus(open_session(loopback(mode="client", connect_ports=[port])), "rov")  # a client's listen is cleared


def test_bulky_and_topside_streams_drop_and_control_streams_take_priority() -> None:
    for name in ("camera/image", "sonar/ping", "perception/objects", "sim/truth_masks"):
        assert STREAMS[name].congestion == "drop" and STREAMS[name].priority == "data_low", name
    assert all(s.congestion == "drop" for s in STREAMS.values()), "a topside may subscribe to any stream"
    assert STREAMS["nav/corrected"].priority == "real_time" and STREAMS["nav/corrected"].express


def test_stalled_subscriber_does_not_delay_nav_corrected() -> None:
    port = free_tcp_port()
    router = Bus(open_session(loopback(port, mode="router")), "rov")
    vehicle, output, topside = _client(port), _client(port), _client(port)
    release = threading.Event()
    stalled = threading.Event()
    delays: list[tuple[float, float]] = []  # (receive time, delay s) at the output
    lock = threading.Lock()

    def on_corrected(msg) -> None:
        now = time.monotonic()
        with lock:
            delays.append((now, now - float(msg.pose.pose.position.x)))

    def on_anything(_stream, _name, _payload) -> None:
        if not release.is_set():
            stalled.set()
            release.wait(STALL_S + 30.0)  # stop reading: Zenoh's receive thread of this session is held

    try:
        output.subscribe("nav/corrected", on_corrected)
        topside.subscribe_all(on_anything, decode=False)
        nav = vehicle.publisher("nav/corrected")
        image = vehicle.publisher("camera/image")
        frame = t.CompressedImage(
            header=sample("std_msgs/msg/Header"),
            format="jpeg",
            data=np.random.default_rng(0).integers(0, 255, FRAME_BYTES, dtype=np.uint8),
        )
        odom = sample("nav_msgs/msg/Odometry", np.random.default_rng(1))
        put_s: list[float] = []

        def send_nav() -> None:
            odom.pose.pose.position.x = time.monotonic()
            t0 = time.monotonic()
            nav.put(odom)
            put_s.append(time.monotonic() - t0)

        deadline = time.monotonic() + 30.0
        while not stalled.is_set() and time.monotonic() < deadline:  # sessions connect, topside stalls
            send_nav()
            image.put(frame)
            time.sleep(0.02)
        assert stalled.is_set(), "the topside never received anything"
        stall_start = time.monotonic()
        i = 0
        while time.monotonic() - stall_start < STALL_S:
            image.put(frame)  # ~7.5 MB/s towards a reader that reads nothing
            if i % 2 == 0:
                send_nav()
            i += 1
            time.sleep(1 / 30)
        stall_end = time.monotonic()
        release.set()
        with lock:
            during = [d for (at, d) in delays if stall_start + 0.5 <= at <= stall_end]
        sent_during = STALL_S * 15
        assert len(during) >= 0.8 * (sent_during - 15), (
            f"output got {len(during)} of ~{sent_during:.0f} during the stall"
        )
        during.sort()
        median, worst = during[len(during) // 2], during[-1]
        # BLOCK gives ~5 s here (then the stalled link is closed); DROP: a few ms. The bounds leave room for a
        # loaded 2-core CI machine while staying far below what blocking would cause.
        assert median <= 0.1, f"median delay {median * 1e3:.0f} ms"
        assert worst <= 1.0, f"worst delay {worst * 1e3:.0f} ms (median {median * 1e3:.0f} ms)"
        assert max(put_s) <= 1.0, f"a nav/corrected put() blocked the publisher for {max(put_s):.2f} s"
    finally:
        release.set()
        for b in (topside, output, vehicle, router):
            b.close()
