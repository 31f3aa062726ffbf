"""ArduSub-like MAVLink 2 endpoint (pymavlink, ardupilotmega dialect), docs/protocols.md section 3.

Sends as sysid 1 / compid 1: HEARTBEAT (MAV_TYPE_SUBMARINE, MAV_AUTOPILOT_ARDUPILOTMEGA) at 1 Hz,
and at per-message intervals (defaults like ArduSub's stream rates, changed by
MAV_CMD_SET_MESSAGE_INTERVAL or REQUEST_DATA_STREAM): ATTITUDE, ATTITUDE_QUATERNION, RAW_IMU and
SCALED_IMU2 (mG, mrad/s), HIGHRES_IMU (SI), SCALED_PRESSURE (internal) and SCALED_PRESSURE2 (the
Bar30, hPa, cdegC), VFR_HUD (alt = -depth), SYSTEM_TIME. Answers TIMESYNC,
MAV_CMD_REQUEST_MESSAGE, MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES (AUTOPILOT_VERSION) with
COMMAND_ACKs. Accepts and logs what a companion sends: VISION_POSITION_ESTIMATE,
GLOBAL_VISION_POSITION_ESTIMATE, ODOMETRY (accepted only with frame_id MAV_FRAME_LOCAL_FRD and
child_frame_id MAV_FRAME_BODY_FRD, as ArduPilot does), VISION_POSITION_DELTA,
VISION_SPEED_ESTIMATE, SET_GPS_GLOBAL_ORIGIN (answered with GPS_GLOBAL_ORIGIN), STATUSTEXT,
HEARTBEAT, DISTANCE_SENSOR. Holds a table of ArduSub parameters (:data:`DEFAULT_PARAMS`) served by
PARAM_REQUEST_READ / PARAM_REQUEST_LIST / PARAM_SET (answered with PARAM_VALUE). Counters and the last message of every type are readable from Python.

The default transport is ``udpout:127.0.0.1:14770``: the emulator plays mavlink-router sending to
the companion's ``udpin:127.0.0.1:14770`` (the config default); ``tcpin:HOST:PORT`` serves TCP.
"""

from __future__ import annotations

import collections
import math
import os
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

os.environ["MAVLINK20"] = "1"
from pymavlink import mavutil  # noqa: E402

from onboard.frames import quat_from_rot  # noqa: E402
from onboard.harness.sim.core import Simulation  # noqa: E402
from onboard.harness.sim.emulators.base import Emulator, SimClock  # noqa: E402
from onboard.harness.sim.nav_sensors import GRAVITY, AttitudeModel, ImuModel, PressureModel  # noqa: E402

mavutil.set_dialect("ardupilotmega")
ML = mavutil.mavlink


class SampleAhead:
    """A stateful sensor model sampled a block ahead on a message's schedule.

    The nav sensor models are vectorised over time; called once per message they cost a few
    milliseconds each (trajectory evaluation), which at 100 Hz IMU plus 50 Hz attitude starves the
    emulator thread of a loaded 2-core machine (the companion then sees ~10 Hz IMU). Here one call
    samples ``block_s`` of scheduled times (``t0 + k * step``); a query returns the grid sample
    nearest to ``t``. Times passed to the model always increase, as the models require; after a
    change of rate the new grid starts just after the last time already sampled.
    """

    def __init__(self, sample: Callable[[np.ndarray], Any], block_s: float = 0.25) -> None:
        self._sample = sample
        self.block_s = block_s
        self._times = np.empty(0)
        self._data: Any = None
        self._step = 0.0
        self._last = -math.inf
        self.calls = 0

    def at(self, t: float, step: float) -> tuple[float, int, Any]:
        """(sample time s, index into the block, the block's samples) for a message due at ``t``."""
        times = self._times
        if times.size and step == self._step and times[0] - 0.5 * step <= t <= times[-1] + 0.5 * step:
            i = min(max(int(round((t - times[0]) / step)), 0), times.size - 1)
            return min(float(times[i]), t), i, self._data
        start = max(t, self._last + 1e-4)
        n = max(1, min(256, int(round(self.block_s / step))))
        self._times = start + step * np.arange(n)
        self._data = self._sample(self._times)
        self._step, self._last = step, float(self._times[-1])
        self.calls += 1
        return min(start, t), 0, self._data


