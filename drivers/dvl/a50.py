"""Water Linked DVL A50 TCP JSON API (port 16171, one JSON object per line; docs/protocols.md 2.1).

Reports from the DVL, by ``type``:

- ``velocity`` / ``velocity_water``: :class:`VelocityReport`, velocities in m/s in the DVL frame
  (x forward = LED side, y right, z down) or its vehicle frame when the DVL has a
  ``mounting_rotation_offset``; 3x3 covariance (m/s)^2; ``fom`` m/s; ``altitude`` m;
  ``time_of_validity`` / ``time_of_transmission`` Unix microseconds on the DVL clock.
- ``position_local``: :class:`DeadReckoningReport`, metres in the frame fixed at the last reset
  (z down), attitude in degrees, ``ts`` Unix seconds on the DVL clock.
- ``response``: :class:`Response` to a command (``{"command": name, "parameters": {...}}``).

:class:`A50Stream` turns received bytes into these objects: bounded lines, garbage JSON and
malformed reports are counted and skipped, never raised. :class:`CommandTracker` matches
responses to the commands sent, in order per command name. :class:`DeviceClock` maps the
DVL's Unix-microsecond stamps onto the bus clock without trusting the DVL's clock.
"""

from __future__ import annotations

import json
import math
import threading
import time
from collections import deque
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from drivers.dvl.lines import LineFramer

#: Commands of the json_v3.x API (docs/protocols.md 2.1). Others are sent as given.
COMMANDS = frozenset(
    {
        "reset_dead_reckoning",
        "calibrate_gyro",
        "trigger_ping",
        "get_config",
        "set_config",
        "get_version_info",
        "set_time_ntp",
        "get_time_ntp",
        "set_time_manual",
        "get_time_status",
        "force_sync_ntp",
    }
)
CONFIG_KEYS = frozenset(
    {
        "speed_of_sound",
        "acoustic_enabled",
        "dark_mode_enabled",
        "mounting_rotation_offset",
        "range_mode",
        "periodic_cycling_enabled",
    }
)
MAX_LINE = 16384  # a velocity report is ~1.3 kB


class A50Error(ValueError):
    """A line that is not a well-formed A50 message."""


@dataclass(frozen=True)
class Transducer:
    """One beam of a velocity report (``id`` zero-based: transducer number - 1)."""

    id: int
    velocity_mps: float
    distance_m: float
    rssi_dbm: float
    nsd_dbm: float
    beam_valid: bool


@dataclass(frozen=True)
class VelocityReport:
    """A velocity-and-transducer report (DVL/vehicle frame, FRD; SI units)."""

    vx: float
    vy: float
    vz: float
    velocity_valid: bool
    fom: float = math.nan
    covariance: tuple[float, ...] | None = None  # 9 values, row-major, (m/s)^2
    altitude_m: float = math.nan
    status: int = 0
    time_of_validity_us: int | None = None
    time_of_transmission_us: int | None = None
    time_since_last_ms: float = math.nan
    transducers: tuple[Transducer, ...] = ()
    tracking_mode: str = ""
    report_type: str = "velocity"
    format: str = ""

    @property
    def velocity(self) -> np.ndarray:
        return np.array([self.vx, self.vy, self.vz], dtype=float)

    def covariance_matrix(self) -> np.ndarray | None:
        return None if self.covariance is None else np.array(self.covariance, dtype=float).reshape(3, 3)

    @property
    def high_temperature(self) -> bool:
        """Status bit 0: thermal shutdown is imminent."""
        return bool(self.status & 1)

    @property
    def water_track(self) -> bool:
        return self.report_type == "velocity_water" or self.tracking_mode == "water"


@dataclass(frozen=True)
class DeadReckoningReport:
    """A ``position_local`` report: position (m, z down) and attitude (deg) since the last reset."""

    ts_s: float
    x: float
    y: float
    z: float
    std_m: float
    roll_deg: float
    pitch_deg: float
    yaw_deg: float
    status: int = 0
    format: str = ""


@dataclass(frozen=True)
class Response:
    """The DVL's answer to a command."""

    response_to: str
    success: bool
    error_message: str = ""
    result: Any = None
    format: str = ""


Message = VelocityReport | DeadReckoningReport | Response


# --- field helpers ----------------------------------------------------------------------------


