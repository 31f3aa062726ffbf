"""Test-side PD0 ensemble builder, packed from the docs/protocols.md 2.3 tables (independent of drivers.dvl.pd0)."""

from __future__ import annotations

import struct

DATA_DIR = "pd0_teledyne_dolfyn"


def ensemble(
    *,
    coord_transform: int = 0x08 | 0x04,
    system_config: int = 0x424A,
    bt_velocities_mm_s=(100, 200, -30, 5),
    bt_ranges_cm=(150, 152, 149, 151),
    ensemble_number: int = 7,
    with_bottom_track: bool = True,
) -> bytes:
    """One ensemble: fixed leader, variable leader and (optionally) bottom track.

    Default system config 0x424A: 300 kHz, convex, head attached, down, 30 deg, 4-beam Janus.
    Default coordinate transform 0x0C: instrument coordinates, tilts used.
    """
    fixed = bytearray(59)
    struct.pack_into("<H", fixed, 0, 0x0000)
    fixed[2], fixed[3] = 51, 40
    struct.pack_into("<H", fixed, 4, system_config)
    fixed[8], fixed[9] = 4, 1  # beams, cells
    struct.pack_into("<HHH", fixed, 10, 1, 100, 50)  # pings, cell 1 m, blank 0.5 m
    fixed[25] = coord_transform
    struct.pack_into("<H", fixed, 32, 120)
    var = bytearray(65)
    struct.pack_into("<H", var, 0, 0x0080)
    struct.pack_into("<H", var, 2, ensemble_number)
    var[4:11] = bytes([24, 5, 17, 12, 30, 45, 50])
    struct.pack_into("<HHHHhhHh", var, 12, 0, 1500, 123, 9000, -150, 250, 35, 1234)
    struct.pack_into("<I", var, 48, 101325)
    blocks = [bytes(fixed), bytes(var)]
    if with_bottom_track:
        bt = bytearray(81)
        struct.pack_into("<H", bt, 0, 0x0600)
        struct.pack_into("<H", bt, 2, 1)
        struct.pack_into("<4H", bt, 16, *bt_ranges_cm)
        struct.pack_into("<4h", bt, 24, *bt_velocities_mm_s)
        bt[32:36] = bytes([200, 201, 202, 203])
        bt[40:44] = bytes([100, 100, 100, 100])
        blocks.append(bytes(bt))
    n = len(blocks)
    head_len = 6 + 2 * n
    offsets = []
    pos = head_len
    for b in blocks:
        offsets.append(pos)
        pos += len(b)
    size = pos
    head = bytes([0x7F, 0x7F]) + struct.pack("<H", size) + bytes([0, n]) + struct.pack(f"<{n}H", *offsets)
    body = head + b"".join(blocks)
    return body + struct.pack("<H", sum(body) & 0xFFFF)


def split_file(data: bytes) -> tuple[list[bytes], bytes]:
    """Walk a PD0 file by its own length fields: (complete ensembles, truncated tail)."""
    out = []
    pos = 0
    while pos + 4 <= len(data):
        assert data[pos : pos + 2] == b"\x7f\x7f", pos
        size = struct.unpack_from("<H", data, pos + 2)[0]
        if pos + size + 2 > len(data):
            return out, data[pos:]
        out.append(data[pos : pos + size + 2])
        pos += size + 2
    return out, data[pos:]
