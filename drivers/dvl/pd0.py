"""Teledyne RDI PD0 binary ensembles (docs/protocols.md 2.3): framing, checksum, decoding, bottom track.

An ensemble is ``7F 7F``, ``num_bytes`` (u16, checksum excluded), a spare byte, the number of
data types N, N u16 offsets from the ensemble start, the data types (each opening with a
u16 id), then a u16 checksum = sum of bytes ``[0, num_bytes)`` mod 65536. Decoded here:
fixed leader (0x0000), variable leader (0x0080), velocity (0x0100), correlation (0x0200),
echo intensity (0x0300), percent good (0x0400) and bottom track (0x0600); other ids (VmDas
navigation 0x2000/0x3000 ...) are listed but not decoded.

Frames and signs (bottom track):

- The velocity slots hold what the fixed leader's coordinate transform (EX) says: beam 1-4
  along-beam velocities, instrument X/Y/Z/error, ship starboard/forward/up/error, or earth
  east/north/up/error; -32768 = bad. RDI bottom-track velocities are the velocity of the
  *bottom relative to the instrument* (zduguid/dvl-nav and other processors negate them to
  get the vehicle's velocity), so :func:`bottom_track_solution` negates.
- Beam to instrument (RDI Janus, 4 beams at angle θ from the axis, c = +1 convex / -1
  concave; e.g. modscripps/mADCP beam2inst.m): a = 1/(2 sin θ), b = 1/(4 cos θ), d = a/√2;
  X = c·a·(b1 − b2), Y = c·a·(b4 − b3), Z = b·(b1 + b2 + b3 + b4), E = d·(b1 + b2 − b3 − b4).
  With exactly one bad beam the 3-beam solution sets E = 0 and solves for the missing beam.
- RDI's instrument frame has +Y toward beam 3, +X toward beam 2 (from beam 1), +Z out of
  the transducer face's back (up for a down-looking unit) **(inference from the Janus
  signs; check on your unit)**. This module's ``dvl`` frame is that frame turned into FRD
  with beam 3 forward: ``x = Y, y = X, z = -Z``, a fixed proper rotation, so
  ``frames.body_T_dvl`` describes the mounting as for any other DVL. Ship coordinates map
  the same way (forward, starboard, -up); they are levelled when the unit used its tilts.
- Earth coordinates are not converted (the heading would have to be undone): configure the
  DVL for beam, instrument or ship output (EX command).
"""

from __future__ import annotations

import math
import struct
from collections import deque
from dataclasses import dataclass, field

import numpy as np

SYNC = b"\x7f\x7f"
BAD_VELOCITY = -32768
MAX_DATA_TYPES = 64

ID_FIXED_LEADER = 0x0000
ID_VARIABLE_LEADER = 0x0080
ID_VELOCITY = 0x0100
ID_CORRELATION = 0x0200
ID_ECHO_INTENSITY = 0x0300
ID_PERCENT_GOOD = 0x0400
ID_BOTTOM_TRACK = 0x0600

COORDINATE_FRAMES = ("beam", "instrument", "ship", "earth")
_FREQUENCIES_KHZ = (75, 150, 300, 600, 1200, 2400, 38, None)
_BEAM_ANGLES_DEG = (15.0, 20.0, 30.0, None)


class Pd0Error(ValueError):
    """Bytes that are not a valid PD0 ensemble."""


def checksum(data: bytes | bytearray | memoryview) -> int:
    """PD0 checksum: sum of the bytes modulo 65536."""
    return int(np.frombuffer(data, dtype=np.uint8).sum(dtype=np.uint64)) & 0xFFFF


# --- blocks -----------------------------------------------------------------------------------


@dataclass(frozen=True)
class SystemConfig:
    """Fixed-leader system configuration word (frequency, beam geometry, orientation)."""

    raw: int

    @property
    def frequency_khz(self) -> int | None:
        return _FREQUENCIES_KHZ[self.raw & 0x07]

    @property
    def convex(self) -> bool:
        return bool(self.raw & 0x08)

    @property
    def up_facing(self) -> bool:
        return bool(self.raw & 0x80)

    @property
    def beam_angle_deg(self) -> float | None:
        return _BEAM_ANGLES_DEG[(self.raw >> 8) & 0x03]


