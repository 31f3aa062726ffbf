"""Oculus M-series network protocol: pure, typed parsing and encoding (docs/protocols.md section 1).

Everything on the wire is packed little-endian. A message is a 16-byte
:class:`MessageHeader` followed by ``payload_size`` bytes:

- simple-fire (PC -> sonar, ``msgId 0x15``): v1 53 bytes, v2 89 bytes (:func:`encode_fire`);
- simple ping result (sonar -> PC, ``msgId 0x23``): v1 fixed part 122 bytes, v2 202 bytes,
  then the bearing table (int16, 0.01 deg) and the image at ``imageOffset``
  (:func:`decode_simple_ping`);
- status (UDP broadcast on 52102), 142 bytes (:func:`decode_status`);
- dummy (``0xFF``) keep-alives, e.g. while the sonar is in standby.

:class:`OculusFramer` cuts the TCP byte stream into messages, resynchronising on the
``0x4f53`` magic after a bad header, rejecting oversized or self-inconsistent headers, and
counting every byte it skips; its memory is bounded by ``max_payload`` plus one input chunk.

Frames and units of the decoded ping: the ``sonar`` frame (x forward along the boresight,
y starboard, z down); bearings in radians, + = starboard (the table's sign, docs/conventions.md);
ranges in metres, row 0 = nearest range bin.
"""

from __future__ import annotations

import enum
import math
import socket
import struct
from collections import deque
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:  # the bus types are imported lazily: this module stays light for the CLI
    from onboard.config import SonarConfig

MAGIC = 0x4F53  # "SO" on the wire (53 4F)
MAGIC_BYTES = struct.pack("<H", MAGIC)
HEADER = struct.Struct("<HHHHHIH")  # oculusId, src, dst, msgId, msgVersion, payloadSize, spare2
FIRE_BODY = struct.Struct("<BBBBBdddd")  # masterMode, pingRate, networkSpeed, gamma, flags, range, gain, sos, salinity
FIRE_V2_TAIL = struct.Struct("<I8I")  # extFlags, reserved[8]
PING_V1_TAIL = struct.Struct("<IIddddIBdHHIII")
PING_V2_TAIL = struct.Struct("<IIddddddddBdHH4IIII")
STATUS_BODY = struct.Struct("<IHHI6I4s4s4s6s8dd")

FIRE_V1_SIZE = HEADER.size + FIRE_BODY.size  # 53
FIRE_V2_SIZE = FIRE_V1_SIZE + FIRE_V2_TAIL.size  # 89
PING_V1_FIXED = FIRE_V1_SIZE + PING_V1_TAIL.size  # 122
PING_V2_FIXED = FIRE_V2_SIZE + PING_V2_TAIL.size  # 202
STATUS_SIZE = HEADER.size + STATUS_BODY.size  # 142

#: Largest payload the framer accepts by default: 512 beams x 4 bytes x 16384 ranges.
DEFAULT_MAX_PAYLOAD = 32 * 1024 * 1024
#: Most beams any Oculus model reports (the 512-beam option), with margin.
MAX_BEAMS = 1024
NETWORK_SPEED_UNLIMITED = 0xFF
EXT_FLAGS_32BIT = 0x200  # "scientific" 32-bit data mode of the v2 fire message (not requested here)


class ProtocolError(ValueError):
    """Bytes that are not a valid Oculus message of the expected kind."""


class MessageId(enum.IntEnum):
    SIMPLE_FIRE = 0x15
    PING_RESULT = 0x22
    SIMPLE_PING_RESULT = 0x23
    USER_CONFIG = 0x55
    LOGS = 0x80
    DUMMY = 0xFF


KNOWN_MESSAGE_IDS = frozenset(int(m) for m in MessageId)


class FireFlags(enum.IntFlag):
    RANGE_IN_METRES = 0x01
    DATA_16BIT = 0x02
    SEND_GAIN = 0x04
    SIMPLE_RETURN = 0x08
    GAIN_ASSIST = 0x10
    BEAMS_512 = 0x40


# --- model geometry ---------------------------------------------------------------------------


