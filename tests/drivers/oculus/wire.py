"""Test-side Oculus wire code, written independently of drivers.oculus.protocol.

Each message is packed field by field from docs/protocols.md section 1 tables, so the driver's
decoder is checked against a second reading of the spec rather than against itself.
"""

from __future__ import annotations

import socket
import struct
from pathlib import Path

import numpy as np

CAPTURE_DIR = "oculus_liboculus_raw"


def capture_messages(shared_data: Path) -> list[bytes]:
    """The three real simple ping results of the liboculus capture, split by their own sizes."""
    raw = (shared_data / CAPTURE_DIR / "three_pings_8bit.raw").read_bytes()
    out = []
    pos = 0
    while pos < len(raw):
        payload = int.from_bytes(raw[pos + 10 : pos + 14], "little")
        out.append(raw[pos : pos + 16 + payload])
        pos += 16 + payload
    return out


def header(msg_id: int, version: int, payload: int, src: int = 0, dst: int = 0) -> bytes:
    return (
        struct.pack("<H", 0x4F53)
        + struct.pack("<H", src)
        + struct.pack("<H", dst)
        + struct.pack("<H", msg_id)
        + struct.pack("<H", version)
        + struct.pack("<I", payload)
        + struct.pack("<H", 0)
    )


def fire_fields(message: bytes) -> dict:
    """Read a simple-fire message (v1 53 B or v2 89 B) field by field."""
    out = {
        "oculus_id": struct.unpack_from("<H", message, 0)[0],
        "msg_id": struct.unpack_from("<H", message, 6)[0],
        "version": struct.unpack_from("<H", message, 8)[0],
        "payload": struct.unpack_from("<I", message, 10)[0],
        "master_mode": message[16],
        "ping_rate": message[17],
        "network_speed": message[18],
        "gamma": message[19],
        "flags": message[20],
        "range": struct.unpack_from("<d", message, 21)[0],
        "gain": struct.unpack_from("<d", message, 29)[0],
        "sos": struct.unpack_from("<d", message, 37)[0],
        "salinity": struct.unpack_from("<d", message, 45)[0],
        "length": len(message),
    }
    if len(message) >= 89:
        out["ext_flags"] = struct.unpack_from("<I", message, 53)[0]
        out["reserved"] = struct.unpack_from("<8I", message, 57)
    return out


def dummy(src: int = 0x1ED4) -> bytes:
    return header(0xFF, 0, 0, src)


def status_datagram(
    *,
    device_id: int = 0x1ED4,
    part_number: int = 1042,
    ip: str = "127.0.0.1",
    status: int = 3,
    temperatures: tuple[float, ...] = (21.5,) * 8,
    pressure: float = 1.01,
) -> bytes:
    body = (
        struct.pack("<I", device_id)
        + struct.pack("<H", 1)
        + struct.pack("<H", part_number)
        + struct.pack("<I", status)
        + struct.pack("<6I", 0x01020003, 20200101, 0x01020004, 20200102, 7, 20200103)
        + socket.inet_aton(ip)
        + socket.inet_aton("255.255.255.0")
        + socket.inet_aton("127.0.0.1")
        + bytes([0x00, 0x11, 0x22, 0x33, 0x44, 0x55])
        + struct.pack("<8d", *temperatures)
        + struct.pack("<d", pressure)
    )
    assert len(body) == 126
    return header(0, 0, len(body), device_id & 0xFFFF) + body


def simple_ping(
    *,
    version: int = 2,
    n_beams: int = 16,
    n_ranges: int = 12,
    bits: int = 8,
    gain_rows: bool = False,
    gains: np.ndarray | None = None,
    ping_id: int = 7,
    resolution: float = 0.01,
    range_m: float = 1.2,
    master_mode: int = 1,
    src: int = 0x1ED4,
    image: np.ndarray | None = None,
    gap: int = 6,
    seed: int = 0,
) -> tuple[bytes, np.ndarray, np.ndarray]:
    """A simple ping result; returns (message, image (n_ranges, n_beams), bearings in 0.01 deg)."""
    rng = np.random.default_rng(seed)
    bps = bits // 8
    dtype = np.uint8 if bits == 8 else np.dtype("<u2")
    if image is None:
        image = rng.integers(0, 2**bits, size=(n_ranges, n_beams)).astype(dtype)
    bearings = np.round(np.linspace(-6500, 6500, n_beams)).astype("<i2")
    flags = 0x01 | 0x08 | (0x02 if bits == 16 else 0) | (0x04 if gain_rows else 0) | (0x40 if n_beams == 512 else 0)
    fire_body = bytes([master_mode, 0, 0xFF, 127, flags]) + struct.pack("<4d", range_m, 50.0, 1500.0, 35.0)
    if version == 2:
        fire_body += struct.pack("<I", 0) + bytes(32)
        fixed = 202
    else:
        fixed = 122
    image_offset = fixed + 2 * n_beams + gap
    stride = n_beams * bps + (4 if gain_rows else 0)
    image_size = n_ranges * stride
    message_size = image_offset + image_size
    data_size = 0 if bits == 8 else 1
    if version == 2:
        tail = (
            struct.pack("<II", ping_id, 0)
            + struct.pack("<8d", 1.2e6, 18.0, 1.5, 90.0, 1.0, -2.0, 1499.0, 12.5)
            + bytes([data_size])
            + struct.pack("<d", resolution)
            + struct.pack("<HH", n_ranges, n_beams)
            + bytes(16)
            + struct.pack("<III", image_offset, image_size, message_size)
        )
    else:
        tail = (
            struct.pack("<II", ping_id, 0)
            + struct.pack("<4d", 1.2e6, 18.0, 1.5, 1499.0)
            + struct.pack("<I", 99)
            + bytes([data_size])
            + struct.pack("<d", resolution)
            + struct.pack("<HH", n_ranges, n_beams)
            + struct.pack("<III", image_offset, image_size, message_size)
        )
    head = header(0x23, version, message_size - 16, src)
    rows = []
    for r in range(n_ranges):
        row = b""
        if gain_rows:
            g = gains[r] if gains is not None else np.float32(1.0 + r)
            row += np.asarray(g).tobytes()
        row += np.ascontiguousarray(image[r]).astype(dtype).tobytes()
        rows.append(row)
    msg = head + fire_body + tail + bearings.tobytes() + bytes(gap) + b"".join(rows)
    assert len(msg) == message_size, (len(msg), message_size)
    return msg, image, bearings