@dataclass(frozen=True)
class FixedLeader:
    firmware_version: int
    firmware_revision: int
    system: SystemConfig
    n_beams: int
    n_cells: int
    pings_per_ensemble: int
    cell_size_m: float
    blank_m: float
    coord_transform: int
    heading_alignment_deg: float
    heading_bias_deg: float
    bin1_distance_m: float

    @property
    def coordinate_frame(self) -> str:
        """ "beam", "instrument", "ship" or "earth" (EX bits 4-3)."""
        return COORDINATE_FRAMES[(self.coord_transform >> 3) & 0x03]

    @property
    def tilts_used(self) -> bool:
        return bool(self.coord_transform & 0x04)

    @property
    def three_beam_allowed(self) -> bool:
        return bool(self.coord_transform & 0x02)


@dataclass(frozen=True)
class VariableLeader:
    ensemble_number: int  # with the rollover byte: number + 65536 * rollover
    rtc: tuple[int, ...]  # year (2 digits), month, day, hour, minute, second, hundredths
    bit_result: int
    speed_of_sound_mps: float
    depth_m: float
    heading_deg: float
    pitch_deg: float
    roll_deg: float
    salinity_ppt: float
    temperature_c: float
    pressure_pa: float | None = None  # where the block is long enough (decapascal on the wire)


@dataclass(frozen=True)
class BottomTrack:
    """Bottom-track block: per-beam slots in the ensemble's coordinate frame.

    ``velocities_mps`` (4,) NaN where bad; ``ranges_m`` (4,) NaN where no detection (RDI
    reports the vertical range per beam).
    """

    pings_per_ensemble: int
    ranges_m: np.ndarray
    velocities_mps: np.ndarray
    correlation: np.ndarray
    amplitude: np.ndarray
    percent_good: np.ndarray
    rssi: np.ndarray | None = None


@dataclass
class Ensemble:
    """One decoded ensemble. Profile arrays are (n_cells, n_beams); velocities m/s, NaN bad."""

    size: int
    data_ids: tuple[int, ...]
    fixed: FixedLeader
    variable: VariableLeader | None = None
    velocity_mps: np.ndarray | None = None
    correlation: np.ndarray | None = None
    echo_intensity: np.ndarray | None = None
    percent_good: np.ndarray | None = None
    bottom_track: BottomTrack | None = None
    unknown_ids: tuple[int, ...] = field(default=())


def _fixed_leader(b: memoryview) -> FixedLeader:
    if len(b) < 36:
        raise Pd0Error(f"fixed leader of {len(b)} bytes is too short")
    u16 = lambda o: struct.unpack_from("<H", b, o)[0]  # noqa: E731
    i16 = lambda o: struct.unpack_from("<h", b, o)[0]  # noqa: E731
    n_beams, n_cells = b[8], b[9]
    if not 1 <= n_beams <= 8:
        raise Pd0Error(f"fixed leader says {n_beams} beams")
    return FixedLeader(
        b[2],
        b[3],
        SystemConfig(u16(4)),
        n_beams,
        n_cells,
        u16(10),
        u16(12) * 0.01,
        u16(14) * 0.01,
        b[25],
        i16(26) * 0.01,
        i16(28) * 0.01,
        u16(32) * 0.01,
    )


def _variable_leader(b: memoryview) -> VariableLeader:
    if len(b) < 28:
        raise Pd0Error(f"variable leader of {len(b)} bytes is too short")
    u16 = lambda o: struct.unpack_from("<H", b, o)[0]  # noqa: E731
    i16 = lambda o: struct.unpack_from("<h", b, o)[0]  # noqa: E731
    pressure = struct.unpack_from("<I", b, 48)[0] * 10.0 if len(b) >= 52 else None
    return VariableLeader(
        u16(2) + 65536 * b[11],
        tuple(b[4:11]),
        u16(12),
        float(u16(14)),
        u16(16) * 0.1,
        u16(18) * 0.01,
        i16(20) * 0.01,
        i16(22) * 0.01,
        float(i16(24)),
        i16(26) * 0.01,
        pressure,
    )