def _number(obj: dict, key: str, *, required: bool = True, finite: bool = False) -> float:
    if key not in obj:
        if required:
            raise A50Error(f"missing '{key}'")
        return math.nan
    v = obj[key]
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise A50Error(f"'{key}' is {type(v).__name__}, expected a number")
    try:
        x = float(v)
    except OverflowError:
        raise A50Error(f"'{key}' overflows a float") from None
    if finite and not math.isfinite(x):
        raise A50Error(f"'{key}' is not finite")
    return x


def _integer(obj: dict, key: str, *, required: bool = False) -> int | None:
    if key not in obj:
        if required:
            raise A50Error(f"missing '{key}'")
        return None
    v = obj[key]
    if isinstance(v, bool):
        raise A50Error(f"'{key}' is a bool, expected an integer")
    if isinstance(v, float) and v.is_integer() and math.isfinite(v):
        v = int(v)
    if not isinstance(v, int):
        raise A50Error(f"'{key}' is {type(v).__name__}, expected an integer")
    return v


def _boolean(obj: dict, key: str, *, required: bool = True, default: bool = False) -> bool:
    if key not in obj:
        if required:
            raise A50Error(f"missing '{key}'")
        return default
    v = obj[key]
    if not isinstance(v, bool):
        raise A50Error(f"'{key}' is {type(v).__name__}, expected true/false")
    return v


def _string(obj: dict, key: str) -> str:
    v = obj.get(key, "")
    return v if isinstance(v, str) else ""


def _covariance(v: Any) -> tuple[float, ...] | None:
    """A 3x3 list of lists (or a flat list of 9) of numbers; anything else -> None."""
    if not isinstance(v, list):
        return None
    flat: list[Any] = []
    if len(v) == 3 and all(isinstance(r, list) and len(r) == 3 for r in v):
        for r in v:
            flat.extend(r)
    elif len(v) == 9:
        flat = list(v)
    else:
        return None
    if not all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in flat):
        return None
    return tuple(float(x) for x in flat)


def _transducers(v: Any) -> tuple[Transducer, ...]:
    if not isinstance(v, list):
        return ()
    out = []
    for t in v[:8]:
        if not isinstance(t, dict):
            continue
        try:
            out.append(
                Transducer(
                    int(_integer(t, "id", required=True) or 0),
                    _number(t, "velocity"),
                    _number(t, "distance"),
                    _number(t, "rssi", required=False),
                    _number(t, "nsd", required=False),
                    _boolean(t, "beam_valid", required=False),
                )
            )
        except A50Error:
            continue
    return tuple(out)


# --- parsing ----------------------------------------------------------------------------------


def parse_velocity(obj: dict) -> VelocityReport:
    valid = _boolean(obj, "velocity_valid")
    vx, vy, vz = (_number(obj, k, finite=valid) for k in ("vx", "vy", "vz"))
    return VelocityReport(
        vx=vx,
        vy=vy,
        vz=vz,
        velocity_valid=valid,
        fom=_number(obj, "fom", required=False),
        covariance=_covariance(obj.get("covariance")),
        altitude_m=_number(obj, "altitude", required=False),
        status=_integer(obj, "status") or 0,
        time_of_validity_us=_integer(obj, "time_of_validity"),
        time_of_transmission_us=_integer(obj, "time_of_transmission"),
        time_since_last_ms=_number(obj, "time", required=False),
        transducers=_transducers(obj.get("transducers")),
        tracking_mode=_string(obj, "tracking_mode"),
        report_type=_string(obj, "type") or "velocity",
        format=_string(obj, "format"),
    )


def parse_dead_reckoning(obj: dict) -> DeadReckoningReport:
    return DeadReckoningReport(
        ts_s=_number(obj, "ts", finite=True),
        x=_number(obj, "x", finite=True),
        y=_number(obj, "y", finite=True),
        z=_number(obj, "z", finite=True),
        std_m=_number(obj, "std", required=False),
        roll_deg=_number(obj, "roll", finite=True),
        pitch_deg=_number(obj, "pitch", finite=True),
        yaw_deg=_number(obj, "yaw", finite=True),
        status=_integer(obj, "status") or 0,
        format=_string(obj, "format"),
    )