@dataclass(frozen=True)
class ModeGeometry:
    """Acoustic geometry of one model in one frequency mode (angles in radians)."""

    frequency_hz: float
    horizontal_aperture_rad: float
    vertical_aperture_rad: float
    max_range_m: float


def _mode(freq_hz: float, horizontal_deg: float, vertical_deg: float, max_range_m: float) -> ModeGeometry:
    return ModeGeometry(freq_hz, math.radians(horizontal_deg), math.radians(vertical_deg), max_range_m)


#: (model family, masterMode) -> geometry. Elevation beamwidths and max ranges are liboculus'
#: constants (docs/protocols.md 1.10); horizontal apertures are Blueprint's datasheet values
#: (M750d 130 deg LF / 70 deg HF, M1200d 130 deg LF / 60 deg HF); the real M1200d HF
#: capture's bearing table spans -30..+30 deg, which agrees.
MODEL_GEOMETRY: dict[tuple[str, int], ModeGeometry] = {
    ("M750d", 1): _mode(750e3, 130.0, 20.0, 120.0),
    ("M750d", 2): _mode(1.2e6, 70.0, 12.0, 40.0),
    ("M1200d", 1): _mode(1.2e6, 130.0, 20.0, 40.0),
    ("M1200d", 2): _mode(2.1e6, 60.0, 12.0, 10.0),
}

#: Status-message part numbers (docs/protocols.md 1.9).
PART_NUMBERS: dict[int, str] = {
    1032: "M750d",
    1134: "M750d_Fusion",
    1135: "M750d_Artemis",
    1042: "M1200d",
    1219: "M1200d_Deep",
    1228: "M1200d_Artemis",
    1041: "M370s",
    2203: "M3000d",
    1434: "MD750d",
    2419: "MT750d",
    1435: "MD1200d",
    2420: "MT1200d",
}


def model_family(model: str) -> str | None:
    """``"M750d"`` or ``"M1200d"`` for any variant name of those arrays, else None."""
    if "750" in model:
        return "M750d"
    if "1200" in model:
        return "M1200d"
    return None


def geometry(model: str, master_mode: int) -> ModeGeometry | None:
    family = model_family(model)
    if family is None:
        return None
    return MODEL_GEOMETRY.get((family, int(master_mode)))


# --- header -----------------------------------------------------------------------------------


@dataclass(frozen=True)
class MessageHeader:
    """``OculusMessageHeader`` (16 bytes)."""

    oculus_id: int
    src_device_id: int
    dst_device_id: int
    msg_id: int
    msg_version: int
    payload_size: int
    spare: int = 0

    @staticmethod
    def parse(buf: bytes | bytearray | memoryview, offset: int = 0) -> MessageHeader:
        if len(buf) - offset < HEADER.size:
            raise ProtocolError(f"header needs {HEADER.size} bytes, have {len(buf) - offset}")
        return MessageHeader(*HEADER.unpack_from(buf, offset))

    def pack(self) -> bytes:
        return HEADER.pack(
            self.oculus_id,
            self.src_device_id,
            self.dst_device_id,
            self.msg_id,
            self.msg_version,
            self.payload_size,
            self.spare,
        )

    @property
    def message_size(self) -> int:
        return HEADER.size + self.payload_size


# --- fire message -----------------------------------------------------------------------------


# simple-fire ``pingRate`` codes -> pings per second (5 = standby: no pings)
PING_RATE_HZ: dict[int, float] = {0: 10.0, 1: 15.0, 2: 40.0, 3: 5.0, 4: 2.0}
PING_RATE_STANDBY = 5