def _profile(b: memoryview, n_cells: int, n_beams: int, dtype: str, what: str) -> np.ndarray:
    itemsize = np.dtype(dtype).itemsize
    need = 2 + n_cells * n_beams * itemsize
    if len(b) < need:
        raise Pd0Error(f"{what} block of {len(b)} bytes, need {need} for {n_cells} cells x {n_beams} beams")
    return np.frombuffer(b, dtype=dtype, count=n_cells * n_beams, offset=2).reshape(n_cells, n_beams).copy()


def _velocities(raw: np.ndarray) -> np.ndarray:
    v = raw.astype(np.float64) * 1e-3
    v[raw == BAD_VELOCITY] = np.nan
    return v


def _bottom_track(b: memoryview) -> BottomTrack:
    if len(b) < 44:
        raise Pd0Error(f"bottom-track block of {len(b)} bytes is too short")
    ranges_cm = np.array(struct.unpack_from("<4H", b, 16), dtype=np.float64)
    if len(b) >= 81:
        ranges_cm += np.array(b[77:81], dtype=np.float64) * 65536.0
    ranges = ranges_cm * 0.01
    ranges[ranges_cm == 0] = np.nan
    vel = _velocities(np.array(struct.unpack_from("<4h", b, 24), dtype=np.int16))
    rssi = np.array(b[72:76], dtype=np.uint8) if len(b) >= 76 else None
    return BottomTrack(
        struct.unpack_from("<H", b, 2)[0],
        ranges,
        vel,
        np.array(b[32:36], dtype=np.uint8),
        np.array(b[36:40], dtype=np.uint8),
        np.array(b[40:44], dtype=np.uint8),
        rssi,
    )


def parse_ensemble(raw: bytes | bytearray | memoryview, verify_checksum: bool = True) -> Ensemble:
    """Decode one ensemble (header through checksum). Raises :class:`Pd0Error`."""
    buf = memoryview(bytes(raw))
    if len(buf) < 8 or buf[:2] != SYNC:
        raise Pd0Error("no 7F7F header")
    size = struct.unpack_from("<H", buf, 2)[0]
    n_types = buf[5]
    if len(buf) < size + (2 if verify_checksum else 0):
        raise Pd0Error(f"ensemble truncated: {len(buf)} bytes of {size + 2}")
    if verify_checksum:
        want = struct.unpack_from("<H", buf, size)[0]
        got = checksum(buf[:size])
        if want != got:
            raise Pd0Error(f"checksum 0x{got:04x} != 0x{want:04x}")
    offsets = _offsets(buf, size, n_types)
    ends = list(offsets[1:]) + [size]
    blocks: dict[int, memoryview] = {}
    ids = []
    for off, end in zip(offsets, ends):
        block_id = struct.unpack_from("<H", buf, off)[0]
        ids.append(block_id)
        blocks.setdefault(block_id, buf[off:end])
    if ID_FIXED_LEADER not in blocks:
        raise Pd0Error("no fixed leader")
    fixed = _fixed_leader(blocks[ID_FIXED_LEADER])
    ens = Ensemble(size + 2, tuple(ids), fixed)
    nc, nb = fixed.n_cells, fixed.n_beams
    known = {
        ID_FIXED_LEADER,
        ID_VARIABLE_LEADER,
        ID_VELOCITY,
        ID_CORRELATION,
        ID_ECHO_INTENSITY,
        ID_PERCENT_GOOD,
        ID_BOTTOM_TRACK,
    }
    if ID_VARIABLE_LEADER in blocks:
        ens.variable = _variable_leader(blocks[ID_VARIABLE_LEADER])
    if ID_VELOCITY in blocks:
        ens.velocity_mps = _velocities(_profile(blocks[ID_VELOCITY], nc, nb, "<i2", "velocity"))
    if ID_CORRELATION in blocks:
        ens.correlation = _profile(blocks[ID_CORRELATION], nc, nb, "u1", "correlation")
    if ID_ECHO_INTENSITY in blocks:
        ens.echo_intensity = _profile(blocks[ID_ECHO_INTENSITY], nc, nb, "u1", "echo intensity")
    if ID_PERCENT_GOOD in blocks:
        ens.percent_good = _profile(blocks[ID_PERCENT_GOOD], nc, nb, "u1", "percent good")
    if ID_BOTTOM_TRACK in blocks:
        ens.bottom_track = _bottom_track(blocks[ID_BOTTOM_TRACK])
    ens.unknown_ids = tuple(i for i in ids if i not in known)
    return ens


