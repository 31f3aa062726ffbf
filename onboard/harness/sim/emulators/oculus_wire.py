"""Oculus M-series wire format, sonar side: status datagrams, simple ping results v1/v2, dummies,
and parsing of the simple-fire messages a client sends (docs/protocols.md section 1).

Written independently of ``drivers/oculus`` (the driver decodes what this encodes; the tests
check both against the real liboculus capture). All structures are packed little-endian.

Framing rules reproduced from the capture: ``messageSize = 16 + payloadSize``; the bearing table
(int16, 0.01 deg) follows the fixed part (122 bytes v1, 202 bytes v2); the image starts at
``imageOffset``, the first multiple of 2048 at or after the end of the table (2048 for 256 and 512
beams in both versions, as in the capture), the gap is padding; ``imageSize = nRanges *
(nBeams * bytesPerSample + 4 if gain rows)``; ``messageSize = imageOffset + imageSize``.
"""

from __future__ import annotations

import socket
import struct
from dataclasses import dataclass

import numpy as np

OCULUS_ID = 0x4F53
MSG_SIMPLE_FIRE = 0x15
MSG_PING_RESULT = 0x22
MSG_SIMPLE_PING_RESULT = 0x23
MSG_USER_CONFIG = 0x55
MSG_DUMMY = 0xFF
MSG_STATUS = 0x0001  # not named in Oculus.h; identified by port and length

HEADER = struct.Struct("<HHHHHIH")  # 16
FIRE_V1 = struct.Struct("<BBBBBdddd")  # 37 after the header
FIRE_V2_TAIL = struct.Struct("<I8I")  # extFlags + reserved[8], 36
PING_V1_TAIL = struct.Struct("<IIddddIBdHHIII")  # 69 after the 53-byte fire echo
PING_V2_TAIL = struct.Struct("<IIddddddddBdHH4IIII")  # 113 after the 89-byte fire echo
STATUS_BODY = struct.Struct("<IHHI6I4s4s4s6B8dd")  # 126 after the header
STATUS_SIZE = HEADER.size + STATUS_BODY.size  # 142
IMAGE_ALIGN = 2048

FLAG_RANGE_METRES = 0x01
FLAG_16BIT = 0x02
FLAG_GAIN_ROWS = 0x04
FLAG_SIMPLE = 0x08
FLAG_GAIN_ASSIST = 0x10
FLAG_512_BEAMS = 0x40


def header(src: int, dst: int, msg_id: int, version: int, payload: int) -> bytes:
    return HEADER.pack(OCULUS_ID, src, dst, msg_id, version, payload, 0)


@dataclass
class FireRequest:
    """A simple-fire message as the sonar reads it."""

    version: int  # header msgVersion (0/1 -> v1 layout, 2 -> v2)
    master_mode: int
    ping_rate: int
    network_speed: int
    gamma: int
    flags: int
    range_value: float  # metres when FLAG_RANGE_METRES, else percent
    gain_percent: float
    speed_of_sound: float
    salinity: float
    ext_flags: int = 0

    @property
    def bits(self) -> int:
        return 16 if self.flags & FLAG_16BIT else 8

    @property
    def beams(self) -> int:
        return 512 if self.flags & FLAG_512_BEAMS else 256

    @property
    def gain_rows(self) -> bool:
        return bool(self.flags & FLAG_GAIN_ROWS)

    def body_v1(self) -> bytes:
        return FIRE_V1.pack(
            self.master_mode,
            self.ping_rate,
            self.network_speed,
            self.gamma,
            self.flags,
            self.range_value,
            self.gain_percent,
            self.speed_of_sound,
            self.salinity,
        )


def fire_body_size(version: int) -> int:
    """Bytes after the header of a fire message of this version."""
    return FIRE_V1.size + (FIRE_V2_TAIL.size if version == 2 else 0)


def parse_fire(version: int, body: bytes) -> FireRequest:
    """Parse the bytes after the header of a simple-fire message (``len(body) >= fire_body_size``)."""
    mm, rate, net, gamma, flags, rng, gain, sos, sal = FIRE_V1.unpack_from(body, 0)
    ext = 0
    if version == 2:
        ext = FIRE_V2_TAIL.unpack_from(body, FIRE_V1.size)[0]
    return FireRequest(version, mm, rate, net, gamma, flags, rng, gain, sos, sal, ext)


def bearing_table_bytes(cdeg: np.ndarray) -> bytes:
    return np.asarray(cdeg, dtype="<i2").tobytes()