@dataclass(frozen=True)
class FireConfig:
    """The simple-fire parameters (``OculusSimpleFireMessage`` / ``...2``).

    ``range_m`` is metres when ``flags`` has RANGE_IN_METRES, else percent of the mode's
    maximum; ``speed_of_sound_mps`` 0 lets the sonar compute it from ``salinity_ppt``.
    """

    master_mode: int = 1
    ping_rate: int = 0
    network_speed: int = NETWORK_SPEED_UNLIMITED
    gamma: int = 127
    flags: int = int(FireFlags.RANGE_IN_METRES | FireFlags.SIMPLE_RETURN)
    range_m: float = 10.0
    gain_percent: float = 50.0
    speed_of_sound_mps: float = 0.0
    salinity_ppt: float = 0.0
    ext_flags: int = 0
    version: int = 2

    @staticmethod
    def from_config(cfg: SonarConfig) -> FireConfig:
        """The fire message the ``[sonar]`` config asks for (always metres + simple return)."""
        flags = FireFlags.RANGE_IN_METRES | FireFlags.SIMPLE_RETURN
        if cfg.bits == 16:
            flags |= FireFlags.DATA_16BIT
        if cfg.gain_rows:
            flags |= FireFlags.SEND_GAIN
        if cfg.gain_assist:
            flags |= FireFlags.GAIN_ASSIST
        if cfg.beams == 512:
            flags |= FireFlags.BEAMS_512
        return FireConfig(
            master_mode=cfg.frequency_mode,
            ping_rate=cfg.ping_rate,
            gamma=cfg.gamma,
            flags=int(flags),
            range_m=float(cfg.range_m),
            gain_percent=float(cfg.gain_percent),
            speed_of_sound_mps=float(cfg.speed_of_sound_mps),
            salinity_ppt=float(cfg.salinity_ppt),
            version=cfg.fire_version,
        )

    @property
    def bits(self) -> int:
        return 16 if self.flags & FireFlags.DATA_16BIT else 8

    @property
    def beams(self) -> int:
        return 512 if self.flags & FireFlags.BEAMS_512 else 256

    @property
    def gain_rows(self) -> bool:
        return bool(self.flags & FireFlags.SEND_GAIN)

    @property
    def range_in_metres(self) -> bool:
        return bool(self.flags & FireFlags.RANGE_IN_METRES)


def encode_fire(fire: FireConfig, dst_device_id: int = 0) -> bytes:
    """The simple-fire message (v1: 53 bytes, v2: 89 bytes) with a correct ``payloadSize``."""
    for name, value in (
        ("master_mode", fire.master_mode),
        ("ping_rate", fire.ping_rate),
        ("network_speed", fire.network_speed),
        ("gamma", fire.gamma),
        ("flags", fire.flags),
    ):
        if not 0 <= int(value) <= 255:
            raise ValueError(f"fire {name}={value} does not fit a byte")
    if fire.version not in (1, 2):
        raise ValueError(f"fire version {fire.version}: expected 1 or 2")
    body = FIRE_BODY.pack(
        fire.master_mode,
        fire.ping_rate,
        fire.network_speed,
        fire.gamma,
        fire.flags,
        fire.range_m,
        fire.gain_percent,
        fire.speed_of_sound_mps,
        fire.salinity_ppt,
    )
    if fire.version == 2:
        body += FIRE_V2_TAIL.pack(fire.ext_flags, *([0] * 8))
    head = MessageHeader(MAGIC, 0, dst_device_id & 0xFFFF, MessageId.SIMPLE_FIRE, fire.version, len(body))
    return head.pack() + body


def _fire_from(buf: bytes | memoryview, version: int) -> FireConfig:
    mode, rate, speed, gamma, flags, rng, gain, sos, sal = FIRE_BODY.unpack_from(buf, HEADER.size)
    ext = FIRE_V2_TAIL.unpack_from(buf, FIRE_V1_SIZE)[0] if version == 2 else 0
    return FireConfig(mode, rate, speed, gamma, flags, rng, gain, sos, sal, ext, version)


def decode_fire(message: bytes | bytearray | memoryview) -> tuple[MessageHeader, FireConfig]:
    """A simple-fire message (as sent to the sonar). v1 when ``msgVersion`` is 0/1, v2 when 2."""
    head = MessageHeader.parse(message)
    if head.oculus_id != MAGIC or head.msg_id != MessageId.SIMPLE_FIRE:
        raise ProtocolError(f"not a simple-fire message (id 0x{head.oculus_id:04x}, msgId 0x{head.msg_id:02x})")
    version = 2 if head.msg_version == 2 else 1
    need = FIRE_V2_SIZE if version == 2 else FIRE_V1_SIZE
    if len(message) < need:
        raise ProtocolError(f"simple-fire v{version} needs {need} bytes, have {len(message)}")
    return head, _fire_from(memoryview(message), version)


