"""Oculus protocol: conformance against the real liboculus capture, fire/status encoding, ping layouts."""

from __future__ import annotations

import math
import struct
from pathlib import Path

import numpy as np
import pytest

from drivers.oculus import protocol as P
from onboard.config import SonarConfig

from . import wire


@pytest.fixture(scope="module")
def capture(shared_data: Path) -> list[bytes]:
    return wire.capture_messages(shared_data)


# --- the real capture (liboculus test/data, SOURCE.txt) ---------------------------------------


def test_one_ping_capture_decodes_to_the_documented_values(shared_data: Path) -> None:
    raw = (shared_data / wire.CAPTURE_DIR / "one_ping_8bit.raw").read_bytes()
    ping = P.decode_simple_ping(raw)
    h = ping.header
    assert (h.oculus_id, h.src_device_id, h.dst_device_id, h.msg_id, h.msg_version) == (0x4F53, 0x1ED4, 0, 0x23, 0)
    assert h.payload_size == 182000 and h.message_size == 182016 == len(raw)
    assert ping.version == 1 and ping.ping_id == 415323
    assert ping.n_beams == 256 and ping.n_ranges == 703
    assert ping.range_resolution_m == pytest.approx(0.00284, abs=5e-6)
    assert ping.range_m == 2.0 and ping.fire.gain_percent == 50.0
    assert ping.fire.master_mode == 2 and ping.fire.flags == 0x19 and ping.fire.gamma == 127
    assert ping.layout.image_offset == 2048 and ping.layout.image_size == 179968
    assert ping.layout.message_size == 182016
    assert ping.frequency_hz == pytest.approx(2_098_880, abs=1.0)
    assert ping.speed_of_sound_mps == pytest.approx(1490.66, abs=0.01)
    assert ping.bytes_per_sample == 1 and not ping.layout.gain_rows and ping.row_gains is None
    # image: 8-bit, range-major, read straight from imageOffset
    expected = np.frombuffer(raw, np.uint8, 703 * 256, 2048).reshape(703, 256)
    assert ping.image.dtype == np.uint8 and ping.image.shape == (703, 256)
    assert np.array_equal(ping.image, expected)
    assert ping.image.max() > 100  # real returns, not an empty frame


def test_capture_bearing_table_is_minus_to_plus_30_deg_and_not_uniform(capture: list[bytes]) -> None:
    ping = P.decode_simple_ping(capture[0])
    deg = np.degrees(ping.bearings_rad)
    raw = np.frombuffer(capture[0], "<i2", 256, 122) / 100.0
    assert np.allclose(deg, raw, atol=1e-9)
    assert deg[0] == pytest.approx(-30.0, abs=1e-9) and deg[-1] == pytest.approx(30.0, abs=1e-9)
    steps = np.diff(deg)
    assert np.all(steps > 0)  # port to starboard
    assert steps[0] == pytest.approx(0.26, abs=1e-9) and steps[127] == pytest.approx(0.22, abs=0.011)


def test_three_ping_capture_has_consecutive_ping_ids(capture: list[bytes]) -> None:
    pings = [P.decode_simple_ping(m) for m in capture]
    assert [p.ping_id for p in pings] == [415323, 415324, 415325]
    assert all(p.n_beams == 256 and p.n_ranges == 703 for p in pings)
    assert not np.array_equal(pings[0].image, pings[1].image)


def test_capture_converts_to_a_sonar_ping_bus_message(capture: list[bytes]) -> None:
    from onboard.bus import types as msgs

    ping = P.decode_simple_ping(capture[0])
    m = P.to_sonar_ping(ping, 123_456_789, "M1200d")
    back = msgs.decode(msgs.encode(m), "oasis_msgs/msg/SonarPing")
    assert back.header.frame_id == "sonar" and msgs.stamp_ns(back) == 123_456_789
    assert back.ping_id == 415323 and back.device_id == 0x1ED4 and back.device_model == "M1200d"
    assert back.n_beams == 256 and back.n_ranges == 703 and back.bytes_per_sample == 1
    assert back.master_mode == 2 and back.range_m == 2.0 and back.gain_percent == 50.0
    assert back.range_resolution_m == pytest.approx(0.0028421889710794315)
    assert back.image.size == 703 * 256 and np.array_equal(back.image.reshape(703, 256), ping.image)
    assert back.bearings_rad.dtype == np.float32
    assert np.allclose(back.bearings_rad, ping.bearings_rad, atol=1e-6)
    assert back.row_gains.size == 0
    # M1200d high-frequency apertures: 60 deg horizontal (= the table's span), 12 deg vertical
    assert back.horizontal_aperture_rad == pytest.approx(math.radians(60.0))
    span = float(back.bearings_rad.max() - back.bearings_rad.min())
    assert span == pytest.approx(back.horizontal_aperture_rad, rel=1e-6)
    assert back.vertical_aperture_rad == pytest.approx(math.radians(12.0))


