"""Live emulators, decoded with independent struct/JSON/pymavlink code, framing checked against the real capture."""

from __future__ import annotations

import json
import math
import os
import socket
import struct
import time

import numpy as np
import pytest

from drivers.oculus.protocol import MODEL_GEOMETRY, PART_NUMBERS
from onboard.harness.sim.emulators import oculus_wire as ow
from onboard.harness.sim.runner import Ports, SimulationRunner
from onboard.harness.sim.scenario import load_scenario
from onboard.bus.session import free_tcp_port
from tests.onboard.harness.sim.conftest import SMALL_CAMERA

HDR = struct.Struct("<HHHHHIH")
TAIL1 = struct.Struct("<IIddddIBdHHIII")
TAIL2 = struct.Struct("<IIddddddddBdHH4IIII")


def parse_ping(msg: bytes) -> dict:
    """Independent decoder of a simple ping result (docs/protocols.md 1.5-1.7)."""
    magic, src, dst, mid, ver, payload, _ = HDR.unpack_from(msg, 0)
    flags = msg[20]
    if ver == 2:
        t = TAIL2.unpack_from(msg, 89)
        fixed, ping_id, data_size, res, n_r, n_b, off, size, total = (
            202,
            t[0],
            t[10],
            t[11],
            t[12],
            t[13],
            t[18],
            t[19],
            t[20],
        )
    else:
        t = TAIL1.unpack_from(msg, 53)
        fixed, ping_id, data_size, res, n_r, n_b, off, size, total = (
            122,
            t[0],
            t[7],
            t[8],
            t[9],
            t[10],
            t[11],
            t[12],
            t[13],
        )
    bps = (1, 2, 3, 4)[data_size]
    gain = bool(flags & 0x04)
    stride = n_b * bps + (4 if gain else 0)
    rows = np.frombuffer(msg, np.uint8, n_r * stride, off).reshape(n_r, stride)
    body = rows[:, 4:] if gain else rows
    img = body.copy().view("<u2" if bps == 2 else np.uint8)
    return {
        "magic": magic,
        "src": src,
        "msg_id": mid,
        "version": ver,
        "payload": payload,
        "flags": flags,
        "ping_id": ping_id,
        "bps": bps,
        "res": res,
        "n_r": n_r,
        "n_b": n_b,
        "offset": off,
        "size": size,
        "total": total,
        "fixed": fixed,
        "image": img,
        "gains": rows[:, :4].copy().view("<f4")[:, 0] if gain else None,
        "bearings": np.frombuffer(msg, "<i2", n_b, fixed),
        "range": struct.unpack_from("<d", msg, 21)[0],
        "gain": struct.unpack_from("<d", msg, 29)[0],
        "master_mode": msg[16],
    }