def parse_response(obj: dict) -> Response:
    name = obj.get("response_to")
    if not isinstance(name, str):
        raise A50Error("response without a 'response_to' string")
    return Response(
        name, _boolean(obj, "success"), _string(obj, "error_message"), obj.get("result"), _string(obj, "format")
    )


def parse_message(obj: Any) -> Message:
    """One decoded JSON object -> a typed message. Raises :class:`A50Error`."""
    if not isinstance(obj, dict):
        raise A50Error(f"expected a JSON object, got {type(obj).__name__}")
    kind = obj.get("type")
    if kind in ("velocity", "velocity_water"):
        return parse_velocity(obj)
    if kind == "position_local":
        return parse_dead_reckoning(obj)
    if kind == "response":
        return parse_response(obj)
    raise A50Error(f"unknown report type {kind!r}")


def parse_line(line: bytes | str) -> Message:
    """One line of the stream -> a typed message. Raises :class:`A50Error` on anything else."""
    if isinstance(line, (bytes, bytearray)):
        if len(line) > MAX_LINE:
            raise A50Error(f"line of {len(line)} bytes exceeds {MAX_LINE}")
        try:
            text = bytes(line).decode("utf-8")
        except UnicodeDecodeError as exc:
            raise A50Error(f"not UTF-8: {exc}") from None
    else:
        text = line
    try:
        obj = json.loads(text)
    except (ValueError, RecursionError) as exc:  # JSONDecodeError is a ValueError; so is an int-digits limit
        raise A50Error(f"not JSON: {exc.__class__.__name__}: {str(exc)[:80]}") from None
    return parse_message(obj)


def encode_command(name: str, parameters: dict | None = None) -> bytes:
    """``{"command": name[, "parameters": {...}]}\\n`` (set_config keys are checked)."""
    if not name or not isinstance(name, str):
        raise ValueError("command name must be a non-empty string")
    if name == "set_config":
        unknown = set(parameters or {}) - CONFIG_KEYS
        if unknown or not parameters:
            raise ValueError(f"set_config needs parameters from {sorted(CONFIG_KEYS)}; unknown: {sorted(unknown)}")
    obj: dict[str, Any] = {"command": name}
    if parameters:
        obj["parameters"] = parameters
    return (json.dumps(obj, separators=(",", ":")) + "\n").encode("utf-8")


# --- stream -----------------------------------------------------------------------------------


@dataclass
class A50Counters:
    lines: int = 0
    velocity: int = 0
    dead_reckoning: int = 0
    responses: int = 0
    garbage: int = 0  # not UTF-8 / not JSON
    invalid: int = 0  # JSON but not a well-formed report
    unknown_type: int = 0
    last_error: str = ""


class A50Stream:
    """Bytes from the A50 -> typed messages. Never raises; counts what it skips."""

    def __init__(self, max_line: int = MAX_LINE) -> None:
        self.lines = LineFramer(max_line)
        self.counters = A50Counters()

    def reset(self) -> None:
        self.lines.reset()

    def feed(self, data: bytes | bytearray | memoryview) -> list[Message]:
        out: list[Message] = []
        c = self.counters
        for line in self.lines.feed(data):
            c.lines += 1
            try:
                text = line.decode("utf-8")
                obj = json.loads(text)
            except (ValueError, RecursionError) as exc:
                c.garbage += 1
                c.last_error = f"garbage line ({len(line)} bytes): {exc.__class__.__name__}"
                continue
            try:
                msg = parse_message(obj)
            except A50Error as exc:
                if isinstance(obj, dict) and obj.get("type") not in (
                    "velocity",
                    "velocity_water",
                    "position_local",
                    "response",
                ):
                    c.unknown_type += 1
                else:
                    c.invalid += 1
                c.last_error = f"bad report: {exc}"
                continue
            if isinstance(msg, VelocityReport):
                c.velocity += 1
            elif isinstance(msg, DeadReckoningReport):
                c.dead_reckoning += 1
            else:
                c.responses += 1
            out.append(msg)
        return out

    @property
    def overlong(self) -> int:
        return self.lines.counters.overlong


# --- command/response matching ----------------------------------------------------------------


@dataclass
class PendingCommand:
    name: str
    sent_mono: float
    done: threading.Event = field(default_factory=threading.Event)
    response: Response | None = None

    def wait(self, timeout: float | None = None) -> Response | None:
        """The response, or None when it did not come in time (or the link dropped)."""
        self.done.wait(timeout)
        return self.response


