"""The landmark-corrected position to ArduSub as MAVLink external navigation (docs/protocols.md 3).

Component ``autopilot_output``: inputs ``nav/corrected`` (nav_msgs/Odometry, body in world NED: the odometry with
the applied map correction, :mod:`onboard.mapping.correction`), ``nav/correction_status`` (its declared resets) and
``dvl/velocity``; output ``autopilot/output`` (NavOutputStatus, 1 Hz from :meth:`tick`).

What it sends, through the process's MAVLink link (:class:`drivers.ardusub.link.ArduSubLink`, the one owner of
the connection, its heartbeat and STATUSTEXT; handed to the constructor, below):

- ``VISION_POSITION_ESTIMATE`` (102) at ``output.rate_hz``: x, y, z of the body in the world NED
  frame (the EKF's north-aligned local NED, as ``VISO_TYPE = 1`` expects: no alignment is done by
  ArduPilot), roll/pitch/yaw (ZYX), ``usec`` = the measurement time (mapped to the autopilot clock
  when the link has a clock offset, else the run clock: ArduPilot jitter-corrects any monotonic
  clock), ``reset_counter`` incremented on every declared reset of the correction, and the 21-float
  upper-triangle covariance (row-major, x y z roll pitch yaw) shaped for ArduPilot's rule
  ``posErr = cbrt(c[0]^2 + c[6]^2 + c[11]^2)``, ``angErr = cbrt(c[15]^2 + c[18]^2 + c[20]^2)``:
  the diagonal carries ``c = sqrt(sigma^3 / 3)`` so that ArduPilot recovers the intended
  ``sigma`` (the horizontal 1-sigma, sqrt of the larger eigenvalue of the north/east covariance,
  and the yaw 1-sigma); off-diagonal entries are 0 (ArduPilot ignores them and they would not be
  consistent with the reshaped diagonal).
- ``ODOMETRY`` (331) instead, when ``output.message = odometry``, or ``auto`` and the firmware is
  known to accept it (ArduSub >= 4.5; 4.1 lists it unsupported, unknown -> VISION_POSITION_ESTIMATE):
  frame_id ``MAV_FRAME_LOCAL_FRD``, child ``MAV_FRAME_BODY_FRD`` (the only pair ArduPilot accepts),
  q (w, x, y, z), body-frame velocity and rates, the same pose covariance, the body velocity
  covariance (upper triangle), ``quality`` 1..100 from the sigma, estimator type VIO.
- ``VISION_POSITION_DELTA`` (11011) per valid DVL velocity when ``output.send_velocity_delta``:
  ``position_delta = v_body * dt``, ``angle_delta = omega * dt`` (body rates from the last
  nav/corrected), ``confidence`` chosen so that ArduPilot's
  ``EK3_VIS_VERR_MIN + (MAX - MIN) (1 - confidence/100)`` equals the DVL's velocity 1-sigma.
- ``SET_GPS_GLOBAL_ORIGIN`` (48) at start when ``output.set_origin``: the origin is first asked
  for (``MAV_CMD_REQUEST_MESSAGE`` 49) and set only if the vehicle has none.
- ``STATUSTEXT`` (the link's :meth:`~drivers.ardusub.link.ArduSubLink.statustext`) when the output stops
  (estimate unhealthy: sigma > ``output.max_sigma_m``, stale: older than ``output.max_age_s``, non-finite) and when
  it resumes.
- ``DISTANCE_SENSOR`` from ``dvl/velocity`` through ``rangefinder`` when one is given
  (:mod:`onboard.autopilot.rangefinder`).

The heartbeat, the clock offset, the firmware version and the reconnects are the link's.

Guards: nothing non-finite is ever sent (checked after float32 conversion); a fix older than
``max_age_s`` is never sent; when unhealthy nothing is sent until it recovers.

Discontinuities: nav/corrected is continuous by construction (the applied correction moves at a bounded rate);
the only steps are the correction's *declared resets* (``nav/correction_status.reset_count`` rising, rate-limited
by ``correction.reset_min_interval_s``). Each bumps ``reset_counter`` (mod 256) on the first fix stamped at or after
the reset (``reset_stamp``; at the next fix when the status arrives late), so EKF3 resets its position to it
instead of fusing a step through its innovation gate; a restarted correction worker (its count going down) bumps it
once too. Nothing else changes ``reset_counter``.

ArduSub parameters for this output (docs/protocols.md 3.2, 3.9): ``VISO_TYPE = 1`` (MAVLink; reboot),
``EK3_SRC1_POSXY = 6`` (ExternalNav), ``EK3_SRC1_VELXY = 6`` with ODOMETRY or VISION_POSITION_DELTA
(0 with VISION_POSITION_ESTIMATE alone), ``EK3_SRC1_POSZ = 1`` (baro: the Bar30 depth),
``EK3_SRC1_YAW = 1`` (compass; 6 only for a heading you trust), ``GPS1_TYPE = 0`` on a vehicle
with a GPS; keep ``EK3_VIS_VERR_MIN/MAX`` equal to ``output.vis_verr_min_mps/max_mps``. Do not run
the BlueOS Water Linked DVL extension at the same time: both would feed EKF3's external
navigation.

What it uses of the link: ``send(msg)`` (a pymavlink message object; False when the transport is down),
``statustext``, ``command``, ``on``, ``connected``, ``session``, ``output_blocker``, ``has_odometry``,
``firmware``, ``timesync.offset_ns`` and ``target_system``.
"""