def _offsets(buf: memoryview | bytes | bytearray, size: int, n_types: int) -> tuple[int, ...]:
    """The data-type offsets, checked: increasing, after the offset table, inside the ensemble."""
    if not 1 <= n_types <= MAX_DATA_TYPES:
        raise Pd0Error(f"{n_types} data types")
    table_end = 6 + 2 * n_types
    if size < table_end + 2 or len(buf) < table_end:
        raise Pd0Error(f"ensemble of {size} bytes cannot hold {n_types} data types")
    offsets = struct.unpack_from(f"<{n_types}H", buf, 6)
    if offsets[0] < table_end or any(b <= a for a, b in zip(offsets, offsets[1:])) or offsets[-1] + 2 > size:
        raise Pd0Error(f"bad data-type offsets {offsets} for an ensemble of {size} bytes")
    return offsets


# --- coordinate transforms --------------------------------------------------------------------


def janus_beam_to_instrument(beams: np.ndarray, beam_angle_deg: float, convex: bool = True) -> np.ndarray:
    """RDI 4-beam Janus transform: beam velocities (4,) -> instrument (X, Y, Z, error).

    NaN beams: with one missing, the 3-beam solution (error forced to 0); with more, all NaN.
    """
    b = np.asarray(beams, dtype=float).reshape(4).copy()
    th = math.radians(beam_angle_deg)
    c = 1.0 if convex else -1.0
    a, bb = 1.0 / (2.0 * math.sin(th)), 1.0 / (4.0 * math.cos(th))
    d = a / math.sqrt(2.0)
    bad = np.isnan(b)
    if bad.sum() > 1:
        return np.full(4, np.nan)
    if bad.sum() == 1:  # E = 0  <=>  b1 + b2 = b3 + b4
        i = int(np.flatnonzero(bad)[0])
        b[i] = 0.0
        s12, s34 = b[0] + b[1], b[2] + b[3]
        b[i] = (s34 - s12) if i < 2 else (s12 - s34)
    return np.array([c * a * (b[0] - b[1]), c * a * (b[3] - b[2]), bb * b.sum(), d * (b[0] + b[1] - b[2] - b[3])])


#: RDI instrument/ship (X=starboard-ish, Y=forward, Z=up) -> this module's FRD ``dvl`` frame.
RDI_TO_FRD = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])


@dataclass(frozen=True)
class BottomTrackSolution:
    """Vehicle velocity over the bottom in the FRD ``dvl`` frame (m/s), or why there is none."""

    velocity: np.ndarray
    error_mps: float
    valid: bool
    altitude_m: float
    frame: str
    reason: str = ""


def bottom_track_solution(ens: Ensemble) -> BottomTrackSolution | None:
    """The bottom-track velocity of an ensemble, or None when it has no bottom-track block."""
    bt = ens.bottom_track
    if bt is None:
        return None
    frame = ens.fixed.coordinate_frame
    slots = bt.velocities_mps[:4]
    ranges = bt.ranges_m[np.isfinite(bt.ranges_m)]
    altitude = float(np.mean(ranges)) if ranges.size >= 3 else math.nan
    nan3 = np.full(3, np.nan)
    if frame == "earth":
        return BottomTrackSolution(nan3, math.nan, False, altitude, frame, "earth coordinates are not converted")
    if frame == "beam":
        angle = ens.fixed.system.beam_angle_deg
        if angle is None:
            return BottomTrackSolution(nan3, math.nan, False, altitude, frame, "unknown beam angle")
        xyze = janus_beam_to_instrument(slots, angle, ens.fixed.system.convex)
    else:
        xyze = np.array(slots, dtype=float)
        if np.isnan(xyze[3]) and np.all(np.isfinite(xyze[:3])):
            xyze[3] = 0.0  # a 3-beam solution reports no error velocity
    if not np.all(np.isfinite(xyze[:3])):
        return BottomTrackSolution(nan3, math.nan, False, altitude, frame, "no bottom lock")
    v_frd = -(RDI_TO_FRD @ xyze[:3])  # bottom relative to the unit -> unit over the bottom
    return BottomTrackSolution(v_frd, float(xyze[3]), True, altitude, frame)