def test_model_apertures() -> None:
    lf = P.geometry("M750d", 1)
    assert lf is not None
    assert math.degrees(lf.horizontal_aperture_rad) == pytest.approx(130.0)
    assert math.degrees(lf.vertical_aperture_rad) == pytest.approx(20.0)
    assert lf.max_range_m == 120.0 and lf.frequency_hz == 750e3
    hf = P.geometry("M1200d", 2)
    assert hf is not None and math.degrees(hf.vertical_aperture_rad) == pytest.approx(12.0) and hf.max_range_m == 10.0
    assert P.geometry("MD750d", 1) == lf  # variants share the array
    assert P.geometry("M3000d", 1) is None


def test_unknown_model_takes_the_bearing_span_and_no_elevation(capture: list[bytes]) -> None:
    m = P.to_sonar_ping(P.decode_simple_ping(capture[0]), 0, "")
    assert m.horizontal_aperture_rad == pytest.approx(math.radians(60.0))
    assert math.isnan(m.vertical_aperture_rad) and m.device_model == ""


# --- fire message ---------------------------------------------------------------------------


@pytest.mark.parametrize("version", [1, 2])
@pytest.mark.parametrize("bits,gain_rows,beams,assist", [(8, False, 256, False), (16, True, 512, True)])
def test_fire_message_from_config_matches_the_spec(
    version: int, bits: int, gain_rows: bool, beams: int, assist: bool
) -> None:
    cfg = SonarConfig(
        fire_version=version,
        frequency_mode=2,
        range_m=7.5,
        gain_percent=35.0,
        gamma=200,
        ping_rate=2,
        bits=bits,
        gain_rows=gain_rows,
        beams=beams,
        gain_assist=assist,
        speed_of_sound_mps=1480.0,
        salinity_ppt=35.0,
    )
    msg = P.encode_fire(P.FireConfig.from_config(cfg), dst_device_id=0x1ED4)
    f = wire.fire_fields(msg)
    assert f["length"] == (53 if version == 1 else 89)
    assert f["oculus_id"] == 0x4F53 and f["msg_id"] == 0x15 and f["version"] == version
    assert f["payload"] == f["length"] - 16
    assert struct.unpack_from("<H", msg, 4)[0] == 0x1ED4  # dst = the sonar
    assert (f["master_mode"], f["ping_rate"], f["network_speed"], f["gamma"]) == (2, 2, 0xFF, 200)
    want = 0x01 | 0x08 | (0x02 if bits == 16 else 0) | (0x04 if gain_rows else 0) | (0x40 if beams == 512 else 0)
    want |= 0x10 if assist else 0
    assert f["flags"] == want
    assert (f["range"], f["gain"], f["sos"], f["salinity"]) == (7.5, 35.0, 1480.0, 35.0)
    if version == 2:
        assert f["ext_flags"] == 0 and f["reserved"] == (0,) * 8


def test_fire_round_trip_and_config_defaults() -> None:
    fire = P.FireConfig.from_config(SonarConfig())
    assert fire.version == 2 and fire.master_mode == 1 and fire.range_in_metres and fire.bits == 8
    head, back = P.decode_fire(P.encode_fire(fire))
    assert back == fire and head.payload_size == 73
    v1 = P.FireConfig(version=1, range_m=3.0, flags=0x49)
    assert P.decode_fire(P.encode_fire(v1))[1] == v1
    with pytest.raises(ValueError):
        P.encode_fire(P.FireConfig(gamma=300))
    with pytest.raises(P.ProtocolError):
        P.decode_fire(P.encode_fire(fire)[:60])


# --- synthetic pings: v1/v2, 8/16-bit, gain rows, 512 beams -------------------------------------