from __future__ import annotations

import logging
import math
import threading
from collections import Counter
from typing import Any

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from drivers.ardusub.link import ArduSubLink
from onboard.autopilot.rangefinder import DistanceSensorOutput
from onboard.bus import types as msgs
from onboard.clock import Clock
from onboard.config import OasisConfig
from onboard.frames import RigidTransform, rot_from_quat, rpy_from_rot
from onboard.runtime import HEALTH_DEGRADED, HEALTH_OK, HEALTH_STARTING, Output
from onboard.state import CheckpointStore

log = logging.getLogger("oasis.autopilot.output")

VPE, ODOM = "VISION_POSITION_ESTIMATE", "ODOMETRY"
SENDING, HOLDING, DISCONNECTED = "sending", "holding", "disconnected"
_F32_MAX = float(np.finfo(np.float32).max)
_ORIGIN_WAIT_NS = 2_000_000_000
_ORIGIN_ATTEMPTS = 3
_HOLD_GAP_NS = 1_000_000_000

# indices of the diagonal in MAVLink's 21-float upper-triangle 6x6 (row-major)
UT_DIAG = (0, 6, 11, 15, 18, 20)


def upper_triangle(M: np.ndarray) -> list[float]:
    """The 21 upper-triangle entries of a 6x6 matrix, row-major (MAVLink covariance layout)."""
    M = np.asarray(M, dtype=float)
    return [float(M[i, j]) for i in range(6) for j in range(i, 6)]


def ardupilot_entry(sigma: float) -> float:
    """Diagonal value c with cbrt(3 c^2) = sigma: ArduPilot's cube-root rule recovers sigma."""
    return math.sqrt(sigma**3 / 3.0)


def ardupilot_sigma(c0: float, c1: float, c2: float) -> float:
    """ArduPilot's error from three covariance entries (AP_VisualOdom: cbrt of the sum of squares)."""
    return (c0 * c0 + c1 * c1 + c2 * c2) ** (1.0 / 3.0)


def pose_covariance_for_ardupilot(sigma_pos: float, sigma_yaw: float) -> list[float]:
    """21 floats: c = sqrt(sigma^3/3) on the position and on the attitude diagonal, 0 elsewhere."""
    cov = [0.0] * 21
    cp, ca = ardupilot_entry(sigma_pos), ardupilot_entry(sigma_yaw)
    for i in UT_DIAG[:3]:
        cov[i] = cp
    for i in UT_DIAG[3:]:
        cov[i] = ca
    return cov


def horizontal_sigma(cov_ros: np.ndarray) -> float:
    """sqrt of the larger eigenvalue of the north/east block of a ROS 6x6 pose covariance (m)."""
    c = np.asarray(cov_ros, dtype=float).reshape(6, 6)[:2, :2]
    w = np.linalg.eigvalsh(0.5 * (c + c.T))
    return float(math.sqrt(max(w[-1], 0.0)))


def _finite32(values: list[float]) -> bool:
    return all(math.isfinite(v) and abs(v) <= _F32_MAX for v in values)