# --- simple ping result -----------------------------------------------------------------------


_BYTES_PER_SAMPLE = (1, 2, 3, 4)  # dataSize 0..3


@dataclass(frozen=True)
class PingLayout:
    """The fields of a simple ping result that locate its bearing table and image."""

    version: int
    fixed_size: int
    data_size: int
    range_resolution_m: float
    n_ranges: int
    n_beams: int
    image_offset: int
    image_size: int
    message_size: int

    @property
    def bytes_per_sample(self) -> int:
        return _BYTES_PER_SAMPLE[self.data_size]

    @property
    def gain_rows(self) -> bool:
        """Whether every image row starts with a 4-byte gain (decided by ``imageSize``)."""
        return self.image_size == self.n_ranges * (4 + self.n_beams * self.bytes_per_sample)


def ping_layout(message: bytes | bytearray | memoryview, available: int | None = None) -> PingLayout:
    """Read and check the layout fields of a simple ping result.

    Needs only the fixed part (122 / 202 bytes). Raises :class:`ProtocolError` unless:
    ``messageSize == 16 + payloadSize``; the bearing table fits before ``imageOffset``;
    ``imageOffset + imageSize <= messageSize``; and ``imageSize`` is ``nRanges`` rows of
    ``nBeams`` samples, with or without a 4-byte gain per row.
    """
    n = len(message) if available is None else available
    head = MessageHeader.parse(message)
    if head.oculus_id != MAGIC or head.msg_id != MessageId.SIMPLE_PING_RESULT:
        raise ProtocolError(f"not a simple ping result (id 0x{head.oculus_id:04x}, msgId 0x{head.msg_id:02x})")
    version = 2 if head.msg_version == 2 else 1
    fixed = PING_V2_FIXED if version == 2 else PING_V1_FIXED
    if head.message_size < fixed:
        raise ProtocolError(f"simple ping v{version}: payloadSize {head.payload_size} is shorter than the fixed part")
    if n < fixed:
        raise ProtocolError(f"simple ping v{version} needs {fixed} bytes for its fixed part, have {n}")
    if version == 2:
        t = PING_V2_TAIL.unpack_from(message, FIRE_V2_SIZE)
        data_size, res, n_r, n_b, img_off, img_size, msg_size = t[10], t[11], t[12], t[13], t[18], t[19], t[20]
    else:
        t = PING_V1_TAIL.unpack_from(message, FIRE_V1_SIZE)
        data_size, res, n_r, n_b, img_off, img_size, msg_size = t[7], t[8], t[9], t[10], t[11], t[12], t[13]
    if msg_size != head.message_size:
        raise ProtocolError(f"messageSize {msg_size} != 16 + payloadSize {head.payload_size}")
    if data_size > 3:
        raise ProtocolError(f"dataSize {data_size} is not 0..3")
    if not (0 < n_b <= MAX_BEAMS) or n_r == 0:
        raise ProtocolError(f"implausible image shape nRanges={n_r} nBeams={n_b}")
    if not (math.isfinite(res) and res > 0.0):
        raise ProtocolError(f"range resolution {res} is not a positive number")
    if img_off < fixed + 2 * n_b:
        raise ProtocolError(f"imageOffset {img_off} overlaps the bearing table (ends at {fixed + 2 * n_b})")
    if img_off + img_size > msg_size:
        raise ProtocolError(f"image [{img_off}, {img_off + img_size}) runs past messageSize {msg_size}")
    layout = PingLayout(version, fixed, data_size, res, n_r, n_b, img_off, img_size, msg_size)
    bps = layout.bytes_per_sample
    if img_size not in (n_r * n_b * bps, n_r * (4 + n_b * bps)):
        raise ProtocolError(f"imageSize {img_size} is not {n_r} rows of {n_b} x {bps}-byte samples (+4 gain bytes)")
    return layout