class CommandTracker:
    """Matches responses to commands by name, oldest first; thread-safe; bounded."""

    def __init__(self, max_pending: int = 64) -> None:
        self._pending: dict[str, deque[PendingCommand]] = {}
        self._lock = threading.Lock()
        self.max_pending = max_pending
        self.unmatched = 0
        self.expired = 0

    def add(self, name: str) -> PendingCommand:
        cmd = PendingCommand(name, time.monotonic())
        with self._lock:
            q = self._pending.setdefault(name, deque())
            if sum(len(v) for v in self._pending.values()) >= self.max_pending:
                old = q.popleft() if q else None
                if old is not None:
                    self.expired += 1
                    old.done.set()
            q.append(cmd)
        return cmd

    def resolve(self, resp: Response) -> PendingCommand | None:
        with self._lock:
            q = self._pending.get(resp.response_to)
            if not q:
                self.unmatched += 1
                return None
            cmd = q.popleft()
        cmd.response = resp
        cmd.done.set()
        return cmd

    def discard(self, cmd: PendingCommand, response: Response) -> None:
        """Answer ``cmd`` locally (it could not be sent) and stop waiting for the device."""
        with self._lock:
            q = self._pending.get(cmd.name)
            if q and cmd in q:
                q.remove(cmd)
        cmd.response = response
        cmd.done.set()

    def expire(self, older_than_s: float) -> int:
        """Give up on commands waiting longer than ``older_than_s``; returns how many."""
        now = time.monotonic()
        n = 0
        with self._lock:
            for q in self._pending.values():
                while q and now - q[0].sent_mono > older_than_s:
                    q.popleft().done.set()
                    n += 1
        self.expired += n
        return n

    def fail_all(self) -> None:
        """The link dropped: wake every waiter with no response."""
        with self._lock:
            pending = [c for q in self._pending.values() for c in q]
            self._pending.clear()
        for c in pending:
            c.done.set()

    @property
    def pending(self) -> int:
        with self._lock:
            return sum(len(q) for q in self._pending.values())


# --- time -------------------------------------------------------------------------------------


class DeviceClock:
    """Maps device Unix-time stamps onto the bus clock.

    Each report with a transmission stamp gives a sample ``rx_ns - device_tx_ns`` = clock offset
    + network latency. The offset estimate is the minimum over the last ``window`` samples
    (latency is never negative, so the minimum is the least delayed one). A sample more than
    ``jump_s`` away from the estimate means the device clock was stepped (NTP): the window
    restarts. Nothing here trusts the DVL's clock to be set: only its rate.
    """

    def __init__(self, window: int = 50, jump_s: float = 1.0) -> None:
        self._samples: deque[int] = deque(maxlen=window)
        self._jump_ns = int(jump_s * 1e9)
        self.offset_ns: int | None = None
        self.steps = 0

    def observe(self, rx_ns: int, device_ns: int) -> None:
        sample = int(rx_ns) - int(device_ns)
        if self.offset_ns is not None and abs(sample - self.offset_ns) > self._jump_ns:
            self._samples.clear()
            self.steps += 1
        self._samples.append(sample)
        self.offset_ns = min(self._samples)

    def to_bus_ns(self, device_ns: int, fallback_ns: int) -> int:
        if self.offset_ns is None:
            return int(fallback_ns)
        return int(device_ns) + self.offset_ns

    def reset(self) -> None:
        self._samples.clear()
        self.offset_ns = None


def velocity_stamp_ns(report: VelocityReport, rx_ns: int, clock: DeviceClock) -> int:
    """Bus-clock time of validity of a velocity report (centre of the ping).

    With both device stamps: the offset is learnt from the transmission stamp and applied to
    the validity stamp. With only ``time_of_validity``: reception minus nothing (no offset).
    Without stamps: the reception time.
    """
    tov, tot = report.time_of_validity_us, report.time_of_transmission_us
    if tot is not None:
        clock.observe(rx_ns, tot * 1000)
    if tov is None:
        return int(rx_ns)
    stamp = clock.to_bus_ns(tov * 1000, rx_ns)
    return min(stamp, int(rx_ns))  # a measurement is never later than its reception