# --- stream framing ---------------------------------------------------------------------------


@dataclass
class Pd0Counters:
    bytes_in: int = 0
    ensembles: int = 0
    bytes_skipped: int = 0
    resyncs: int = 0
    bad_headers: int = 0  # 7F7F found but the header/offset table is implausible
    bad_checksums: int = 0


class Pd0Framer:
    """Cuts a byte stream into checksum-verified ensembles; never raises on input.

    A candidate at a ``7F 7F`` must have a plausible offset table whose first data type is
    the fixed leader, and a matching checksum; otherwise the scan resumes one byte later.
    Memory is bounded by one ensemble (< 64 KiB) plus the input chunk.
    """

    def __init__(self) -> None:
        self.counters = Pd0Counters()
        self._buf = bytearray()
        self._base = 0
        self._chunks: deque[tuple[int, int]] = deque()
        self._skipping = False

    @property
    def pending_bytes(self) -> int:
        return len(self._buf)

    def reset(self) -> None:
        self._base += len(self._buf)
        self._buf.clear()
        self._chunks.clear()
        self._skipping = False

    def feed(self, data: bytes | bytearray | memoryview, t_ns: int = 0) -> list[tuple[bytes, int]]:
        """Add bytes; return ``(ensemble bytes, t_ns of the chunk holding its first byte)``."""
        if data:
            self._chunks.append((self._base + len(self._buf), int(t_ns)))
            self._buf += data
            self.counters.bytes_in += len(data)
        out: list[tuple[bytes, int]] = []
        buf = self._buf
        n = len(buf)
        pos = 0
        while n - pos >= 2:
            if buf[pos] != 0x7F or buf[pos + 1] != 0x7F:
                nxt = buf.find(SYNC, pos + 1)
                if nxt < 0:
                    nxt = n - 1 if buf[n - 1] == 0x7F else n
                self._skip(nxt - pos)
                pos = nxt
                continue
            if n - pos < 6:
                break
            size = buf[pos + 2] | (buf[pos + 3] << 8)
            n_types = buf[pos + 5]
            table_end = 6 + 2 * n_types
            if not 1 <= n_types <= MAX_DATA_TYPES or size < table_end + 2:
                self._reject("header")
                pos += 1
                continue
            if n - pos < table_end + 2:
                break
            try:
                offsets = _offsets(bytes(buf[pos : pos + table_end]), size, n_types)
            except Pd0Error:
                self._reject("header")
                pos += 1
                continue
            first = pos + offsets[0]
            if n < first + 2:
                break
            if buf[first] != 0 or buf[first + 1] != 0:  # the fixed leader always comes first
                self._reject("header")
                pos += 1
                continue
            if n - pos < size + 2:
                break
            want = buf[pos + size] | (buf[pos + size + 1] << 8)
            if checksum(bytes(buf[pos : pos + size])) != want:
                self._reject("checksum")
                pos += 1
                continue
            out.append((bytes(buf[pos : pos + size + 2]), self._time_at(self._base + pos)))
            self.counters.ensembles += 1
            self._skipping = False
            pos += size + 2
        if pos:
            del buf[:pos]
            self._base += pos
            while len(self._chunks) > 1 and self._chunks[1][0] <= self._base:
                self._chunks.popleft()
        return out

    def _reject(self, what: str) -> None:
        if what == "checksum":
            self.counters.bad_checksums += 1
        else:
            self.counters.bad_headers += 1
        self._skip(1)

    def _skip(self, count: int) -> None:
        if count <= 0:
            return
        if not self._skipping:
            self.counters.resyncs += 1
            self._skipping = True
        self.counters.bytes_skipped += count

    def _time_at(self, abs_pos: int) -> int:
        t = self._chunks[0][1] if self._chunks else 0
        for start, t_ns in self._chunks:
            if start > abs_pos:
                break
            t = t_ns
        return t