@dataclass
class SimplePing:
    """A decoded simple ping result (sonar frame; SI units except the echoed ``fire`` config).

    ``image`` is (n_ranges, n_beams), row 0 = nearest range, dtype uint8 / uint16 / uint32
    (24-bit samples are widened to uint32). ``row_gains`` holds the per-row gain when the
    sonar sent it (see :func:`_row_gains` for how its undocumented type is read), else None.
    ``heading/pitch/roll_deg`` exist only in v2 (NaN in v1). ``ping_start_time`` is the
    sonar's own clock: seconds since power-up in v2, an undocumented u32 counter in v1.
    """

    header: MessageHeader
    fire: FireConfig
    ping_id: int
    status: int
    frequency_hz: float
    temperature_c: float
    pressure_bar: float
    heading_deg: float
    pitch_deg: float
    roll_deg: float
    speed_of_sound_mps: float
    ping_start_time: float
    layout: PingLayout
    bearings_rad: np.ndarray
    image: np.ndarray
    row_gains: np.ndarray | None = None

    @property
    def version(self) -> int:
        return self.layout.version

    @property
    def n_ranges(self) -> int:
        return self.layout.n_ranges

    @property
    def n_beams(self) -> int:
        return self.layout.n_beams

    @property
    def range_resolution_m(self) -> float:
        return self.layout.range_resolution_m

    @property
    def bytes_per_sample(self) -> int:
        return self.layout.bytes_per_sample

    @property
    def range_m(self) -> float:
        """The configured maximum range in metres (the echo, else nRanges x resolution)."""
        if self.fire.range_in_metres and math.isfinite(self.fire.range_m) and self.fire.range_m > 0:
            return float(self.fire.range_m)
        return self.layout.n_ranges * self.layout.range_resolution_m

    def ranges_m(self) -> np.ndarray:
        """Range of each row, metres: bin centres ``(r + 0.5) * resolution`` (a convention, docs/protocols.md 1.7)."""
        return (np.arange(self.layout.n_ranges) + 0.5) * self.layout.range_resolution_m


def _row_gains(raw: np.ndarray) -> np.ndarray:
    """Per-row gains from the 4-byte row prefixes, as float32.

    The type is undocumented (docs/protocols.md 1.7): liboculus reads float32, ENSTA and bps_oculus
    read uint32. Read as float32 when every value is a finite normal float (or zero), which
    integer gains of plausible size never are (they would be denormals); otherwise as uint32.
    """
    as_float = raw.view("<f4").reshape(-1)
    normal = np.isfinite(as_float) & ((np.abs(as_float) >= np.finfo(np.float32).tiny) | (as_float == 0))
    if bool(np.all(normal)):
        return as_float.astype(np.float32)
    return raw.view("<u4").reshape(-1).astype(np.float32)


def decode_simple_ping(message: bytes | bytearray | memoryview) -> SimplePing:
    """Decode one complete simple ping result (v1 or v2). Raises :class:`ProtocolError`."""
    buf = memoryview(message).cast("B") if not isinstance(message, (bytes, bytearray)) else message
    layout = ping_layout(buf)
    if len(buf) < layout.message_size:
        raise ProtocolError(f"simple ping truncated: {len(buf)} of {layout.message_size} bytes")
    head = MessageHeader.parse(buf)
    fire = _fire_from(memoryview(buf), layout.version)
    if layout.version == 2:
        t = PING_V2_TAIL.unpack_from(buf, FIRE_V2_SIZE)
        ping_id, status, freq, temp, press, hdg, pitch, roll, sos, start = t[:10]
    else:
        t = PING_V1_TAIL.unpack_from(buf, FIRE_V1_SIZE)
        ping_id, status, freq, temp, press, sos, start = t[:7]
        hdg = pitch = roll = math.nan
    n_r, n_b, bps = layout.n_ranges, layout.n_beams, layout.bytes_per_sample
    bearings = np.frombuffer(buf, dtype="<i2", count=n_b, offset=layout.fixed_size).astype(np.float64)
    bearings_rad = np.radians(bearings * 0.01)
    stride = n_b * bps + (4 if layout.gain_rows else 0)
    rows = np.frombuffer(buf, dtype=np.uint8, count=n_r * stride, offset=layout.image_offset).reshape(n_r, stride)
    gains = None
    if layout.gain_rows:
        gains = _row_gains(np.ascontiguousarray(rows[:, :4]))
        rows = rows[:, 4:]
    if bps == 1:
        image = np.array(rows, dtype=np.uint8)
    elif bps == 2:
        image = np.ascontiguousarray(rows).view("<u2").astype(np.uint16)
    elif bps == 4:
        image = np.ascontiguousarray(rows).view("<u4").astype(np.uint32)
    else:  # 24-bit little-endian, widened
        b3 = rows.reshape(n_r, n_b, 3).astype(np.uint32)
        image = b3[..., 0] | (b3[..., 1] << 8) | (b3[..., 2] << 16)
    return SimplePing(
        head,
        fire,
        ping_id,
        status,
        freq,
        temp,
        press,
        hdg,
        pitch,
        roll,
        sos,
        float(start),
        layout,
        bearings_rad,
        image.reshape(n_r, n_b),
        gains,
    )


