"""``ArduSubLink``: THE MAVLink connection between the companion and ArduSub.

One object owns the pymavlink connection of a process and everything that belongs to the link
rather than to a single user of it:

- identity: we are ``source_system``/``source_component`` from config (vehicle sysid 1, compid
  197 VIO by default; never 255, the GCS id), MAVLink 2, ardupilotmega dialect;
- heartbeats ``MAV_TYPE_ONBOARD_CONTROLLER`` / ``MAV_AUTOPILOT_INVALID`` at ``heartbeat_hz``;
- autopilot liveness from its HEARTBEAT (``connected``; ``lost`` after ``heartbeat_timeout_s``),
  reboot detection (its clock jumping back), re-requests after either;
- message intervals (``MAV_CMD_SET_MESSAGE_INTERVAL``) for the IMU, ATTITUDE, the pressure
  message and SYSTEM_TIME, re-asserted every ``interval_refresh_s`` (other clients change them);
- AUTOPILOT_VERSION (``MAV_CMD_REQUEST_MESSAGE`` 148, falling back to
  ``MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES``): :attr:`firmware`, :attr:`capabilities`,
  :attr:`has_odometry` so an output can adapt (ArduSub 4.1 has no ODOMETRY);
- the clock offset (:class:`~drivers.ardusub.timesync.TimeSync`) from TIMESYNC round trips and
  receipt bounds, used by :meth:`stamp` to put autopilot stamps on the run clock;
- reopening the transport with exponential backoff (the loop of :mod:`drivers.loop`) when it fails
  (serial unplugged, TCP reset, no heartbeat on a TCP/serial link).

Users share it: register callbacks with :meth:`on` (they run on the reader thread: keep them
short, they never see an exception of another callback), send with :meth:`send` (any
``<message>_send`` of the dialect, or a message object) or hold the encoder under the lock with
:meth:`locked`. Malformed bytes (BAD_DATA), unknown message ids and our own echoed messages are
counted and skipped; nothing raised by the transport or a callback escapes the reader loop.
"""

from __future__ import annotations

import contextlib
import logging
import threading
import time
from collections import Counter, deque
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from typing import Any

from drivers.ardusub import mav as mavmod
from drivers.ardusub import signing
from drivers.ardusub.telemetry import CLOCK_MESSAGES, autopilot_time_ns
from drivers.ardusub.timesync import TimeSync
from drivers.loop import DriverLoop, LoopCounters
from onboard.clock import Clock
from onboard.config import AutopilotConfig

log = logging.getLogger("oasis.ardusub")
ml = mavmod.mavlink

MessageCallback = Callable[[Any, int], None]

WAITING, CONNECTED, LOST = "waiting", "connected", "lost"
_NOT_AUTOPILOT_TYPES = {
    ml.MAV_TYPE_GCS,
    ml.MAV_TYPE_ONBOARD_CONTROLLER,
    ml.MAV_TYPE_GIMBAL,
    ml.MAV_TYPE_ADSB,
    getattr(ml, "MAV_TYPE_CAMERA", 30),
}
_VERSION_RETRY_S = 5.0
_MAX_PENDING_TIMESYNC = 16
_MAX_DRAIN = 2000
VERSION_WAIT_S = 10.0  # how long a new session waits for AUTOPILOT_VERSION before the output picks a message anyway


@dataclass(frozen=True, order=True)
class FirmwareVersion:
    """Flight software version from AUTOPILOT_VERSION."""

    major: int
    minor: int
    patch: int
    release: str = field(default="official", compare=False)

    def __str__(self) -> str:
        tag = "" if self.release == "official" else f"-{self.release}"
        return f"{self.major}.{self.minor}.{self.patch}{tag}"

    @staticmethod
    def from_flight_sw_version(value: int) -> FirmwareVersion:
        major, minor, patch, kind = mavmod.version_tuple(value)
        return FirmwareVersion(major, minor, patch, mavmod.FIRMWARE_TYPES.get(kind, f"type{kind}"))