@pytest.mark.parametrize("version", [1, 2])
@pytest.mark.parametrize("bits", [8, 16])
@pytest.mark.parametrize("gain_rows", [False, True])
def test_synthetic_pings_decode(version: int, bits: int, gain_rows: bool) -> None:
    gains = np.linspace(0.5, 3.0, 12).astype("<f4") if gain_rows else None
    msg, image, bearings = wire.simple_ping(
        version=version, bits=bits, gain_rows=gain_rows, gains=gains, n_beams=16, n_ranges=12, ping_id=99
    )
    ping = P.decode_simple_ping(msg)
    assert ping.version == version and ping.ping_id == 99
    assert ping.image.shape == (12, 16) and ping.image.dtype == (np.uint8 if bits == 8 else np.uint16)
    assert np.array_equal(ping.image, image)
    assert np.allclose(np.degrees(ping.bearings_rad), bearings / 100.0)
    assert ping.layout.gain_rows == gain_rows
    if gain_rows:
        assert ping.row_gains is not None and np.allclose(ping.row_gains, gains)
    else:
        assert ping.row_gains is None
    if version == 2:
        assert (ping.heading_deg, ping.pitch_deg, ping.roll_deg) == (90.0, 1.0, -2.0)
        assert ping.ping_start_time == 12.5
    else:
        assert math.isnan(ping.heading_deg)
    m = P.to_sonar_ping(ping, 5, "M750d")
    assert m.bytes_per_sample == bits // 8 and m.image.size == 12 * 16 * bits // 8
    assert np.array_equal(np.frombuffer(m.image.tobytes(), "<u2" if bits == 16 else np.uint8).reshape(12, 16), image)
    assert m.row_gains.size == (12 if gain_rows else 0)
    assert m.horizontal_aperture_rad == pytest.approx(math.radians(130.0))  # M750d LF


def test_integer_row_gains_are_read_as_integers() -> None:
    gains = np.arange(100, 112, dtype="<u4")  # as ENSTA reads them: u32
    msg, _, _ = wire.simple_ping(gain_rows=True, gains=gains, n_ranges=12)
    ping = P.decode_simple_ping(msg)
    assert ping.row_gains is not None and np.array_equal(ping.row_gains, gains.astype(np.float32))


def test_512_beams() -> None:
    msg, image, _ = wire.simple_ping(n_beams=512, n_ranges=4, bits=16)
    ping = P.decode_simple_ping(msg)
    assert ping.n_beams == 512 and np.array_equal(ping.image, image)


@pytest.mark.parametrize(
    "field_offset,value,what",
    [
        (198, 1, "messageSize"),  # v2 messageSize != 16 + payloadSize
        (190, 50, "imageOffset"),  # overlaps the bearing table
        (194, 7, "imageSize"),  # not a whole number of rows
        (161, 9, "dataSize"),
    ],
)
def test_inconsistent_layouts_are_rejected(field_offset: int, value: int, what: str) -> None:
    msg = bytearray(wire.simple_ping(version=2)[0])
    if what == "dataSize":
        msg[field_offset] = value
    else:
        struct.pack_into("<I", msg, field_offset, value)
    with pytest.raises(P.ProtocolError):
        P.decode_simple_ping(bytes(msg))


def test_truncated_ping_is_rejected(capture: list[bytes]) -> None:
    with pytest.raises(P.ProtocolError, match="truncated"):
        P.decode_simple_ping(capture[0][:-1])
    with pytest.raises(P.ProtocolError):
        P.decode_simple_ping(capture[0][:100])


# --- status ---------------------------------------------------------------------------------


def test_status_datagram_decodes() -> None:
    dg = wire.status_datagram(
        device_id=0x1ED4,
        part_number=1032,
        ip="192.168.2.4",
        status=0x4003,
        temperatures=(20.0, 21.0, 22.0, 23.0, 24.0, 25.0, 26.0, 27.0),
        pressure=1.25,
    )
    assert len(dg) == P.STATUS_SIZE == 142
    s = P.decode_status(dg)
    assert s.device_id == 0x1ED4 and s.device_type == 1 and s.part_number == 1032 and s.model == "M750d"
    assert s.ip_address == "192.168.2.4" and s.ip_mask == "255.255.255.0" and s.connected_ip == "127.0.0.1"
    assert s.mac_address == "00:11:22:33:44:55"
    assert s.temperatures_c == (20.0, 21.0, 22.0, 23.0, 24.0, 25.0, 26.0, 27.0) and s.pressure_bar == 1.25
    assert s.master_status == 3 and s.high_temperature and not s.over_temperature_shutdown
    assert s.version_info[0] == 0x01020003
    assert P.decode_status(P.encode_status(device_id=5, part_number=1042, ip_address="10.0.0.9")).model == "M1200d"


def test_status_of_wrong_length_or_id_is_rejected() -> None:
    dg = wire.status_datagram()
    with pytest.raises(P.ProtocolError):
        P.decode_status(dg[:-1])
    with pytest.raises(P.ProtocolError):
        P.decode_status(b"\x00\x00" + dg[2:])