# message id -> default interval (s); None = only on request
DEFAULT_INTERVALS: dict[int, float | None] = {
    ML.MAVLINK_MSG_ID_HEARTBEAT: 1.0,
    ML.MAVLINK_MSG_ID_SYSTEM_TIME: 1.0,
    ML.MAVLINK_MSG_ID_ATTITUDE: 0.1,
    ML.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: None,
    ML.MAVLINK_MSG_ID_RAW_IMU: 0.2,
    ML.MAVLINK_MSG_ID_SCALED_IMU2: 0.2,
    ML.MAVLINK_MSG_ID_HIGHRES_IMU: None,
    ML.MAVLINK_MSG_ID_SCALED_PRESSURE: 0.2,
    ML.MAVLINK_MSG_ID_SCALED_PRESSURE2: 0.2,
    ML.MAVLINK_MSG_ID_VFR_HUD: 0.25,
}
STREAM_GROUPS = {
    ML.MAV_DATA_STREAM_RAW_SENSORS: (
        ML.MAVLINK_MSG_ID_RAW_IMU,
        ML.MAVLINK_MSG_ID_SCALED_IMU2,
        ML.MAVLINK_MSG_ID_SCALED_PRESSURE,
        ML.MAVLINK_MSG_ID_SCALED_PRESSURE2,
    ),
    ML.MAV_DATA_STREAM_EXTRA1: (ML.MAVLINK_MSG_ID_ATTITUDE,),
    ML.MAV_DATA_STREAM_EXTRA2: (ML.MAVLINK_MSG_ID_VFR_HUD,),
    ML.MAV_DATA_STREAM_EXTRA3: (ML.MAVLINK_MSG_ID_SYSTEM_TIME,),
}
# ArduSub parameters the emulator holds (name -> (value, MAV_PARAM_TYPE)): a stock ArduSub 4.5 without
# external navigation configured (AP_Int8 = 2, AP_Int16 = 4, AP_Float = 9). PARAM_REQUEST_READ,
# PARAM_REQUEST_LIST and PARAM_SET work on them; an unknown name gets no answer, as on ArduPilot.
DEFAULT_PARAMS: dict[str, tuple[float, int]] = {
    "AHRS_EKF_TYPE": (3, 2),
    "EK2_ENABLE": (0, 2),
    "EK3_ENABLE": (1, 2),
    "VISO_TYPE": (0, 2),
    "VISO_DELAY_MS": (10, 4),
    "VISO_POS_M_NSE": (0.2, 9),
    "VISO_YAW_M_NSE": (0.2, 9),
    "EK3_SRC1_POSXY": (3, 2),
    "EK3_SRC1_VELXY": (3, 2),
    "EK3_SRC1_POSZ": (1, 2),
    "EK3_SRC1_VELZ": (0, 2),
    "EK3_SRC1_YAW": (1, 2),
    "EK3_VIS_VERR_MIN": (0.1, 9),
    "EK3_VIS_VERR_MAX": (0.9, 9),
    "GPS1_TYPE": (0, 2),
    "RNGFND1_TYPE": (0, 2),
    "SYSID_THISMAV": (1, 4),
}
VISION_TYPES = ("VISION_POSITION_ESTIMATE", "GLOBAL_VISION_POSITION_ESTIMATE", "ODOMETRY")
LOGGED_TYPES = VISION_TYPES + (
    "VISION_POSITION_DELTA",
    "VISION_SPEED_ESTIMATE",
    "SET_GPS_GLOBAL_ORIGIN",
    "STATUSTEXT",
    "HEARTBEAT",
    "SYSTEM_TIME",
    "TIMESYNC",
    "COMMAND_LONG",
    "REQUEST_DATA_STREAM",
    "GPS_INPUT",
    "DISTANCE_SENSOR",
    "PARAM_SET",
)