# --- status message ---------------------------------------------------------------------------


@dataclass(frozen=True)
class StatusMessage:
    """``OculusStatusMsg`` (UDP 52102, 142 bytes)."""

    header: MessageHeader
    device_id: int
    device_type: int
    part_number: int
    status: int
    version_info: tuple[int, ...]
    ip_address: str
    ip_mask: str
    connected_ip: str
    mac_address: str
    temperatures_c: tuple[float, ...]
    pressure_bar: float

    @property
    def model(self) -> str:
        """Model name from the part number ("" when unknown)."""
        return PART_NUMBERS.get(self.part_number, "")

    @property
    def master_status(self) -> int:
        """0 SSBL boot, 1 SSBL run, 2 main boot, 3 main run (normal)."""
        return self.status & 0x07

    @property
    def pause_reason(self) -> int:
        return (self.status & 0x38) >> 3

    @property
    def high_temperature(self) -> bool:
        return bool(self.status & 0x4000)

    @property
    def over_temperature_shutdown(self) -> bool:
        """The sonar stopped pinging to protect itself."""
        return bool(self.status & 0x8000)

    @property
    def transmit_error(self) -> bool:
        return bool(self.status & 0x10000)


def decode_status(datagram: bytes | bytearray | memoryview) -> StatusMessage:
    """Decode a status datagram: exactly 142 bytes with the 0x4f53 id. Raises :class:`ProtocolError`."""
    if len(datagram) != STATUS_SIZE:
        raise ProtocolError(f"status datagram is {len(datagram)} bytes, expected {STATUS_SIZE}")
    head = MessageHeader.parse(datagram)
    if head.oculus_id != MAGIC:
        raise ProtocolError(f"status datagram id 0x{head.oculus_id:04x} is not 0x4f53")
    f = STATUS_BODY.unpack_from(datagram, HEADER.size)
    dev_id, dev_type, part, status = f[0], f[1], f[2], f[3]
    versions = tuple(f[4:10])
    ip, mask, connected, mac = f[10], f[11], f[12], f[13]
    temps = tuple(float(x) for x in f[14:22])
    return StatusMessage(
        head,
        dev_id,
        dev_type,
        part,
        status,
        versions,
        socket.inet_ntoa(ip),
        socket.inet_ntoa(mask),
        socket.inet_ntoa(connected),
        ":".join(f"{b:02x}" for b in mac),
        temps,
        float(f[22]),
    )


def encode_status(
    *,
    device_id: int,
    part_number: int,
    ip_address: str,
    status: int = 3,
    device_type: int = 1,
    ip_mask: str = "255.255.255.0",
    connected_ip: str = "0.0.0.0",
    mac: bytes = b"\x00" * 6,
    temperatures_c: tuple[float, ...] = (20.0,) * 8,
    pressure_bar: float = 1.0,
    src_device_id: int | None = None,
) -> bytes:
    """A status datagram (used by test stand-ins; the sonar is the real producer)."""
    body = STATUS_BODY.pack(
        device_id,
        device_type,
        part_number,
        status,
        *([0] * 6),
        socket.inet_aton(ip_address),
        socket.inet_aton(ip_mask),
        socket.inet_aton(connected_ip),
        bytes(mac)[:6].ljust(6, b"\0"),
        *[float(t) for t in temperatures_c[:8]],
        float(pressure_bar),
    )
    head = MessageHeader(MAGIC, device_id & 0xFFFF if src_device_id is None else src_device_id, 0, 0, 0, len(body))
    return head.pack() + body


