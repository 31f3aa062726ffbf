"""Teledyne RDI PD6 ASCII output (docs/protocols.md 2.3; waterlinked/docs dvl-pd-formats.md).

One ensemble is a block of lines ``:XX,field,field...``: ``:SA`` attitude, ``:TS`` time and
scaling, ``:WI/:WS/:WE/:WD`` water-mass, ``:BI`` bottom track instrument frame, ``:BS`` ship
frame, ``:BE`` earth frame, ``:BD`` earth distance and range to bottom. Velocities are integer
mm/s (-32768 = bad), distances metres, status ``A`` good / ``V`` bad.

Axis conventions of ``:BI`` differ by maker, so :func:`bottom_velocity` takes ``axes``:

- ``"teledyne"``: X + = transducer moving from beam 1 toward beam 2, Y + = beam 4 toward beam 3,
  Z + = away from the bottom; the velocity is the unit's own movement. Mapped to the FRD
  ``dvl`` frame with beam 3 forward: (Y, X, -Z) (same frame as :mod:`drivers.dvl.pd0`).
- ``"waterlinked"``: the A50 writes its vehicle frame (x forward, y right, z down) in ``:BI``
  and, since 2.4.4, the same numbers in ``:BS`` (transverse = y, longitudinal = x, normal = z).

``:BS`` (ship frame: transverse + port->starboard, longitudinal + aft->forward, normal + away
from the bottom for Teledyne) is used when ``:BI`` is missing or bad.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from drivers.dvl.lines import LineFramer

BAD_MM_S = -32768
MAX_LINE = 512
_VELOCITY_IDS = {"WI": 5, "BI": 5, "WS": 4, "BS": 4, "WE": 4, "BE": 4}  # fields incl. status
AXES = ("teledyne", "waterlinked")


class Pd6Error(ValueError):
    """A line that is not a well-formed PD6 sentence."""


@dataclass(frozen=True)
class VelocityLine:
    """``:BI/:BS/:BE/:WI/:WS/:WE``: components in m/s (NaN where bad), ``good`` from status A/V."""

    kind: str
    components: tuple[float, ...]  # BI/WI: X, Y, Z, error; BS/WS: transverse, longitudinal, normal; xE: E, N, U
    good: bool


@dataclass(frozen=True)
class DistanceLine:
    """``:BD/:WD``: east, north, up distance made good (m), range to bottom (m), time since good (s)."""

    kind: str
    east_m: float
    north_m: float
    up_m: float
    range_m: float
    time_since_good_s: float


@dataclass(frozen=True)
class AttitudeLine:
    """``:SA``: pitch, roll, heading in degrees."""

    pitch_deg: float
    roll_deg: float
    heading_deg: float


@dataclass(frozen=True)
class TimeLine:
    """``:TS``: timestamp YYMMDDHHmmsshh, salinity ppt, temperature C, depth m, speed of sound m/s, BIT."""

    timestamp: str
    salinity_ppt: float
    temperature_c: float
    depth_m: float
    speed_of_sound_mps: float
    bit: int


Sentence = VelocityLine | DistanceLine | AttitudeLine | TimeLine


def _float(text: str, what: str) -> float:
    t = text.strip()
    try:
        x = float(t)
    except ValueError:
        raise Pd6Error(f"{what}: {t[:20]!r} is not a number") from None
    if not math.isfinite(x):
        raise Pd6Error(f"{what}: {t[:20]!r} is not finite")
    return x


def _velocity(text: str, what: str) -> float:
    x = _float(text, what)
    return math.nan if x == BAD_MM_S else x * 1e-3


def parse_sentence(line: bytes | str) -> Sentence:
    """One PD6 line -> a typed sentence. Raises :class:`Pd6Error` (unknown ids included)."""
    if isinstance(line, (bytes, bytearray)):
        if len(line) > MAX_LINE:
            raise Pd6Error(f"line of {len(line)} bytes is too long")
        try:
            text = bytes(line).decode("ascii")
        except UnicodeDecodeError:
            raise Pd6Error("not ASCII") from None
    else:
        text = line
    text = text.strip()
    if len(text) < 4 or text[0] != ":" or text[3] != ",":
        raise Pd6Error(f"not a PD6 sentence: {text[:20]!r}")
    kind = text[1:3]
    fields = text[4:].split(",")
    if kind in _VELOCITY_IDS:
        n = _VELOCITY_IDS[kind]
        if len(fields) != n:
            raise Pd6Error(f":{kind} has {len(fields)} fields, expected {n}")
        status = fields[-1].strip()
        if status not in ("A", "V"):
            raise Pd6Error(f":{kind} status {status[:5]!r} is not A or V")
        comps = tuple(_velocity(f, kind) for f in fields[:-1])
        return VelocityLine(kind, comps, status == "A")
    if kind in ("BD", "WD"):
        if len(fields) != 5:
            raise Pd6Error(f":{kind} has {len(fields)} fields, expected 5")
        e, nn, u, r, t = (_float(f, kind) for f in fields)
        return DistanceLine(kind, e, nn, u, r, t)
    if kind == "SA":
        if len(fields) != 3:
            raise Pd6Error(f":SA has {len(fields)} fields, expected 3")
        p, r, h = (_float(f, "SA") for f in fields)
        return AttitudeLine(p, r, h)
    if kind == "TS":
        if len(fields) != 6:
            raise Pd6Error(f":TS has {len(fields)} fields, expected 6")
        stamp = fields[0].strip()
        if not (stamp.isdigit() and len(stamp) == 14):
            raise Pd6Error(f":TS timestamp {stamp[:20]!r} is not YYMMDDHHmmsshh")
        sal, temp, depth, sos = (_float(f, "TS") for f in fields[1:5])
        try:
            bit = int(fields[5].strip())
        except ValueError:
            raise Pd6Error(":TS BIT is not an integer") from None
        return TimeLine(stamp, sal, temp, depth, sos, bit)
    raise Pd6Error(f"unknown sentence :{kind}")


@dataclass
class Pd6Ensemble:
    """The sentences of one ensemble (any may be missing)."""

    sentences: dict[str, Sentence] = field(default_factory=dict)
    t_ns: int = 0  # caller's time of the chunk that completed the ensemble's first sentence

    def get(self, kind: str) -> Sentence | None:
        return self.sentences.get(kind)


@dataclass(frozen=True)
class Pd6Solution:
    """Vehicle velocity over the bottom in the FRD ``dvl`` frame (m/s)."""

    velocity: np.ndarray
    error_mps: float
    valid: bool
    altitude_m: float
    source_line: str


def bottom_velocity(ens: Pd6Ensemble, axes: str = "teledyne") -> Pd6Solution | None:
    """The bottom-track velocity of an ensemble, or None when it has neither :BI nor :BS."""
    if axes not in AXES:
        raise ValueError(f"axes {axes!r}: expected one of {AXES}")
    bd = ens.get("BD")
    altitude = bd.range_m if isinstance(bd, DistanceLine) and bd.range_m > 0 else math.nan
    bi, bs = ens.get("BI"), ens.get("BS")
    nan3 = np.full(3, np.nan)
    if isinstance(bi, VelocityLine) and bi.good and all(math.isfinite(c) for c in bi.components[:3]):
        x, y, z, e = bi.components
        v = np.array([x, y, z]) if axes == "waterlinked" else np.array([y, x, -z])
        return Pd6Solution(v, e if math.isfinite(e) else math.nan, True, altitude, "BI")
    if isinstance(bs, VelocityLine) and bs.good and all(math.isfinite(c) for c in bs.components[:3]):
        t, lon, nrm = bs.components
        v = np.array([lon, t, nrm]) if axes == "waterlinked" else np.array([lon, t, -nrm])
        return Pd6Solution(v, math.nan, True, altitude, "BS")
    if bi is None and bs is None:
        return None
    return Pd6Solution(nan3, math.nan, False, altitude, "BI" if bi is not None else "BS")


@dataclass
class Pd6Counters:
    lines: int = 0
    sentences: int = 0
    ensembles: int = 0
    invalid: int = 0
    unknown: int = 0
    last_error: str = ""


class Pd6Stream:
    """Bytes -> complete ensembles. Never raises.

    An ensemble is emitted at its ``:BD`` line (the last bottom-track line in both the
    Teledyne and the Water Linked order), or when an ``:SA``/``:TS`` starts a new block while
    bottom-track lines are pending (a unit configured without ``:BD``).
    """

    _STARTERS = ("SA", "TS")
    _BOTTOM = ("BI", "BS", "BE")

    def __init__(self, max_line: int = MAX_LINE) -> None:
        self.lines = LineFramer(max_line)
        self.counters = Pd6Counters()
        self._current = Pd6Ensemble()

    def reset(self) -> None:
        self.lines.reset()
        self._current = Pd6Ensemble()

    def feed(self, data: bytes | bytearray | memoryview, t_ns: int = 0) -> list[Pd6Ensemble]:
        out: list[Pd6Ensemble] = []
        c = self.counters
        for line in self.lines.feed(data):
            c.lines += 1
            try:
                s = parse_sentence(line)
            except Pd6Error as exc:
                if str(exc).startswith("unknown sentence"):
                    c.unknown += 1
                else:
                    c.invalid += 1
                c.last_error = str(exc)
                continue
            c.sentences += 1
            kind = (
                s.kind if isinstance(s, (VelocityLine, DistanceLine)) else "SA" if isinstance(s, AttitudeLine) else "TS"
            )
            cur = self._current.sentences
            if kind in self._STARTERS and (any(k in cur for k in self._BOTTOM) or kind in cur):
                out.append(self._emit())
                cur = self._current.sentences
            if not cur:
                self._current.t_ns = int(t_ns)
            cur[kind] = s
            if kind == "BD":
                out.append(self._emit())
        return out

    def _emit(self) -> Pd6Ensemble:
        ens, self._current = self._current, Pd6Ensemble()
        self.counters.ensembles += 1
        return ens