@dataclass
class Received:
    """One message the emulator received."""

    sim_time_s: float
    wall_time: float
    type: str
    src_system: int
    src_component: int
    fields: dict[str, Any]
    msg: Any = field(repr=False, default=None)


class ArduSubEmulator(Emulator):
    name = "mavlink"

    def __init__(
        self,
        sim: Simulation,
        clock: SimClock,
        *,
        endpoint: str = "udpout:127.0.0.1:14770",
        system_id: int = 1,
        component_id: int = 1,
        firmware: tuple[int, int, int] = (4, 5, 1),
        boot_offset_s: float = 30.0,
        params: dict[str, float] | None = None,
        signing_key: bytes | None = None,
        channel0: bool = False,
    ) -> None:
        """``signing_key``: ArduSub already holds this MAVLink 2 key (else it learns one from SETUP_SIGNING).
        ``channel0``: the link is ArduPilot's channel 0 (BlueOS' router, USB), where unsigned input is
        accepted even with a key (GCS_Signing.cpp accept_unsigned_callback); otherwise it is rejected."""
        super().__init__()
        self.signing_key = signing_key
        self.channel0 = channel0
        self.sim = sim
        self.clock = clock
        self.endpoint = endpoint
        self.system_id = system_id
        self.component_id = component_id
        self.firmware = firmware
        self.boot_offset_s = boot_offset_s
        self._lock = threading.Lock()
        self.counts: collections.Counter[str] = collections.Counter()
        self.accepted: collections.Counter[str] = collections.Counter()
        self.rejected: collections.Counter[str] = collections.Counter()
        self.sent: collections.Counter[str] = collections.Counter()
        self._last: dict[str, Received] = {}
        self.log_messages: collections.deque[Received] = collections.deque(maxlen=2000)
        self.origin: tuple[int, int, int] | None = None
        self.intervals: dict[int, float | None] = dict(DEFAULT_INTERVALS)
        self._conn: Any = None
        self._ext_nav_announced = False
        self.params: dict[str, tuple[float, int]] = dict(DEFAULT_PARAMS)
        for name, value in (params or {}).items():
            self.params[name] = (float(value), self.params.get(name, (0.0, 9))[1])
        self.params_set: list[tuple[str, float]] = []  # PARAM_SETs applied, in order

    # --- Python access (for tests) --------------------------------------------------------------

    def last(self, msg_type: str) -> Received | None:
        with self._lock:
            return self._last.get(msg_type)

    def received(self, msg_type: str | None = None) -> list[Received]:
        with self._lock:
            return [r for r in self.log_messages if msg_type is None or r.type == msg_type]

    def count(self, msg_type: str) -> int:
        with self._lock:
            return self.counts[msg_type]

    def wait_for(self, msg_type: str, n: int = 1, timeout_s: float = 5.0) -> bool:
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            if self.count(msg_type) >= n:
                return True
            time.sleep(0.02)
        return False

    # --- life cycle -------------------------------------------------------------------------------

    def _open(self) -> None:
        self._conn = mavutil.mavlink_connection(
            self.endpoint, source_system=self.system_id, source_component=self.component_id, dialect="ardupilotmega"
        )
        if self.signing_key is not None:
            self._enable_signing(self._conn, self.signing_key)
        sc, traj = self.sim.scenario, self.sim.traj
        # one stateful model per message (each streams on its own schedule), sampled a block ahead
        imu_name = {ML.MAVLINK_MSG_ID_SCALED_IMU2: "mav-imu2"}
        self._ahead: dict[int, SampleAhead] = {}
        for mid in (ML.MAVLINK_MSG_ID_RAW_IMU, ML.MAVLINK_MSG_ID_SCALED_IMU2, ML.MAVLINK_MSG_ID_HIGHRES_IMU):
            imu = ImuModel(sc, traj, name=imu_name.get(mid, "mav-imu"))
            baro = PressureModel(sc, traj, name="mav-baro") if mid == ML.MAVLINK_MSG_ID_HIGHRES_IMU else None
            self._ahead[mid] = SampleAhead(
                lambda t, imu=imu, baro=baro: (imu.sample(t), None if baro is None else baro.sample(t))
            )
        for mid in (ML.MAVLINK_MSG_ID_ATTITUDE, ML.MAVLINK_MSG_ID_ATTITUDE_QUATERNION):
            att = AttitudeModel(sc, traj, name="mav-att")
            self._ahead[mid] = SampleAhead(lambda t, att=att: (*att.sample(t), traj.state(t).omega_body))
        baro2 = PressureModel(sc, traj, name="mav-baro")
        self._ahead[ML.MAVLINK_MSG_ID_SCALED_PRESSURE2] = SampleAhead(baro2.sample)
        self._ext_nav_announced = False
        self._spawn(self._loop, name="loop")

    def _close(self) -> None:
        conn, self._conn = self._conn, None
        if conn is not None:
            time.sleep(0.05)  # let the loop notice
            try:
                conn.close()
            except OSError:
                pass

    # --- time -------------------------------------------------------------------------------------

    def reboot(self, down_s: float = 0.0) -> None:
        """A power cycle of the autopilot: the link drops, the boot clock starts again near 0, the EKF origin
        is gone and the message intervals are back to their defaults (a SCALED_IMU3 stream is kept)."""
        self.stop()
        if down_s > 0:
            time.sleep(down_s)
        self.boot_offset_s = 0.5 - self.clock.now_s()  # the boot clock reads 0.5 s when it is back
        self.origin = None
        imu3 = self.intervals.get(ML.MAVLINK_MSG_ID_SCALED_IMU3)
        self.intervals = dict(DEFAULT_INTERVALS)
        if imu3:
            self.intervals[ML.MAVLINK_MSG_ID_SCALED_IMU3] = imu3
        self.boots = getattr(self, "boots", 1) + 1
        self.start()

    def boot_ms(self, t_s: float) -> int:
        return int((t_s + self.boot_offset_s) * 1000) & 0xFFFFFFFF

    # --- loop -------------------------------------------------------------------------------------

    def _loop(self) -> None:
        conn = self._conn
        next_due: dict[int, float] = {}
        while not self._stop.is_set() and conn is self._conn:
            self._drain(conn)
            t = self.clock.now_s()
            for mid, interval in list(self.intervals.items()):
                if interval is None or interval <= 0:
                    next_due.pop(mid, None)
                    continue
                due = next_due.get(mid)
                if due is None:
                    next_due[mid] = t
                    due = t
                if t >= due:
                    self._send_message(conn, mid, t)
                    next_due[mid] = max(due + interval, t)
            nxt = min(next_due.values()) if next_due else t + 0.05
            wall = min(0.01, max(0.0005, (nxt - self.clock.now_s()) / self.clock.rate))
            if self._sleep(wall):
                return

    def _drain(self, conn: Any) -> None:
        for _ in range(200):
            try:
                msg = conn.recv_match(blocking=False)
            except (OSError, ValueError):
                return
            if msg is None:
                return
            try:
                self._on_message(conn, msg)
            except Exception as exc:  # noqa: BLE001 - bad input is counted, never fatal
                self.errors += 1
                self.last_error = f"{msg.get_type()}: {exc}"

    def _record(self, msg: Any) -> str:
        kind = msg.get_type()
        rec = Received(
            self.clock.now_s(), time.time(), kind, msg.get_srcSystem(), msg.get_srcComponent(), msg.to_dict(), msg
        )
        with self._lock:
            self.counts[kind] += 1
            self._last[kind] = rec
            self.log_messages.append(rec)
        return kind

    def _on_message(self, conn: Any, msg: Any) -> None:
        kind = msg.get_type()
        if kind == "BAD_DATA":
            with self._lock:
                self.counts["BAD_DATA"] += 1
            return
        self._record(msg)
        t = self.clock.now_s()
        if kind in ("VISION_POSITION_ESTIMATE", "GLOBAL_VISION_POSITION_ESTIMATE"):
            self._accept(conn, kind)
        elif kind == "ODOMETRY":
            if msg.frame_id == ML.MAV_FRAME_LOCAL_FRD and msg.child_frame_id == ML.MAV_FRAME_BODY_FRD:
                self._accept(conn, kind)
            else:
                with self._lock:
                    self.rejected[kind] += 1
        elif kind in ("VISION_POSITION_DELTA", "VISION_SPEED_ESTIMATE"):
            with self._lock:
                self.accepted[kind] += 1
        elif kind == "SET_GPS_GLOBAL_ORIGIN":
            self.origin = (int(msg.latitude), int(msg.longitude), int(msg.altitude))
            conn.mav.gps_global_origin_send(msg.latitude, msg.longitude, msg.altitude, int(t * 1e6))
            self._statustext(conn, ML.MAV_SEVERITY_INFO, "EKF3 IMU0 origin set")
        elif kind == "TIMESYNC":
            if msg.tc1 == 0:
                # ArduPilot answers in its boot clock (ns since boot), like its telemetry stamps.
                conn.mav.timesync_send(int((t + self.boot_offset_s) * 1e9), msg.ts1)
        elif kind == "COMMAND_LONG":
            self._command(conn, msg, t)
        elif kind == "SETUP_SIGNING":
            key = bytes(msg.secret_key)
            self.signing_key = None if not any(key) and msg.initial_timestamp == 0 else key  # all zero: off
            if self.signing_key is None:
                conn.mav.signing.secret_key = None
                conn.mav.signing.sign_outgoing = False
            else:
                self._enable_signing(conn, self.signing_key, msg.initial_timestamp)
        elif kind in ("PARAM_REQUEST_READ", "PARAM_REQUEST_LIST", "PARAM_SET"):
            self._param(conn, msg, kind)
        elif kind == "REQUEST_DATA_STREAM":
            ids = [m for g, ms in STREAM_GROUPS.items() if msg.req_stream_id in (g, ML.MAV_DATA_STREAM_ALL) for m in ms]
            rate = float(msg.req_message_rate)
            for mid in ids:
                self.intervals[mid] = (1.0 / rate) if (msg.start_stop and rate > 0) else None

    def _enable_signing(self, conn: Any, key: bytes, initial_timestamp: int | None = None) -> None:
        """Sign everything sent; accept unsigned input only on channel 0 and for RADIO_STATUS/RADIO, as ArduPilot."""
        radio = {ML.MAVLINK_MSG_ID_RADIO_STATUS, ML.MAVLINK_MSG_ID_RADIO}
        channel0 = self.channel0
        conn.setup_signing(
            key,
            sign_outgoing=True,
            initial_timestamp=initial_timestamp or None,
            link_id=0,
            allow_unsigned_callback=lambda _mav, msg_id: channel0 or msg_id in radio,
        )

    def signing_counters(self) -> dict[str, int]:
        """good/bad signatures, unsigned seen and rejected frames of the emulator's link ({} without a key)."""
        s = getattr(getattr(self._conn, "mav", None), "signing", None)
        if s is None or s.secret_key is None:
            return {}
        return {
            "good": s.goodsig_count,
            "bad": s.badsig_count,
            "unsigned": s.unsigned_count,
            "rejected": s.reject_count,
        }

    def _param_value(self, conn: Any, name: str) -> None:
        names = list(self.params)
        value, ptype = self.params[name]
        conn.mav.param_value_send(name.encode("ascii"), float(value), ptype, len(names), names.index(name))
        self.sent["PARAM_VALUE"] += 1

    def _param(self, conn: Any, msg: Any, kind: str) -> None:
        """The parameter protocol on :data:`DEFAULT_PARAMS` (answers PARAM_VALUE like ArduPilot)."""
        if msg.target_system != self.system_id:
            return
        if kind == "PARAM_REQUEST_LIST":
            for name in list(self.params):
                self._param_value(conn, name)
            return
        name = msg.param_id if isinstance(msg.param_id, str) else msg.param_id.decode("ascii", "replace")
        name = name.rstrip("\x00")
        if kind == "PARAM_REQUEST_READ" and not name and 0 <= msg.param_index < len(self.params):
            name = list(self.params)[msg.param_index]
        if name not in self.params:
            return
        if kind == "PARAM_SET":
            value = float(msg.param_value)
            if not math.isfinite(value):
                return
            ptype = self.params[name][1]
            self.params[name] = (value if ptype == 9 else float(int(round(value))), ptype)
            with self._lock:
                self.params_set.append((name, self.params[name][0]))
        self._param_value(conn, name)

    def _accept(self, conn: Any, kind: str) -> None:
        with self._lock:
            self.accepted[kind] += 1
            total = sum(self.accepted[k] for k in VISION_TYPES)
        if total >= 2 and not self._ext_nav_announced:
            self._ext_nav_announced = True
            self._statustext(conn, ML.MAV_SEVERITY_INFO, "EKF3 IMU0 is using external nav data")

    def _statustext(self, conn: Any, severity: int, text: str) -> None:
        conn.mav.statustext_send(severity, text.encode()[:50])
        self.sent["STATUSTEXT"] += 1

    def _command(self, conn: Any, msg: Any, t: float) -> None:
        cmd = msg.command
        result = ML.MAV_RESULT_ACCEPTED
        if cmd == ML.MAV_CMD_SET_MESSAGE_INTERVAL:
            mid = int(msg.param1)
            interval_us = float(msg.param2)
            if mid not in self.intervals and mid not in (ML.MAVLINK_MSG_ID_AUTOPILOT_VERSION,):
                result = ML.MAV_RESULT_UNSUPPORTED
            elif interval_us < 0:
                self.intervals[mid] = None
            elif interval_us == 0:
                self.intervals[mid] = DEFAULT_INTERVALS.get(mid)
            else:
                self.intervals[mid] = interval_us * 1e-6
        elif cmd == ML.MAV_CMD_REQUEST_MESSAGE:
            mid = int(msg.param1)
            conn.mav.command_ack_send(cmd, result, 0, 0, msg.get_srcSystem(), msg.get_srcComponent())
            if not self._send_message(conn, mid, t):
                pass
            return
        elif cmd == ML.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:
            conn.mav.command_ack_send(cmd, result, 0, 0, msg.get_srcSystem(), msg.get_srcComponent())
            self._send_message(conn, ML.MAVLINK_MSG_ID_AUTOPILOT_VERSION, t)
            return
        else:
            result = ML.MAV_RESULT_UNSUPPORTED
        conn.mav.command_ack_send(cmd, result, 0, 0, msg.get_srcSystem(), msg.get_srcComponent())

    # --- telemetry ----------------------------------------------------------------------------------

    def _interval(self, mid: int) -> float:
        """The message's current interval (s); one sample for a one-off request."""
        interval = self.intervals.get(mid)
        return interval if interval is not None and interval > 0 else 1.0

    def _send_message(self, conn: Any, mid: int, t: float) -> bool:
        mav = conn.mav
        ms = self.boot_ms(t)
        if mid == ML.MAVLINK_MSG_ID_HEARTBEAT:
            base = (
                ML.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
                | ML.MAV_MODE_FLAG_STABILIZE_ENABLED
                | ML.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED
            )
            mav.heartbeat_send(ML.MAV_TYPE_SUBMARINE, ML.MAV_AUTOPILOT_ARDUPILOTMEGA, base, 2, ML.MAV_STATE_ACTIVE)
        elif mid == ML.MAVLINK_MSG_ID_SYSTEM_TIME:
            mav.system_time_send(int(self.clock.unix_s(t) * 1e6), ms)
        elif mid in (ML.MAVLINK_MSG_ID_ATTITUDE, ML.MAVLINK_MSG_ID_ATTITUDE_QUATERNION):
            ts, i, (rpy, R, omega) = self._ahead[mid].at(t, self._interval(mid))
            ms, w = self.boot_ms(ts), omega[i]
            if mid == ML.MAVLINK_MSG_ID_ATTITUDE:
                mav.attitude_send(ms, *(float(x) for x in rpy[i]), *(float(x) for x in w))
            else:
                q = quat_from_rot(R[i])
                mav.attitude_quaternion_send(ms, *(float(x) for x in q), *(float(x) for x in w))
        elif mid in (ML.MAVLINK_MSG_ID_RAW_IMU, ML.MAVLINK_MSG_ID_SCALED_IMU2, ML.MAVLINK_MSG_ID_HIGHRES_IMU):
            ts, i, (smp, p_pa) = self._ahead[mid].at(t, self._interval(mid))
            ms = self.boot_ms(ts)
            g, a = smp.gyro[i], smp.accel[i]
            mg = [int(np.clip(round(x / GRAVITY * 1000.0), -32768, 32767)) for x in a]
            mrad = [int(np.clip(round(x * 1000.0), -32768, 32767)) for x in g]
            mag = [220, 20, 410]
            if mid == ML.MAVLINK_MSG_ID_RAW_IMU:
                mav.raw_imu_send(int((ts + self.boot_offset_s) * 1e6), *mg, *mrad, *mag, 0, 2600)
            elif mid == ML.MAVLINK_MSG_ID_SCALED_IMU2:
                mav.scaled_imu2_send(ms, *mg, *mrad, *mag, 2600)
            else:
                mav.highres_imu_send(
                    int((ts + self.boot_offset_s) * 1e6),
                    *(float(x) for x in a),
                    *(float(x) for x in g),
                    0.22,
                    0.02,
                    0.41,
                    float(p_pa[i]) / 100.0,
                    0.0,
                    0.0,
                    26.0,
                    0x1FFF,
                )
        elif mid == ML.MAVLINK_MSG_ID_SCALED_IMU3:
            # a vehicle without a third IMU (set intervals[SCALED_IMU3] to stream it): ArduSub sends zeros
            mav.scaled_imu3_send(ms, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0)
        elif mid == ML.MAVLINK_MSG_ID_SCALED_PRESSURE:
            mav.scaled_pressure_send(ms, 1013.25 + 2.0, 0.0, 3050)
        elif mid == ML.MAVLINK_MSG_ID_SCALED_PRESSURE2:
            ts, i, p_pa = self._ahead[mid].at(t, self._interval(mid))
            ms = self.boot_ms(ts)
            p_pa = float(p_pa[i])
            temp = int(round(self.sim.scenario.water.temperature_c * 100))
            mav.scaled_pressure2_send(ms, p_pa / 100.0, 0.0, temp)
        elif mid == ML.MAVLINK_MSG_ID_VFR_HUD:
            st = self.sim.traj.state(np.array([t]))
            heading = int(round(math.degrees(st.rpy[0, 2]))) % 360
            speed = float(np.hypot(st.velocity_world[0, 0], st.velocity_world[0, 1]))
            mav.vfr_hud_send(0.0, speed, heading, 0, -float(st.position[0, 2]), -float(st.velocity_world[0, 2]))
        elif mid == ML.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
            major, minor, patch = self.firmware
            sw = (major << 24) | (minor << 16) | (patch << 8) | ML.FIRMWARE_VERSION_TYPE_OFFICIAL
            caps = (
                ML.MAV_PROTOCOL_CAPABILITY_MAVLINK2
                | ML.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
                | ML.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
                | ML.MAV_PROTOCOL_CAPABILITY_MISSION_INT
            )
            mav.autopilot_version_send(caps, sw, 0, 0, 0, [0] * 8, [0] * 8, [0] * 8, 0, 0, 0)
        elif mid == ML.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN:
            if self.origin is None:
                return False
            mav.gps_global_origin_send(*self.origin, int(t * 1e6))
        else:
            return False
        self.sent[ML.mavlink_map[mid].msgname if mid in ML.mavlink_map else str(mid)] += 1
        return True
