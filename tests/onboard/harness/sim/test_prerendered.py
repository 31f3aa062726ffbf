"""Pre-rendered dive: the camera and the Oculus emulators serve a recording's frames and pings, rendering nothing."""

from __future__ import annotations

import socket
import struct
import time

import numpy as np
import pytest

from onboard.bus.recording import RecordingReader
from onboard.bus.session import free_tcp_port
from onboard.harness.sim.offline import write_recording
from onboard.harness.sim.prerendered import PrerenderedFeed, ping_image
from onboard.harness.sim.runner import Ports, SimulationRunner
from onboard.harness.sim.scenario import load_scenario
from tests.onboard.harness.sim.conftest import SMALL_CAMERA
from tests.onboard.harness.sim.test_emulators import HDR, _read_message, parse_ping

OVERRIDES = [*SMALL_CAMERA, "duration_s=4", "camera.offline_rate_hz=2"]


@pytest.fixture(scope="module")
def recording(tmp_path_factory):
    path = tmp_path_factory.mktemp("prerendered") / "dive.mcap"
    write_recording(load_scenario("run3", OVERRIDES), path)
    with RecordingReader(path) as r:
        recorded = {
            "frames": [bytes(m.data) for _s, _t, m in r.decoded(["camera/image"])],
            "pings": [ping_image(m) for _s, _t, m in r.decoded(["sonar/ping"])],
        }
    return path, recorded


def test_feed_hands_out_the_newest_due_item_once_and_counts_the_skipped(recording):
    path, recorded = recording

    class Clock:
        t = 0.0

        def now_s(self) -> float:
            return self.t

    clock = Clock()
    feed = PrerenderedFeed(path).start(clock)
    try:
        assert feed.camera_rate_hz == pytest.approx(2.0, rel=0.15)
        end = time.monotonic() + 30
        while feed.queued("camera/image") < 3 and time.monotonic() < end:  # the reader reads 3 s ahead
            time.sleep(0.05)
        first = feed.take("camera/image", 0.0)
        assert first is not None and first[0] == pytest.approx(0.0) and bytes(first[1].data) == recorded["frames"][0]
        assert feed.take("camera/image", 0.0) is None  # handed out once
        clock.t = 1.2  # frames of 0.5 s and 1.0 s are due: the newest wins, the other is skipped
        t, img = feed.take("camera/image", 1.2)
        assert t == pytest.approx(1.0) and bytes(img.data) == recorded["frames"][2]
        assert feed.counters.skipped["camera/image"] == 1 and feed.counters.taken["camera/image"] == 2
    finally:
        feed.stop()


def test_runner_streams_the_recorded_frames_and_pings_without_rendering(recording):
    path, recorded = recording
    ports = Ports(
        oculus_tcp=free_tcp_port(),
        oculus_status_port=free_tcp_port(),
        dvl_tcp=0,
        camera_http=0,
        mavlink="udpout:127.0.0.1:9",
    )
    runner = SimulationRunner(
        load_scenario("run3", OVERRIDES), ports, enable=("oculus", "camera"), prerendered=path
    ).start()
    try:
        s = socket.create_connection(("127.0.0.1", runner.camera.port), timeout=10)
        s.sendall(b"GET /stream.mjpg HTTP/1.0\r\n\r\n")
        data = b""
        end = time.monotonic() + 30
        while data.count(b"--oasisframe") < 4 and time.monotonic() < end:
            data += s.recv(65536)
        s.close()
        parts = [p.partition(b"\r\n\r\n")[2] for p in data.split(b"--oasisframe")[1:-1]]
        served = [p[: p.rfind(b"\xff\xd9") + 2] for p in parts]
        assert served and all(f in recorded["frames"] for f in served)
        o = socket.create_connection(("127.0.0.1", runner.oculus.port), timeout=10)
        buf = bytearray()
        st = runner.sim.sonar_settings()  # what the recording was rendered with: 8-bit, the scenario's beams
        flags = 0x01 | 0x08  # range in metres, simple-fire v2 reply
        body = struct.pack("<BBBBBdddd", st.master_mode, 0, 0xFF, 127, flags, st.range_m, st.gain_percent, 0.0, 0.0)
        o.sendall(HDR.pack(0x4F53, 0, 0, 0x15, 2, 73, 0) + body + struct.pack("<9I", *[0] * 9))
        pings = [parse_ping(_read_message(o, buf)) for _ in range(3)]
        o.close()
        for p in pings:
            assert any(np.array_equal(p["image"], r) for r in recorded["pings"])
        assert runner.oculus.counters.pings_prerendered >= 3 and runner.oculus.counters.pings_rendered_live == 0
        assert runner.camera.frames_rendered >= len(served)
    finally:
        runner.stop()