def image_offset(version: int, n_beams: int) -> int:
    fixed = 122 if version != 2 else 202
    end = fixed + 2 * n_beams
    return -(-end // IMAGE_ALIGN) * IMAGE_ALIGN


def image_bytes(image: np.ndarray, row_gains: np.ndarray | None) -> bytes:
    """Range-major samples (uint8 or uint16 LE), each row prefixed by its float32 gain when given."""
    data = np.ascontiguousarray(image.astype("<u2") if image.dtype == np.uint16 else image.astype(np.uint8))
    if row_gains is None:
        return data.tobytes()
    n_r = data.shape[0]
    rows = data.view(np.uint8).reshape(n_r, -1)
    g = np.asarray(row_gains, dtype="<f4").reshape(n_r, 1).view(np.uint8)
    return np.concatenate([g, rows], axis=1).tobytes()


@dataclass
class PingInfo:
    """What the sonar reports about one ping besides the image."""

    ping_id: int
    frequency_hz: float
    temperature_c: float
    pressure_bar: float
    speed_of_sound_used: float
    ping_start_time_s: float
    range_resolution_m: float
    heading_deg: float = 0.0
    pitch_deg: float = 0.0
    roll_deg: float = 0.0
    status: int = 0


def simple_ping_result(
    fire: FireRequest,
    info: PingInfo,
    bearings_cdeg: np.ndarray,
    image: np.ndarray,
    row_gains: np.ndarray | None,
    src_device: int,
    echo_gain: float,
    echo_range: float,
) -> bytes:
    """An ``OculusSimplePingResult`` (v1) or ``OculusSimplePingResult2`` (v2) message."""
    n_r, n_b = image.shape
    data_size = 1 if image.dtype == np.uint16 else 0
    img = image_bytes(image, row_gains)
    version = 2 if fire.version == 2 else fire.version
    off = image_offset(version, n_b)
    total = off + len(img)
    hdr = header(src_device, 0, MSG_SIMPLE_PING_RESULT, version, total - HEADER.size)
    echo = FIRE_V1.pack(
        fire.master_mode,
        fire.ping_rate,
        fire.network_speed,
        fire.gamma,
        fire.flags,
        echo_range,
        echo_gain,
        fire.speed_of_sound,
        fire.salinity,
    )
    if version == 2:
        echo += FIRE_V2_TAIL.pack(fire.ext_flags, *([0] * 8))
        tail = PING_V2_TAIL.pack(
            info.ping_id,
            info.status,
            info.frequency_hz,
            info.temperature_c,
            info.pressure_bar,
            info.heading_deg,
            info.pitch_deg,
            info.roll_deg,
            info.speed_of_sound_used,
            info.ping_start_time_s,
            data_size,
            info.range_resolution_m,
            n_r,
            n_b,
            0,
            0,
            0,
            0,
            off,
            len(img),
            total,
        )
    else:
        tail = PING_V1_TAIL.pack(
            info.ping_id,
            info.status,
            info.frequency_hz,
            info.temperature_c,
            info.pressure_bar,
            info.speed_of_sound_used,
            int(info.ping_start_time_s * 1000) & 0xFFFFFFFF,
            data_size,
            info.range_resolution_m,
            n_r,
            n_b,
            off,
            len(img),
            total,
        )
    fixed = hdr + echo + tail
    table = bearing_table_bytes(bearings_cdeg)
    pad = off - len(fixed) - len(table)
    out = b"".join((fixed, table, bytes(pad), img))
    assert len(out) == total
    return out


def dummy(src_device: int) -> bytes:
    """``messageDummy`` keep-alive (header only)."""
    return header(src_device, 0, MSG_DUMMY, 0, 0)


@dataclass
class StatusInfo:
    device_id: int
    part_number: int
    ip: str = "127.0.0.1"
    mask: str = "255.0.0.0"
    connected_ip: str = "0.0.0.0"
    mac: tuple[int, int, int, int, int, int] = (0x00, 0x1C, 0x5A, 0x00, 0x1E, 0xD4)
    temperatures_c: tuple[float, ...] = (24.0,) * 8
    pressure_bar: float = 1.2
    status: int = 3  # main run
    versions: tuple[int, int, int, int, int, int] = (0x02010007, 20230501, 0x02010007, 20230501, 0x00010003, 20230501)


def status_message(info: StatusInfo) -> bytes:
    """A 142-byte ``OculusStatusMsg`` (UDP 52102)."""
    body = STATUS_BODY.pack(
        info.device_id,
        1,
        info.part_number,
        info.status,
        *info.versions,
        socket.inet_aton(info.ip),
        socket.inet_aton(info.mask),
        socket.inet_aton(info.connected_ip),
        *info.mac,
        *(list(info.temperatures_c) + [0.0] * 8)[:8],
        info.pressure_bar,
    )
    msg = header(info.device_id & 0xFFFF, 0, MSG_STATUS, 0, STATUS_BODY.size) + body
    assert len(msg) == STATUS_SIZE
    return msg