# --- stream framer ----------------------------------------------------------------------------


@dataclass(frozen=True)
class Frame:
    """One complete message cut from the TCP stream.

    ``t_ns`` is the caller's timestamp of the chunk that carried the message's first byte.
    """

    header: MessageHeader
    data: bytes
    t_ns: int = 0


@dataclass
class FramerCounters:
    """Everything the framer saw and skipped (monotonic counts)."""

    bytes_in: int = 0
    frames: int = 0
    bytes_skipped: int = 0  # discarded while hunting for a header
    resyncs: int = 0  # runs of skipped bytes (one per loss of sync)
    bad_headers: int = 0  # magic found but the header is not acceptable (unknown msgId ...)
    oversize: int = 0  # header announced a payload above max_payload
    invalid: int = 0  # a simple ping result whose layout fields contradict each other

    @property
    def skipped_total(self) -> int:
        return self.bad_headers + self.oversize + self.invalid


class OculusFramer:
    """Cuts a TCP byte stream into Oculus messages; never raises on input bytes.

    A header is accepted when it has the magic, a known ``msgId`` and a payload no larger
    than ``max_payload``; a simple ping result must also pass :func:`ping_layout` as soon as
    its fixed part has arrived. A rejected header costs one byte: the scan restarts at the
    next byte, so a message hidden behind a false or corrupt header is still recovered.
    """

    def __init__(self, max_payload: int = DEFAULT_MAX_PAYLOAD) -> None:
        if max_payload < PING_V2_FIXED:
            raise ValueError(f"max_payload {max_payload} is smaller than a ping's fixed part")
        self.max_payload = int(max_payload)
        self.counters = FramerCounters()
        self._buf = bytearray()
        self._base = 0  # absolute stream position of _buf[0]
        self._chunks: deque[tuple[int, int]] = deque()  # (absolute start position, t_ns) of input chunks
        self._skipping = False
        self._validated: tuple[MessageHeader, int] | None = None  # accepted header at _buf[0], total size

    @property
    def pending_bytes(self) -> int:
        """Bytes held waiting for the rest of a message (bounded by 16 + max_payload)."""
        return len(self._buf)

    def reset(self) -> None:
        """Forget buffered bytes (after a reconnect the stream starts afresh)."""
        self._base += len(self._buf)
        self._buf.clear()
        self._chunks.clear()
        self._skipping = False
        self._validated = None

    def feed(self, data: bytes | bytearray | memoryview, t_ns: int = 0) -> list[Frame]:
        """Add received bytes; return every message completed by them, in stream order."""
        if data:
            self._chunks.append((self._base + len(self._buf), int(t_ns)))
            self._buf += data
            self.counters.bytes_in += len(data)
        frames: list[Frame] = []
        pos = 0
        buf = self._buf
        n = len(buf)
        if self._validated is not None:  # a header accepted earlier, waiting for its payload
            head, total = self._validated
            if n < total:
                return frames
            self._validated = None
            frames.append(Frame(head, bytes(buf[:total]), self._time_at(self._base)))
            self.counters.frames += 1
            pos = total
        while True:
            if n - pos < 2:
                break
            if buf[pos] != 0x53 or buf[pos + 1] != 0x4F:
                nxt = buf.find(MAGIC_BYTES, pos + 1)
                if nxt < 0:
                    # keep a trailing 0x53: it may be the first half of a magic
                    nxt = n - 1 if buf[n - 1] == 0x53 else n
                self._skip(nxt - pos)
                pos = nxt
                continue
            if n - pos < HEADER.size:
                break
            head = MessageHeader(*HEADER.unpack_from(buf, pos))
            if head.msg_id not in KNOWN_MESSAGE_IDS:
                self.counters.bad_headers += 1
                self._skip(1)
                pos += 1
                continue
            if head.payload_size > self.max_payload:
                self.counters.oversize += 1
                self._skip(1)
                pos += 1
                continue
            total = head.message_size
            if head.msg_id == MessageId.SIMPLE_PING_RESULT:
                fixed = PING_V2_FIXED if head.msg_version == 2 else PING_V1_FIXED
                if n - pos < min(fixed, total):
                    break
                try:
                    ping_layout(bytes(buf[pos : pos + min(fixed, total)]))
                except ProtocolError:
                    self.counters.invalid += 1
                    self._skip(1)
                    pos += 1
                    continue
            if n - pos < total:
                self._validated = (head, total)
                break
            frames.append(Frame(head, bytes(buf[pos : pos + total]), self._time_at(self._base + pos)))
            self.counters.frames += 1
            self._skipping = False
            pos += total
        if pos:
            del buf[:pos]
            self._base += pos
            while len(self._chunks) > 1 and self._chunks[1][0] <= self._base:
                self._chunks.popleft()
        return frames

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