@dataclass
class LinkCounters(LoopCounters):
    """What went over the link since start (monotonic counts); opening the transport is the loop's connect."""

    received: int = 0
    bad_data: int = 0
    unknown: int = 0
    own_echo: int = 0
    callback_failures: int = 0
    parse_failures: int = 0
    sent: int = 0
    send_failures: int = 0
    heartbeats_sent: int = 0
    timesync_sent: int = 0
    timesync_answers: int = 0
    timesync_foreign: int = 0
    interval_requests: int = 0
    transport_failures: int = 0
    heartbeat_losses: int = 0
    autopilot_reboots: int = 0
    acks: Counter = field(default_factory=Counter)  # (command, result) -> count
    by_type: Counter = field(default_factory=Counter)


@dataclass(frozen=True)
class Autopilot:
    """The vehicle's autopilot as identified from its HEARTBEAT."""

    system: int
    component: int
    mav_type: int
    autopilot: int


class _Transport:
    """An open pymavlink connection as a :class:`drivers.loop.Link`: a read is a batch of (message, receive
    time) parsed from what arrived within the poll period."""

    def __init__(self, link: ArduSubLink, conn: Any, poll_s: float = 0.05) -> None:
        self.link = link
        self.conn = conn
        self.name = link.config.endpoint
        self.poll_s = poll_s

    def read(self, timeout_s: float | None = None) -> list[tuple[Any, int]] | None:
        """Wait up to the poll period for bytes, then parse what is there. A parser error on hostile input is
        counted (``parse_failures``) and ends the batch; a transport failure raises ConnectionError."""
        link, conn, out = self.link, self.conn, []
        wait_s = self.poll_s if timeout_s is None else timeout_s
        try:
            if wait_s > 0:
                try:
                    conn.select(wait_s)
                except ValueError as exc:  # select on a closed descriptor
                    raise OSError(str(exc)) from exc
            for _ in range(_MAX_DRAIN):
                msg = conn.recv_msg()
                if msg is None:
                    break
                out.append((msg, link.clock.now_ns()))
        except (OSError, ConnectionError) as exc:  # serial.SerialException is an OSError
            link.counters.transport_failures += 1
            link.counters.last_error = f"transport: {exc.__class__.__name__}: {exc}"
            log.warning("ardusub link: %s; reopening", link.counters.last_error)
            raise ConnectionError(link.counters.last_error) from exc
        except Exception as exc:  # a pymavlink parser bug on hostile input: count, keep going
            link.counters.parse_failures += 1
            link.counters.last_error = f"parse: {exc.__class__.__name__}: {exc}"
        return out or None

    def close(self) -> None:
        self.link._close()