def test_ping_framing_matches_real_capture(shared_data):
    real = (shared_data / "oculus_liboculus_raw" / "one_ping_8bit.raw").read_bytes()
    r = parse_ping(real)
    fire = ow.FireRequest(0, 2, 0, 0xFF, 127, 0x19, 2.0, 50.0, 1490.66, 0.0)
    info = ow.PingInfo(1, 2098880.6, 20.0, 1.0, 1490.66, 1.0, r["res"])
    img = np.zeros((r["n_r"], r["n_b"]), np.uint8)
    ours = ow.simple_ping_result(fire, info, r["bearings"], img, None, r["src"], 50.0, 2.0)
    o = parse_ping(ours)
    for key in ("magic", "msg_id", "version", "offset", "size", "total", "payload", "n_r", "n_b", "bps", "fixed"):
        assert o[key] == r[key], key
    assert len(ours) == len(real) == 16 + r["payload"] == r["offset"] + r["size"]
    assert ours[:16][:2] == real[:2] == b"\x53\x4f"
    assert np.array_equal(o["bearings"], r["bearings"])
    # the same arithmetic for the other versions and layouts
    for version, n_b, gain_rows, bits in ((2, 512, False, 8), (1, 512, True, 16), (2, 256, True, 16)):
        fire = ow.FireRequest(
            version,
            1,
            0,
            0xFF,
            127,
            0x09 | (0x40 if n_b == 512 else 0) | (0x04 if gain_rows else 0) | (0x02 if bits == 16 else 0),
            5.0,
            50.0,
            0.0,
            0.0,
        )
        img = np.arange(300 * n_b, dtype=np.uint16 if bits == 16 else np.uint8).reshape(300, n_b)
        gains = np.linspace(1, 2, 300).astype(np.float32) if gain_rows else None
        msg = ow.simple_ping_result(fire, info, np.zeros(n_b, np.int16), img, gains, 7892, 50.0, 5.0)
        p = parse_ping(msg)
        assert p["offset"] == 2048 and p["total"] == len(msg) == 16 + p["payload"] == p["offset"] + p["size"]
        assert p["size"] == 300 * (n_b * bits // 8 + (4 if gain_rows else 0))
        assert np.array_equal(p["image"], img)
        if gain_rows:
            assert np.allclose(p["gains"], gains)


@pytest.fixture()
def runner():
    udp = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    udp.bind(("127.0.0.1", 0))
    udp.settimeout(3.0)
    mport = free_tcp_port()
    ports = Ports(
        oculus_tcp=0,
        oculus_status_port=udp.getsockname()[1],
        dvl_tcp=0,
        camera_http=0,
        mavlink=f"udpout:127.0.0.1:{mport}",
    )
    r = SimulationRunner(load_scenario("run3", SMALL_CAMERA), ports, rate=1.0, status_period_s=0.2)
    r.start()
    r.status_socket = udp
    r.mavlink_port = mport
    try:
        yield r
    finally:
        r.stop()
        udp.close()


def _read_message(sock: socket.socket, buf: bytearray, skip_dummies: bool = True) -> bytes:
    end = time.monotonic() + 5.0
    while time.monotonic() < end:
        if len(buf) >= 16:
            h = HDR.unpack_from(buf, 0)
            assert h[0] == 0x4F53
            n = 16 + h[5]
            if len(buf) >= n:
                msg = bytes(buf[:n])
                del buf[:n]
                if skip_dummies and h[3] == 0xFF:
                    continue
                return msg
        buf += sock.recv(1 << 16)
    raise TimeoutError


def test_oculus_status_fire_v1_v2_and_standby(runner):
    data, _ = runner.status_socket.recvfrom(2048)
    assert len(data) == 142
    magic, src, *_ = HDR.unpack_from(data, 0)
    device_id, device_type, part = struct.unpack_from("<IHH", data, 16)
    # the emulator plays the scenario's sonar (Run 3: the M1200d of Table I); the status names that model by
    # the part number of the one table the driver decodes it with (docs/protocols.md 1.9)
    model = runner.sim.scenario.sonar.model
    assert magic == 0x4F53 and device_type == 1 and socket.inet_ntoa(data[52:56]) == "127.0.0.1"
    assert PART_NUMBERS.get(part) == model, (part, model)
    s = socket.create_connection(("127.0.0.1", runner.oculus.port), timeout=5)
    buf = bytearray()
    # before any fire message: keep-alive dummies only
    first = _read_message(s, buf, skip_dummies=False)
    assert HDR.unpack_from(first, 0)[3] == 0xFF
    # v2, 16-bit, 512 beams, gain rows, range 6 m
    body = struct.pack("<BBBBBdddd", 1, 0, 0xFF, 127, 0x01 | 0x02 | 0x04 | 0x08 | 0x40, 6.0, 60.0, 0.0, 0.0)
    s.sendall(HDR.pack(0x4F53, 0, 0, 0x15, 2, 73, 0) + body + struct.pack("<9I", *[0] * 9))
    p = parse_ping(_read_message(s, buf))
    assert (p["version"], p["bps"], p["n_b"], p["master_mode"]) == (2, 2, 512, 1)
    assert p["range"] == 6.0 and p["n_r"] * p["res"] == pytest.approx(6.0, rel=0.01) and p["gains"] is not None
    assert p["image"].max() > 1000  # 16-bit samples with echoes
    # MRG-style v1: msgVersion 0, payloadSize 0, high-frequency mode (gain echo clamped to 40..100 %)
    body = struct.pack("<BBBBBdddd", 2, 0, 0xFF, 127, 0x01 | 0x08, 4.0, 0.0, 0.0, 0.0)
    s.sendall(HDR.pack(0x4F53, 0, 0, 0x15, 0, 0, 0) + body)
    for _ in range(20):
        p = parse_ping(_read_message(s, buf))
        if p["version"] == 0:
            break
    assert (p["version"], p["bps"], p["n_b"], p["master_mode"], p["gain"]) == (0, 1, 256, 2, 40.0)
    # the bearing table spans the model's high-frequency aperture (M750d 70 deg, M1200d 60 deg)
    half_cdeg = round(math.degrees(MODEL_GEOMETRY[(model, 2)].horizontal_aperture_rad) / 2 * 100)
    assert p["bearings"][0] == -half_cdeg and p["bearings"][-1] == half_cdeg
    # garbage is skipped, standby stops the pings
    s.sendall(b"\x00garbage\x01")
    body = struct.pack("<BBBBBdddd", 1, 5, 0xFF, 127, 0x09, 4.0, 50.0, 0.0, 0.0)
    s.sendall(HDR.pack(0x4F53, 0, 0, 0x15, 1, 37, 0) + body)
    # pings already on the wire before the standby arrive first (in TCP order); after the first
    # keep-alive dummy only dummies follow
    s.settimeout(2.5)
    for _ in range(50):
        if HDR.unpack_from(_read_message(s, buf, skip_dummies=False), 0)[3] == 0xFF:
            break
    else:
        raise AssertionError("standby did not stop the pings")
    assert all(HDR.unpack_from(_read_message(s, buf, skip_dummies=False), 0)[3] == 0xFF for _ in range(2))
    assert runner.oculus.counters.bad_bytes > 0
    s.close()


def test_a50_reports_and_commands(runner):
    s = socket.create_connection(("127.0.0.1", runner.dvl.port), timeout=5)
    f = s.makefile("rb")
    kinds = {}
    while len(kinds) < 2:
        obj = json.loads(f.readline())
        kinds.setdefault(obj["type"], obj)
    v = kinds["velocity"]
    assert v["format"] == "json_v3.3" and len(v["transducers"]) == 4 and len(v["covariance"]) == 3
    assert {"vx", "vy", "vz", "fom", "altitude", "velocity_valid", "time", "time_of_validity", "status"} <= set(v)
    assert v["velocity_valid"] and 1.0 < v["altitude"] < 2.0 and v["transducers"][0]["distance"] > v["altitude"]
    pos = kinds["position_local"]
    assert {"ts", "x", "y", "z", "std", "roll", "pitch", "yaw", "status"} <= set(pos)

    def command(text: bytes) -> dict:
        s.sendall(text + b"\n")
        while True:
            obj = json.loads(f.readline())
            if obj["type"] == "response":
                return obj

    r = command(b'{"command": "get_config"}')
    assert r["success"] and r["response_to"] == "get_config" and r["result"]["range_mode"] == "auto"
    assert not command(b'{"command": "set_config", "parameters": {"speed_of_sound": 99}}')["success"]
    assert command(b'{"command": "set_config", "parameters": {"mounting_rotation_offset": 180}}')["success"]
    assert command(b'{"command": "get_config"}')["result"]["mounting_rotation_offset"] == 180
    assert not command(b'{"command": "trigger_ping"}')["success"]  # acoustics are on
    assert command(b'{"command": "reset_dead_reckoning"}')["success"]
    bad = command(b"{not json")
    assert bad["success"] is False and bad["error_message"]
    assert not command(b'{"command": "fly"}')["success"]
    assert command(b'{"command": "get_version_info"}')["result"]["version_short"] == "2.7.2"
    s.close()


def test_ardusub_endpoint(runner):
    os.environ["MAVLINK20"] = "1"
    from pymavlink import mavutil

    ml = mavutil.mavlink
    gcs = mavutil.mavlink_connection(
        f"udpin:127.0.0.1:{runner.mavlink_port}", source_system=1, source_component=197, dialect="ardupilotmega"
    )
    try:
        hb = gcs.recv_match(type="HEARTBEAT", blocking=True, timeout=5)
        assert hb.type == ml.MAV_TYPE_SUBMARINE and hb.autopilot == ml.MAV_AUTOPILOT_ARDUPILOTMEGA
        assert hb.get_srcSystem() == 1 and hb.get_srcComponent() == 1 and gcs.WIRE_PROTOCOL_VERSION == "2.0"
        gcs.mav.command_long_send(
            1, 1, ml.MAV_CMD_SET_MESSAGE_INTERVAL, 0, ml.MAVLINK_MSG_ID_SCALED_PRESSURE2, 20000, 0, 0, 0, 0, 0
        )
        ack = gcs.recv_match(type="COMMAND_ACK", blocking=True, timeout=3)
        assert ack.command == ml.MAV_CMD_SET_MESSAGE_INTERVAL and ack.result == ml.MAV_RESULT_ACCEPTED
        t0, n = time.monotonic(), 0
        while time.monotonic() - t0 < 1.0:
            m = gcs.recv_match(type="SCALED_PRESSURE2", blocking=True, timeout=0.5)
            n += m is not None
        assert n >= 25  # 50 Hz requested (scheduling on a busy machine may lose some)
        assert m.press_abs == pytest.approx((101325 + 997 * 9.80665 * 1.7) / 100, abs=8)
        imu = gcs.recv_match(type="RAW_IMU", blocking=True, timeout=3)
        assert imu.zacc == pytest.approx(-1000, abs=60)  # mG, level at rest
        gcs.mav.command_long_send(
            1, 1, ml.MAV_CMD_REQUEST_MESSAGE, 0, ml.MAVLINK_MSG_ID_AUTOPILOT_VERSION, 0, 0, 0, 0, 0, 0
        )
        ver = gcs.recv_match(type="AUTOPILOT_VERSION", blocking=True, timeout=3)
        assert ver.flight_sw_version >> 24 == 4
        gcs.mav.timesync_send(0, 12345)
        ts = gcs.recv_match(type="TIMESYNC", blocking=True, timeout=3)
        assert ts.ts1 == 12345 and ts.tc1 > 0
        for k in range(3):
            gcs.mav.vision_position_estimate_send(1000 + k, 1.0, 2.0, 1.7, 0, 0, 0.3)
        gcs.mav.odometry_send(5, 7, 0, 1, 2, 3, [1, 0, 0, 0], 0, 0, 0, 0, 0, 0, [0] * 21, [0] * 21)  # wrong frames
        gcs.mav.odometry_send(
            5,
            ml.MAV_FRAME_LOCAL_FRD,
            ml.MAV_FRAME_BODY_FRD,
            1,
            2,
            3,
            [1, 0, 0, 0],
            0,
            0,
            0,
            0,
            0,
            0,
            [0] * 21,
            [0] * 21,
        )
        gcs.mav.vision_position_delta_send(0, 100000, [0, 0, 0], [0.03, 0, 0], 80)
        gcs.mav.set_gps_global_origin_send(1, 423600000, -710900000, 10000)
        text = gcs.recv_match(type="GPS_GLOBAL_ORIGIN", blocking=True, timeout=3)
        assert text.latitude == 423600000
        emu = runner.mavlink
        assert emu.wait_for("VISION_POSITION_DELTA", 1, 3.0)
        assert emu.count("VISION_POSITION_ESTIMATE") == 3 and emu.accepted["VISION_POSITION_ESTIMATE"] == 3
        assert emu.count("ODOMETRY") == 2 and emu.accepted["ODOMETRY"] == 1 and emu.rejected["ODOMETRY"] == 1
        last = emu.last("VISION_POSITION_ESTIMATE")
        assert last.fields["x"] == 1.0 and last.src_component == 197
        assert emu.origin == (423600000, -710900000, 10000)
    finally:
        gcs.close()


def test_mjpeg_camera_opens_with_opencv_and_multipart(runner):
    import cv2

    cap = cv2.VideoCapture(runner.camera.url)
    try:
        ok, img = cap.read()
    finally:
        cap.release()
    assert ok and img.shape == (240, 320, 3)
    s = socket.create_connection(("127.0.0.1", runner.camera.port), timeout=5)
    s.sendall(b"GET /stream.mjpg HTTP/1.0\r\n\r\n")
    data = b""
    while data.count(b"--oasisframe") < 3:
        data += s.recv(65536)
    s.close()
    head, _, rest = data.partition(b"\r\n\r\n")
    assert b"multipart/x-mixed-replace; boundary=oasisframe" in head
    part_head, _, part = rest.split(b"--oasisframe", 2)[1].partition(b"\r\n\r\n")
    length = int([ln for ln in part_head.split(b"\r\n") if ln.lower().startswith(b"content-length")][0].split(b":")[1])
    assert part[:2] == b"\xff\xd8" and part[length - 2 : length] == b"\xff\xd9"


def test_forced_disconnect_and_restart(runner):
    s = socket.create_connection(("127.0.0.1", runner.dvl.port), timeout=5)
    assert s.recv(10)
    port = runner.dvl.port
    runner.stop_emulator("dvl")
    s.settimeout(3)
    got = b""
    try:
        while True:
            chunk = s.recv(65536)
            if not chunk:
                break
            got += chunk
    except (ConnectionResetError, TimeoutError):
        pass
    with pytest.raises(OSError):
        socket.create_connection(("127.0.0.1", port), timeout=1).close()
    runner.start_emulator("dvl")
    s2 = socket.create_connection(("127.0.0.1", runner.dvl.port), timeout=5)
    assert json.loads(s2.makefile("rb").readline())["format"] == "json_v3.3"
    s2.close()
    runner.restart("oculus", down_s=0.1)
    assert runner.oculus.running and runner.oculus.fire is None


def test_oculus_pings_are_seeded_by_ping_number(small_sim):
    """Live pings draw their speckle from (scenario seed, ping number), like the offline writer: reproducible."""
    from onboard.harness.sim.emulators.base import SimClock
    from onboard.harness.sim.emulators.oculus import OculusEmulator

    fire = ow.FireRequest(2, 1, 0, 0xFF, 127, 0x09, 6.0, 50.0, 0.0, 0.0)
    a, b = (OculusEmulator(small_sim, SimClock(1.0), tcp_port=0) for _ in range(2))
    first = a.encode_ping(fire, 40.0)
    assert first == b.encode_ping(fire, 40.0)
    assert a.encode_ping(fire, 40.0) != first  # the next ping number: new speckle


def test_looping_runner_never_ends_its_dive():
    sc = load_scenario("run3", ["duration_s=1.0"])
    looping = SimulationRunner(sc, enable=(), loop=True)
    once = SimulationRunner(sc, enable=())
    assert looping.dive_s == once.dive_s == 1.0
    looping.clock._mono0 -= 5.0  # five simulated seconds later
    once.clock._mono0 -= 5.0
    assert once.dive_over and not looping.dive_over
    assert looping.status()["repetition"] == 1 and "repetition" not in once.status()


def test_sample_ahead_serves_a_schedule_from_blocks_with_increasing_model_times():
    """The ArduSub emulator's look-ahead: one model call per block of the message's schedule, the grid
    sample nearest the due time, model times always increasing (also across a change of rate)."""
    from onboard.harness.sim.emulators.ardusub import SampleAhead

    calls: list[np.ndarray] = []
    ahead = SampleAhead(lambda t: calls.append(t.copy()) or t * 10.0, block_s=0.1)
    got = [ahead.at(1.0 + 0.01 * k + 0.002, 0.01) for k in range(25)]  # due 2 ms late, as a loop is
    assert [len(c) for c in calls] == [10, 10, 10]  # 25 messages from 3 blocks
    times = [ts for ts, _, _ in got]
    np.testing.assert_allclose(np.diff(times), 0.01, atol=1e-12)  # on the grid, stamped at the sample
    assert all(data[i] == pytest.approx(10.0 * ts) for ts, i, data in got)
    last = calls[-1][-1]
    ts, i, _ = ahead.at(times[-1] + 0.005, 0.1)  # the rate changes mid-block
    assert calls[-1][0] > last and i == 0  # the new grid starts after the old
    assert ts <= times[-1] + 0.005  # never stamped ahead of the clock
    flat = np.concatenate(calls)
    assert np.all(np.diff(flat) > 0)