class AutopilotOutput:
    """MAVLink position output (a runtime Component); see the module docstring."""

    name = "autopilot_output"
    inputs = ("nav/corrected", "dvl/velocity", "nav/correction_status")

    def __init__(
        self,
        config: OasisConfig,
        link: ArduSubLink,
        clock: Clock | None = None,
        *,
        rangefinder: DistanceSensorOutput | None = None,
    ) -> None:
        self.config = config
        self.cfg = config.output
        self.link = link
        self.rangefinder = rangefinder
        self.clock = clock
        self.counters: Counter = Counter()
        self.sent_count = 0
        self.suppressed_count = 0
        self.reset_counter = 0
        self.state = HOLDING
        self.healthy: bool | None = None
        self.last_reason = "no estimate yet"
        self.message_type = VPE
        self._latest: dict | None = None
        self._last_sent: dict | None = None
        self._last_status_ns: int | None = None
        self._now_ns = 0
        self._usec_offset_ns: int | None = None  # run - autopilot, fixed at the first send
        self._usec_domain: str | None = None
        self._dvl_last_ns: int | None = None
        self._origin_state = "off" if not self.cfg.set_origin else "start"
        self._origin_attempts = 0
        self._origin_asked_ns = 0
        self._origin_seen = threading.Event()
        self._body_R_dvl = RigidTransform.from_config(config.frames.body_T_dvl).R
        self._declared_resets: int | None = None  # reset_count of the newest nav/correction_status
        self._reset_due_ns: int | None = None  # bump reset_counter on the first fix stamped at or after this
        self.tick_hz = max(self.cfg.rate_hz, 1.0)
        self._session: int | None = None  # the link's session (reconnect / reboot detection)
        self._origin_listening = False
        self._store = CheckpointStore.for_component(config, self.name)
        self.resume_note = self._restore(self._store.load_for_resume())

    # --- time -----------------------------------------------------------------------------------

    def _now(self, stamp_ns: int = 0) -> int:
        """Run-clock now: the clock when given, else the newest time seen (stamps and ticks, for lockstep)."""
        self._now_ns = max(self._now_ns, stamp_ns)
        if self.clock is not None:
            self._now_ns = max(self._now_ns, self.clock.now_ns())
        return self._now_ns

    def _link_offset_ns(self) -> int | None:
        """run - autopilot clock offset of the link, None while unknown."""
        return self.link.timesync.offset_ns

    def _usec(self, stamp_ns: int) -> int:
        """Measurement time for MAVLink: the autopilot clock when the link knows the offset at the
        first send (kept for the whole run, following the offset's drift, so the stream never
        switches clocks), else the run clock."""
        fresh = self._link_offset_ns()
        if self._usec_domain is None:
            self._usec_domain = "autopilot" if fresh is not None else "run"
        if self._usec_domain == "autopilot":
            if fresh is not None:
                self._usec_offset_ns = fresh
            return max(0, (stamp_ns - int(self._usec_offset_ns)) // 1000)
        return max(0, stamp_ns // 1000)

    # --- component interface --------------------------------------------------------------------

    def handle(self, stream: str, msg: Any) -> list[Output]:
        if stream == "nav/corrected":
            self._on_corrected(msg)
        elif stream == "dvl/velocity":
            if self.rangefinder is not None:
                self.rangefinder.handle(msg)
            self._on_dvl(msg)
        elif stream == "nav/correction_status":
            self._on_correction_status(msg)
        return []

    def _on_correction_status(self, msg: Any) -> None:
        """A declared reset of the correction (its count rising, or falling after a restart) is due for the fixes
        stamped from its ``reset_stamp`` on."""
        count = int(msg.reset_count)
        seen, self._declared_resets = self._declared_resets, count
        if seen is None or count == seen:
            return
        due = msgs.ns_from_time(msg.reset_stamp) if count > seen else 0
        self._reset_due_ns = due if self._reset_due_ns is None else min(self._reset_due_ns, due)
        self.counters["declared_resets"] += 1

    def tick(self, now_ns: int) -> list[Output]:
        now = self._now(now_ns)
        self._follow_session()
        self._origin(now)
        if self._store.due():
            self._store.save(self.checkpoint_state(), now)
        if self._latest is not None and now - self._latest["stamp"] > int(self.cfg.max_age_s * 1e9):
            self._set_health(False, f"stale: no corrected position for {(now - self._latest['stamp']) * 1e-9:.1f} s")
        out: list[Output] = []
        if self._last_status_ns is None or now - self._last_status_ns >= 1_000_000_000:
            self._last_status_ns = now
            out.append(("autopilot/output", self.status_msg(now)))
        return out

    def health_status(self) -> tuple[int, str]:
        text = f"{self.state}, {self.message_type}, sent {self.sent_count}, held {self.suppressed_count}"
        if self.healthy is None:
            return HEALTH_STARTING, "waiting for nav/corrected"
        if self.state != SENDING:
            return HEALTH_DEGRADED, f"{text}: {self.last_reason}"
        return HEALTH_OK, text

    def status_msg(self, now_ns: int) -> Any:
        fw = self.link.firmware
        age = (now_ns - self._last_sent["stamp"]) * 1e-9 if self._last_sent else -1.0
        return msgs.NavOutputStatus(
            header=msgs.header(now_ns),
            state=self.state,
            message_type=self.message_type,
            sent_count=int(self.sent_count),
            suppressed_count=int(self.suppressed_count),
            reset_counter=int(self.reset_counter),
            last_sent_age_s=float(age),
            autopilot_version=str(fw) if fw is not None else "",
            last_reason=self.last_reason,
        )

    # --- position -------------------------------------------------------------------------------

    def _suppress(self, reason: str) -> None:
        self.suppressed_count += 1
        self.counters[reason.split(":")[0]] += 1
        self.last_reason = reason

    def _on_corrected(self, msg: Any) -> None:
        stamp = msgs.stamp_ns(msg)
        now = self._now(stamp)
        p, q = msg.pose.pose.position, msg.pose.pose.orientation
        tw = msg.twist.twist
        cov = np.asarray(msg.pose.covariance, dtype=float).reshape(6, 6)
        tcov = np.asarray(msg.twist.covariance, dtype=float).reshape(6, 6)
        pos = np.array([p.x, p.y, p.z], dtype=float)
        quat = np.array([q.w, q.x, q.y, q.z], dtype=float)
        vel = np.array([tw.linear.x, tw.linear.y, tw.linear.z], dtype=float)
        rate = np.array([tw.angular.x, tw.angular.y, tw.angular.z], dtype=float)
        if (
            not (np.isfinite(pos).all() and np.isfinite(quat).all() and np.isfinite(cov).all())
            or np.linalg.norm(quat) < 0.5
        ):
            self._suppress("non-finite estimate")
            self._set_health(False, "non-finite estimate")
            return
        if not (np.isfinite(vel).all() and np.isfinite(rate).all()):
            vel, rate = np.zeros(3), np.zeros(3)
        if not np.isfinite(tcov).all():
            tcov = np.zeros((6, 6))
        R = rot_from_quat(quat)
        sample = {
            "stamp": stamp,
            "pos": pos,
            "R": R,
            "quat": quat / np.linalg.norm(quat),
            "vel": vel,
            "rate": rate,
            "cov": cov,
            "tcov": tcov,
        }
        if self._latest is not None and stamp <= self._latest["stamp"]:
            self.counters["out_of_order"] += 1
            return
        self._latest = sample
        sigma = horizontal_sigma(cov)
        if now - stamp > int(self.cfg.max_age_s * 1e9):
            self._suppress(f"stale: {(now - stamp) * 1e-9:.2f} s old")
            self._set_health(False, self.last_reason)
            return
        if sigma > self.cfg.max_sigma_m:
            self._suppress(f"uncertain: sigma {sigma:.2f} m > {self.cfg.max_sigma_m:.2f} m")
            self._set_health(False, self.last_reason)
            return
        period = int(1e9 / self.cfg.rate_hz)
        if (
            self._last_sent is not None
            and self.state == SENDING
            and stamp - self._last_sent["stamp"] < period - period // 10
        ):
            return  # rate limit (not a suppression)
        if not self.cfg.enabled:
            self._suppress("disabled: output.enabled = false")
            self.state = HOLDING
            return
        if not self.link.connected:
            self._suppress("disconnected: no autopilot heartbeat")
            self.state = DISCONNECTED
            return
        self._follow_session()
        blocker = self._link_blocker()
        if blocker:
            self._suppress(f"waiting: {blocker}")
            self.state = DISCONNECTED
            return
        self._set_health(True, "")
        self._send_position(sample, sigma)

    def _send_position(self, s: dict, sigma: float) -> None:
        roll, pitch, yaw = rpy_from_rot(s["R"])
        sigma_yaw = math.sqrt(max(s["cov"][5, 5], 0.0))
        cov21 = pose_covariance_for_ardupilot(max(sigma, 1e-4), max(sigma_yaw, 1e-4))
        if self._reset_due_ns is not None and s["stamp"] >= self._reset_due_ns:
            self._reset_due_ns = None
            self.reset_counter = (self.reset_counter + 1) % 256
            self.counters["resets"] += 1
        usec = self._usec(s["stamp"])
        use_odom = self.cfg.message == "odometry" or (self.cfg.message == "auto" and self.link.has_odometry is True)
        x, y, z = (float(v) for v in s["pos"])
        if use_odom:
            quality = int(max(1, min(100, round(100 * (1 - sigma / self.cfg.max_sigma_m)))))
            vcov = upper_triangle(
                np.block([[s["tcov"][:3, :3], np.zeros((3, 3))], [np.zeros((3, 3)), s["tcov"][3:, 3:]]])
            )
            fields = [x, y, z, *s["quat"], *s["vel"], *s["rate"], *cov21, *vcov]
            if not _finite32([float(v) for v in fields]):
                self._suppress("non-finite message")
                return
            msg = mavlink2.MAVLink_odometry_message(
                usec,
                mavlink2.MAV_FRAME_LOCAL_FRD,
                mavlink2.MAV_FRAME_BODY_FRD,
                x,
                y,
                z,
                [float(v) for v in s["quat"]],
                *(float(v) for v in s["vel"]),
                *(float(v) for v in s["rate"]),
                cov21,
                vcov,
                self.reset_counter,
                mavlink2.MAV_ESTIMATOR_TYPE_VIO,
                quality,
            )
            self.message_type = ODOM
        else:
            if not _finite32([x, y, z, roll, pitch, yaw, *cov21]):
                self._suppress("non-finite message")
                return
            msg = mavlink2.MAVLink_vision_position_estimate_message(
                usec, x, y, z, roll, pitch, yaw, cov21, self.reset_counter
            )
            self.message_type = VPE
        if self._send(msg):
            self.sent_count += 1
            self._last_sent = s
            self.state = SENDING
            self.last_reason = ""
        else:
            self._suppress("send failed")
            self.state = DISCONNECTED

    def _send(self, msg: Any) -> bool:
        try:
            ok = self.link.send(msg)
        except (OSError, ConnectionError) as exc:
            self.counters["send_errors"] += 1
            log.warning("MAVLink send failed: %s", exc)
            return False
        return ok is not False

    def _set_health(self, healthy: bool, reason: str) -> None:
        """Track the estimate's health; STATUSTEXT on each transition."""
        if healthy == self.healthy:
            return
        was = self.healthy
        self.healthy = healthy
        if healthy:
            if was is False:
                self._statustext(mavlink2.MAV_SEVERITY_NOTICE, "OASIS nav: position output resumed")
            self.last_reason = ""
        else:
            self.state = HOLDING
            self._statustext(mavlink2.MAV_SEVERITY_WARNING, f"OASIS hold: {reason}")  # fits 50 chars mostly

    def _statustext(self, severity: int, text: str) -> None:
        """STATUSTEXT through the link (chunked there when longer than 50 characters)."""
        if not self.link.connected:
            return
        if self.link.statustext(severity, text):
            self.counters["statustext"] += 1

    # --- link sessions and persistence ----------------------------------------------------------

    def _link_blocker(self) -> str | None:
        """Why the link cannot take a stamped message now (``output_blocker``: after a reconnect or reboot,
        until the autopilot clock and, with ``message = auto``, the firmware version are known again)."""
        return self.link.output_blocker(self.cfg.message == "auto")

    def _follow_session(self) -> None:
        """A new link session (transport reopened, heartbeat back, autopilot reboot): pick the clock of
        ``time_usec`` again at the next send and check the EKF origin again (a rebooted EKF3 has none)."""
        session = self.link.session
        if session == self._session:
            return
        first, self._session = self._session is None, session
        if first:
            return
        self._usec_domain, self._usec_offset_ns = None, None
        if self._origin_state != "off":
            self._origin_state, self._origin_attempts = "start", 0
            self._origin_seen.clear()
            self.counters["origin_rechecks"] += 1

    def checkpoint_state(self) -> dict:
        """What a restarted output continues from: the MAVLink reset_counter and the declared-reset base."""
        return {
            "reset_counter": int(self.reset_counter),
            "declared_resets": -1 if self._declared_resets is None else int(self._declared_resets),
            "reset_due_ns": -1 if self._reset_due_ns is None else int(self._reset_due_ns),
        }

    def _restore(self, resume: Any) -> str:
        state = resume.state
        if state is None:
            if self._store.enabled:
                log.info("autopilot_output: %s", resume.reason)
            return resume.reason
        self.reset_counter = int(state.get("reset_counter", 0)) % 256
        declared = int(state.get("declared_resets", -1))
        self._declared_resets = None if declared < 0 else declared
        due = int(state.get("reset_due_ns", -1))
        self._reset_due_ns = None if due < 0 else due
        log.info("autopilot_output: %s: reset_counter %d", resume.reason, self.reset_counter)
        return resume.reason

    # --- velocity delta -------------------------------------------------------------------------

    def _on_dvl(self, msg: Any) -> None:
        stamp = msgs.stamp_ns(msg)
        self._now(stamp)
        prev, self._dvl_last_ns = self._dvl_last_ns, stamp
        if not (self.cfg.enabled and self.cfg.send_velocity_delta):
            return
        v = np.array([msg.velocity.x, msg.velocity.y, msg.velocity.z], dtype=float)
        C = np.asarray(msg.covariance, dtype=float).reshape(3, 3) if len(msg.covariance) == 9 else np.zeros((3, 3))
        if not msg.valid or not np.isfinite(v).all() or not np.isfinite(C).all():
            self.counters["dvl_invalid"] += 1
            return
        if prev is None or stamp <= prev or stamp - prev > _HOLD_GAP_NS:
            return  # no usable interval yet
        if msg.header.frame_id == "dvl":
            v = self._body_R_dvl @ v
            C = self._body_R_dvl @ C @ self._body_R_dvl.T
        dt = (stamp - prev) * 1e-9
        rate = self._latest["rate"] if self._latest is not None else np.zeros(3)
        sigma = math.sqrt(max(float(np.linalg.eigvalsh(0.5 * (C + C.T))[-1]), 0.0))
        lo, hi = self.cfg.vis_verr_min_mps, max(self.cfg.vis_verr_max_mps, self.cfg.vis_verr_min_mps + 1e-6)
        confidence = float(min(100.0, max(0.0, 100.0 * (1.0 - (sigma - lo) / (hi - lo)))))
        pos_delta = [float(x) for x in v * dt]
        ang_delta = [float(x) for x in rate * dt]
        if not _finite32(pos_delta + ang_delta + [confidence]):
            self.counters["dvl_invalid"] += 1
            return
        if not self.link.connected or self._link_blocker():
            return
        m = mavlink2.MAVLink_vision_position_delta_message(
            self._usec(stamp), int(round(dt * 1e6)), ang_delta, pos_delta, confidence
        )
        if self._send(m):
            self.counters["velocity_delta"] += 1

    # --- origin ----------------------------------------------------------------------------

    def _origin(self, now: int) -> None:
        st = self._origin_state
        if st in ("off", "done"):
            return
        if not self.link.connected or self._link_blocker():
            return
        if st == "start":
            if not self._origin_listening:
                self._origin_listening = True
                self.link.on("GPS_GLOBAL_ORIGIN", lambda _m, _t: self._origin_seen.set())
            self.link.command(mavlink2.MAV_CMD_REQUEST_MESSAGE, mavlink2.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN)
            self._origin_state, self._origin_asked_ns = "asked", now
            return
        if self._origin_seen.is_set():
            self._origin_state = "done"
            self.counters["origin_present"] += 1
            return
        if now - self._origin_asked_ns < _ORIGIN_WAIT_NS:
            return
        if self._origin_attempts >= _ORIGIN_ATTEMPTS:
            self._origin_state = "done"
            log.warning("the autopilot never confirmed the EKF origin (GPS_GLOBAL_ORIGIN)")
            return
        self._send_origin(now)
        self._origin_attempts += 1
        self.link.command(mavlink2.MAV_CMD_REQUEST_MESSAGE, mavlink2.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN)
        self._origin_asked_ns = now

    def _send_origin(self, now: int) -> None:
        target = int(self.link.target_system)
        m = mavlink2.MAVLink_set_gps_global_origin_message(
            target,
            int(round(self.cfg.origin_lat_deg * 1e7)),
            int(round(self.cfg.origin_lon_deg * 1e7)),
            int(round(self.cfg.origin_alt_m * 1000)),
            self._usec(now),
        )
        if self._send(m):
            self.counters["origin_sent"] += 1