# --- conversion to the bus message ------------------------------------------------------------


def to_sonar_ping(ping: SimplePing, stamp_ns: int, model: str = "", frame_id: str = "sonar") -> Any:
    """The bus ``SonarPing`` of a decoded ping.

    ``stamp_ns`` is the run-clock time the caller assigns (the driver: reception time).
    Apertures come from ``model`` and the echoed frequency mode (:data:`MODEL_GEOMETRY`);
    an unknown model gets the bearing-table span horizontally and NaN vertically.
    Samples wider than 16 bits are published as 4-byte little-endian words.
    """
    from onboard.bus import types as msgs  # the codec itself needs no bus (~0.6 s import)

    geo = geometry(model, ping.fire.master_mode) if model else None
    if geo is not None:
        h_ap, v_ap = geo.horizontal_aperture_rad, geo.vertical_aperture_rad
    else:
        b = ping.bearings_rad
        h_ap = float(b.max() - b.min()) if b.size > 1 else math.nan
        v_ap = math.nan
    image = ping.image
    bps = 1 if image.dtype == np.uint8 else 2 if image.dtype == np.uint16 else 4
    raw = np.ascontiguousarray(image, dtype=image.dtype.newbyteorder("<")).view(np.uint8).reshape(-1)
    gains = ping.row_gains if ping.row_gains is not None else np.zeros(0, np.float32)
    return msgs.SonarPing(
        header=msgs.header(stamp_ns, frame_id),
        device_model=model,
        device_id=ping.header.src_device_id & 0xFFFF,
        ping_id=ping.ping_id & 0xFFFFFFFF,
        master_mode=ping.fire.master_mode & 0xFF,
        frequency_hz=float(ping.frequency_hz),
        speed_of_sound_mps=float(ping.speed_of_sound_mps),
        range_m=float(ping.range_m),
        range_resolution_m=float(ping.range_resolution_m),
        gain_percent=float(ping.fire.gain_percent),
        horizontal_aperture_rad=float(h_ap),
        vertical_aperture_rad=float(v_ap),
        n_ranges=ping.n_ranges,
        n_beams=ping.n_beams,
        bearings_rad=msgs.f32(ping.bearings_rad),
        bytes_per_sample=bps,
        image=raw,
        row_gains=msgs.f32(gains),
    )


__all__ = [
    "DEFAULT_MAX_PAYLOAD",
    "FIRE_V1_SIZE",
    "FIRE_V2_SIZE",
    "FireConfig",
    "FireFlags",
    "Frame",
    "FramerCounters",
    "HEADER",
    "MAGIC",
    "MODEL_GEOMETRY",
    "MessageHeader",
    "MessageId",
    "ModeGeometry",
    "OculusFramer",
    "PING_V1_FIXED",
    "PING_V2_FIXED",
    "PingLayout",
    "ProtocolError",
    "STATUS_SIZE",
    "SimplePing",
    "StatusMessage",
    "decode_fire",
    "decode_simple_ping",
    "decode_status",
    "encode_fire",
    "encode_status",
    "geometry",
    "model_family",
    "ping_layout",
    "to_sonar_ping",
]