class ArduSubLink:
    """The shared MAVLink link to ArduSub (see module docstring).

    ``connection`` injects an already-open pymavlink connection (tests, a .tlog via
    :meth:`ingest`); otherwise ``config.endpoint`` is opened by :meth:`start`.
    """

    def __init__(self, config: AutopilotConfig, clock: Clock, *, connection: Any = None) -> None:
        if config.source_system == 255:
            raise ValueError("autopilot.source_system 255 is the GCS id; use the vehicle's (1)")
        self.config = config
        self.clock = clock
        self.counters = LinkCounters()
        self.timesync = TimeSync(window_s=config.timesync_window_s, max_rtt_s=config.timesync_max_rtt_s)
        self.state = WAITING
        self.autopilot: Autopilot | None = None
        self.firmware: FirmwareVersion | None = None
        self.capabilities: int | None = None
        self.last_heartbeat_ns: int | None = None
        self._conn = connection
        self._injected = connection is not None  # the first session uses it instead of opening the endpoint
        self.loop = DriverLoop(
            "ardusub link",
            self,
            lambda _stream, _msg: None,
            clock,
            reconnect_max_s=config.reconnect_max_s,
            data_timeout_s=None,
            counters=self.counters,
            logger=log,
        )
        self._kind = mavmod.scheme_of(config.endpoint)
        self._send_lock = threading.RLock()
        self._cb_lock = threading.Lock()
        self._callbacks: dict[str, list[MessageCallback]] = {}
        self._intervals: dict[int, float] = {}
        self._stop = threading.Event()
        self._threads: list[threading.Thread] = []
        self._pending_timesync: deque[int] = deque(maxlen=_MAX_PENDING_TIMESYNC)
        self._pending_commands: dict[int, deque] = {}
        self._reopen = threading.Event()
        self._intervals_due = True
        self._last_reboot_count = 0
        self._lost_since_ns: int | None = None
        self.session = 0  # see :meth:`_new_session`
        self._session_started_ns = clock.now_ns()
        self._clock_confirmed = False  # an autopilot clock stamp arrived since the session began
        self._statustext_id = 0
        for msg_id, hz in self._default_intervals():
            self._intervals[msg_id] = hz

    # --- configuration ------------------------------------------------------------------------
    def _default_intervals(self) -> list[tuple[int, float]]:
        c = self.config
        imu = "RAW_IMU" if c.imu_message == "auto" else c.imu_message
        return [
            (_msg_id(imu), c.imu_rate_hz),
            (ml.MAVLINK_MSG_ID_ATTITUDE, c.attitude_rate_hz),
            (_msg_id(c.pressure_message), c.pressure_rate_hz),
            (ml.MAVLINK_MSG_ID_SYSTEM_TIME, 1.0),
        ]

    def request_interval(self, message: str | int, rate_hz: float) -> None:
        """Ask for ``message`` at ``rate_hz`` (0 = the autopilot's default, <0 = off); re-asserted periodically."""
        msg_id = _msg_id(message)
        self._intervals[msg_id] = float(rate_hz)
        self._send_interval(msg_id, float(rate_hz))

    @property
    def target_system(self) -> int:
        return self.autopilot.system if self.autopilot else self.config.target_system

    @property
    def target_component(self) -> int:
        return self.autopilot.component if self.autopilot else 1

    @property
    def connected(self) -> bool:
        return self.state == CONNECTED

    @property
    def has_odometry(self) -> bool | None:
        """Whether ODOMETRY (331) is accepted: ArduSub >= 4.5 (4.1 lists it unsupported); None until known."""
        return None if self.firmware is None else (self.firmware.major, self.firmware.minor) >= (4, 5)

    @property
    def has_highres_imu(self) -> bool | None:
        """HIGHRES_IMU exists in ArduSub >= 4.5 builds (not 4.1); None until the version is known."""
        return self.has_odometry

    def _new_session(self, why: str) -> None:
        """The autopilot may not be the one we talked to (transport reopened, heartbeat back after a loss,
        reboot): its clock must be confirmed again before anything stamped is sent (:meth:`output_blocker`)."""
        self.session += 1
        self._clock_confirmed = False
        self._session_started_ns = self.clock.now_ns()
        log.info("ardusub link session %d: %s", self.session, why)

    def output_blocker(self, need_version: bool = False) -> str | None:
        """Why a position must not be sent now, or None.

        After every new :attr:`session` (the transport reopened, the heartbeat came back after a loss,
        a reboot) nothing stamped may go out until a telemetry stamp of the autopilot's clock has arrived
        in that session (a reboot shows there, and resets the clock offset) and the offset is known again;
        with ``need_version`` (the output's ``auto`` message choice) also until AUTOPILOT_VERSION is known.
        """
        if self.state != CONNECTED:
            return "no autopilot heartbeat"
        if not self._clock_confirmed or self.timesync.offset_ns is None:
            return "waiting for the autopilot clock"
        if (
            need_version
            and self.firmware is None
            and self.clock.now_ns() - self._session_started_ns < int(VERSION_WAIT_S * 1e9)
        ):
            return "waiting for the autopilot firmware version"
        return None  # (an autopilot that never tells its version gets VISION_POSITION_ESTIMATE after VERSION_WAIT_S)

    def statustext(self, severity: int, text: str) -> bool:
        """STATUSTEXT ``text``: one message when it fits 50 characters, else MAVLink 2 chunks (one ``id``,
        ``chunk_seq`` 0..n, a NUL in the last) so a ground station reassembles it. True when all went out."""
        with self._send_lock:
            self._statustext_id = self._statustext_id % 0xFFFF + 1
            msgs = mavmod.statustext_messages(severity, text, self._statustext_id)
        return all([self.send(m) for m in msgs])

    def capability_names(self) -> list[str]:
        return mavmod.capability_names(self.capabilities or 0)

    # --- callbacks ------------------------------------------------------------------------------
    def on(self, msg_type: str, callback: MessageCallback) -> tuple[str, MessageCallback]:
        """Call ``callback(msg, recv_ns)`` for every message of ``msg_type`` ("*" = all), on the reader thread."""
        with self._cb_lock:
            self._callbacks.setdefault(msg_type, []).append(callback)
        return (msg_type, callback)

    def off(self, handle: tuple[str, MessageCallback]) -> None:
        msg_type, callback = handle
        with self._cb_lock:
            cbs = self._callbacks.get(msg_type, [])
            if callback in cbs:
                cbs.remove(callback)

    # --- sending --------------------------------------------------------------------------------
    @contextlib.contextmanager
    def locked(self) -> Iterator[Any]:
        """The pymavlink encoder (``conn.mav``) under the send lock, or None while the transport is down."""
        with self._send_lock:
            yield self._conn.mav if self._conn is not None else None

    def send(self, what: str | Any, *args: Any, **kwargs: Any) -> bool:
        """Send ``what``: a dialect send function name (``"vision_position_estimate"`` or
        ``"vision_position_estimate_send"``) called with ``args``, or a pymavlink message object.

        Thread-safe. Returns False (and counts it) when the transport is down or fails; raises
        ValueError for a name the dialect does not have (a programming error).
        """
        with self._send_lock:
            conn = self._conn
            if conn is None:
                self.counters.send_failures += 1
                return False
            try:
                if isinstance(what, str):
                    name = what if what.endswith("_send") else what + "_send"
                    fn = getattr(conn.mav, name, None)
                    if fn is None:
                        raise ValueError(f"the {mavmod.DIALECT} dialect has no message {what!r}")
                    fn(*args, **kwargs)
                else:
                    conn.mav.send(what)
            except (OSError, ConnectionError) as exc:
                self.counters.send_failures += 1
                self.counters.last_error = f"send: {exc}"
                self._reopen.set()
                return False
        self.counters.sent += 1
        return True

    def command(self, command: int, *params: float) -> bool:
        """COMMAND_LONG to the autopilot (params padded to 7); its COMMAND_ACK is counted."""
        p = [float(x) for x in params] + [0.0] * (7 - len(params))
        self._pending_commands.setdefault(command, deque(maxlen=64)).append(self.clock.now_ns())
        return self.send("command_long", self.target_system, self.target_component, command, 0, *p[:7])

    def _send_interval(self, msg_id: int, rate_hz: float) -> None:
        interval_us = -1.0 if rate_hz < 0 else 0.0 if rate_hz == 0 else 1e6 / rate_hz
        if self.command(ml.MAV_CMD_SET_MESSAGE_INTERVAL, msg_id, interval_us):
            self.counters.interval_requests += 1

    def _send_heartbeat(self) -> None:
        if self.send("heartbeat", ml.MAV_TYPE_ONBOARD_CONTROLLER, ml.MAV_AUTOPILOT_INVALID, 0, 0, ml.MAV_STATE_ACTIVE):
            self.counters.heartbeats_sent += 1

    def _send_timesync(self) -> None:
        t0 = self.clock.now_ns()
        self._pending_timesync.append(t0)
        if self.send("timesync", 0, t0):
            self.counters.timesync_sent += 1

    def _request_version(self, attempt: int) -> None:
        if attempt % 2 == 0:
            self.command(ml.MAV_CMD_REQUEST_MESSAGE, ml.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
        else:
            self.command(ml.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES, 1)

    # --- receiving ------------------------------------------------------------------------------
    def stamp(self, msg: Any, recv_ns: int) -> tuple[int, bool]:
        """(run-clock stamp ns, synced) of a message: its autopilot stamp mapped through the
        clock offset, never later than its arrival; the arrival time when unsynced/unstamped."""
        t_ap = autopilot_time_ns(msg)
        if t_ap is None:
            return recv_ns, False
        t = self.timesync.to_run_ns(t_ap, recv_ns)
        return (recv_ns, False) if t is None else (t, True)

    def ingest(self, msg: Any, recv_ns: int) -> None:
        """Handle one parsed message received at ``recv_ns`` (run clock). Never raises."""
        c = self.counters
        try:
            kind = msg.get_type()
        except Exception:  # not a pymavlink message at all
            c.parse_failures += 1
            return
        if kind == "BAD_DATA":
            c.bad_data += 1
            return
        if kind.startswith("UNKNOWN_"):
            c.unknown += 1
            return
        try:
            src, comp = msg.get_srcSystem(), msg.get_srcComponent()
        except Exception:
            c.parse_failures += 1
            return
        if src == self.config.source_system and comp == self.config.source_component:
            c.own_echo += 1
            return
        c.received += 1
        c.by_type[kind] += 1
        try:
            self._track(msg, kind, src, comp, recv_ns)
        except Exception as exc:  # a malformed field value must not stop the loop
            c.parse_failures += 1
            c.last_error = f"{kind}: {exc.__class__.__name__}: {exc}"
            return
        with self._cb_lock:
            cbs = list(self._callbacks.get(kind, ())) + list(self._callbacks.get("*", ()))
        for cb in cbs:
            try:
                cb(msg, recv_ns)
            except Exception as exc:
                c.callback_failures += 1
                c.last_error = f"callback on {kind}: {exc.__class__.__name__}: {exc}"
                log.warning("ardusub link: %s", c.last_error)

    def from_autopilot(self, msg: Any) -> bool:
        """Whether a message comes from the vehicle's autopilot (before its first heartbeat:
        from ``target_system`` / component 1)."""
        src, comp = msg.get_srcSystem(), msg.get_srcComponent()
        if self.autopilot is None:
            return src == self.config.target_system and comp == 1
        return self._is_autopilot(src, comp)

    def _is_autopilot(self, src: int, comp: int) -> bool:
        ap = self.autopilot
        return ap is not None and src == ap.system and comp == ap.component

    def _track(self, msg: Any, kind: str, src: int, comp: int, recv_ns: int) -> None:
        if kind == "HEARTBEAT":
            if (
                src == self.config.target_system
                and msg.autopilot != ml.MAV_AUTOPILOT_INVALID
                and msg.type not in _NOT_AUTOPILOT_TYPES
            ):
                if self.autopilot is None or (self.autopilot.system, self.autopilot.component) != (src, comp):
                    self.autopilot = Autopilot(src, comp, int(msg.type), int(msg.autopilot))
                    log.info("autopilot sysid %d compid %d type %d", src, comp, msg.type)
                self.last_heartbeat_ns = recv_ns
                if self.state != CONNECTED:
                    log.info("ardusub link %s (after %s)", CONNECTED, self.state)
                    if self.state == LOST:
                        self._new_session("autopilot heartbeat back after a loss")
                    self.state = CONNECTED
                    self._intervals_due = True
                    self._lost_since_ns = None
            return
        if not self.from_autopilot(msg):
            return
        if kind == "TIMESYNC":
            self._on_timesync(msg, recv_ns)
        elif kind == "AUTOPILOT_VERSION":
            self.firmware = FirmwareVersion.from_flight_sw_version(msg.flight_sw_version)
            self.capabilities = int(msg.capabilities)
            log.info("autopilot firmware %s, capabilities %s", self.firmware, ",".join(self.capability_names()))
        elif kind == "COMMAND_ACK":
            self.counters.acks[(int(msg.command), int(msg.result))] += 1
            pending = self._pending_commands.get(int(msg.command))
            if pending:
                pending.popleft()
            if msg.result not in (ml.MAV_RESULT_ACCEPTED, getattr(ml, "MAV_RESULT_IN_PROGRESS", 5)):
                log.info("autopilot refused command %d (result %d)", msg.command, msg.result)
        t_ap = autopilot_time_ns(msg) if kind in CLOCK_MESSAGES else None
        if t_ap is not None:
            self.timesync.observe(t_ap, recv_ns)
            if self.timesync.resets != self._last_reboot_count:
                self._last_reboot_count = self.timesync.resets
                self.counters.autopilot_reboots += 1
                self._intervals_due = True
                self.firmware = None
                self._new_session("autopilot clock went backwards: reboot")
                log.warning("autopilot clock went backwards: reboot assumed, re-requesting streams")
            self._clock_confirmed = True

    def _on_timesync(self, msg: Any, recv_ns: int) -> None:
        tc1, ts1 = int(msg.tc1), int(msg.ts1)
        if tc1 == 0:
            # the autopilot asks: ts1 is its clock now (a receipt bound); answer with ours
            self.timesync.observe(ts1, recv_ns)
            self.send("timesync", self.clock.now_ns(), ts1)
            return
        if ts1 in self._pending_timesync:
            self._pending_timesync.remove(ts1)
            self.counters.timesync_answers += 1
            self.timesync.round_trip(ts1, tc1, recv_ns)
        else:
            self.counters.timesync_foreign += 1

    # --- lifecycle ------------------------------------------------------------------------------
    def start(self) -> ArduSubLink:
        """Start the reader and housekeeping threads (the transport opens in the background)."""
        if self._threads:
            return self
        self._stop.clear()
        self._threads = [
            threading.Thread(target=self._reader, name="oasis-mavlink-rx", daemon=True),
            threading.Thread(target=self._housekeeping, name="oasis-mavlink-hk", daemon=True),
        ]
        for t in self._threads:
            t.start()
        return self

    def stop(self, timeout: float = 2.0) -> None:
        self._stop.set()
        for t in self._threads:
            if t.is_alive():
                t.join(timeout)
        self._threads = []
        self._close()

    def __enter__(self) -> ArduSubLink:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def wait_connected(self, timeout_s: float) -> bool:
        end = time.monotonic() + timeout_s
        while time.monotonic() < end and not self._stop.is_set():
            if self.connected:
                return True
            time.sleep(0.01)
        return self.connected

    def _close(self) -> None:
        with self._send_lock:
            conn, self._conn = self._conn, None
        if conn is not None:
            try:
                conn.close()
            except Exception:
                pass

    # --- the Device of drivers.loop (the reader thread) -------------------------------------------
    @property
    def target(self) -> str:
        return self.config.endpoint

    def connect(self, stop: threading.Event) -> _Transport:
        if self._injected:
            self._injected = False
            return _Transport(self, self._conn)
        conn = mavmod.open_connection(self.config.endpoint, self.config.source_system, self.config.source_component)
        try:
            signing.configure(conn, self.config.signing_key_file, self.config.signing_accept_unsigned)
        except Exception:
            conn.close()
            raise
        with self._send_lock:
            self._conn = conn
        return _Transport(self, conn)

    def on_connect(self, transport: _Transport) -> None:
        self._reopen.clear()
        self._intervals_due = True
        self._new_session(
            f"transport {self.config.endpoint} opened ({self.counters.connects}) as "
            f"{self.config.source_system}/{self.config.source_component}"
        )

    def feed(self, batch: list[tuple[Any, int]], rx_ns: int) -> list:
        for msg, recv_ns in batch:
            self.ingest(msg, recv_ns)
        return []

    def check(self, now: float) -> str | None:
        """A failed send or a silent stream transport (:meth:`_check_liveness`) asks for a reopen."""
        if self._reopen.is_set():
            self._reopen.clear()
            return "transport reopen requested"
        return None

    def on_disconnect(self) -> None: ...

    def _reader(self) -> None:
        self.loop.run(self._stop)

    def pump(self, conn: Any, timeout_s: float = 0.0) -> int:
        """One pass of the parse loop on ``conn`` (tests, a .tlog): wait up to ``timeout_s`` for bytes, then
        parse and ingest what is there. Returns the number of messages handled, or -1 when the transport
        failed. Never raises."""
        try:
            batch = _Transport(self, conn).read(timeout_s) or []
        except ConnectionError:
            return -1
        self.feed(batch, 0)
        return len(batch)

    def _housekeeping(self) -> None:
        c = self.config
        now = time.monotonic()
        next_hb = next_ts = now
        next_intervals = now + c.interval_refresh_s
        next_version = now
        version_attempt = 0
        while not self._stop.wait(0.02):
            now = time.monotonic()
            self._check_liveness()
            if self._conn is None:
                continue
            if now >= next_hb:
                next_hb = now + 1.0 / c.heartbeat_hz
                self._send_heartbeat()
            if c.timesync_hz > 0 and now >= next_ts:
                next_ts = now + 1.0 / c.timesync_hz
                self._send_timesync()
            if not self.connected:
                continue
            if self._intervals_due or now >= next_intervals:
                self._intervals_due = False
                next_intervals = now + c.interval_refresh_s
                for msg_id, hz in list(self._intervals.items()):
                    self._send_interval(msg_id, hz)
            if self.firmware is None and now >= next_version:
                next_version = now + _VERSION_RETRY_S
                self._request_version(version_attempt)
                version_attempt += 1

    def _check_liveness(self) -> None:
        if self.state != CONNECTED or self.last_heartbeat_ns is None:
            if self.state == LOST and self._kind in ("tcp", "serial") and self._lost_since_ns is not None:
                # a stream transport that carries nothing for long is reopened (stale TCP, replugged USB)
                if self.clock.now_ns() - self._lost_since_ns > 2 * self.config.heartbeat_timeout_s * 1e9:
                    self._lost_since_ns = self.clock.now_ns()
                    self._reopen.set()
            return
        if self.clock.now_ns() - self.last_heartbeat_ns > self.config.heartbeat_timeout_s * 1e9:
            self.state = LOST
            self._lost_since_ns = self.clock.now_ns()
            self.counters.heartbeat_losses += 1
            log.warning("ardusub link lost: no autopilot heartbeat for %.1f s", self.config.heartbeat_timeout_s)


def _msg_id(message: str | int) -> int:
    if isinstance(message, int):
        return message
    value = getattr(ml, f"MAVLINK_MSG_ID_{message.upper()}", None)
    if value is None:
        raise ValueError(f"unknown MAVLink message {message!r}")
    return int(value)


# --- one link per endpoint per process -------------------------------------------------------------

_SHARED: dict[str, tuple[ArduSubLink, int]] = {}
_SHARED_LOCK = threading.Lock()


def acquire(config: AutopilotConfig, clock: Clock) -> ArduSubLink:
    """The process-wide started link for ``config.endpoint`` (created on first use, reference counted).

    The ArduSub driver and the position output call this so that, in one process, they share
    a single connection, heartbeat and clock offset. Pair each call with :func:`release`.
    """
    with _SHARED_LOCK:
        entry = _SHARED.get(config.endpoint)
        if entry is None:
            link = ArduSubLink(config, clock).start()
            _SHARED[config.endpoint] = (link, 1)
            return link
        link, refs = entry
        _SHARED[config.endpoint] = (link, refs + 1)
        return link


def release(link: ArduSubLink) -> None:
    """Drop one reference; the last one stops the link."""
    with _SHARED_LOCK:
        for endpoint, (shared, refs) in list(_SHARED.items()):
            if shared is link:
                if refs <= 1:
                    del _SHARED[endpoint]
                    break
                _SHARED[endpoint] = (shared, refs - 1)
                return
        else:
            return
    link.stop()


__all__ = [
    "ArduSubLink",
    "FirmwareVersion",
    "LinkCounters",
    "Autopilot",
    "acquire",
    "release",
    "CONNECTED",
    "LOST",
    "WAITING",
]
