"""The odometry EKF component: IMU + DVL + depth + autopilot attitude (+ absolute fixes) -> ``nav/odometry``.

Frames and units (docs/conventions.md): world = local NED with x, y from the point where navigation started and
z = depth (origin at the surface); body = FRD at the vehicle reference point. The filter itself is
:class:`onboard.nav.ins.InsEkf` (16-state error-state EKF on filterpy).

Inputs
    autopilot/imu       sensor_msgs/Imu, gyro rad/s and specific force m/s^2 in body FRD. Drives the prediction.
    autopilot/attitude  world_q_body; roll/pitch with ``ekf.attitude_sigma_deg``, heading with ``ekf.heading_sigma_deg``
                        white noise plus a slowly varying compass error state (``ekf.heading_bias_sigma_deg``, ``ekf.heading_bias_correlation_s``)
                        (a consider state in "dvl" mode, estimated in "absolute" mode).
    autopilot/pressure  absolute pressure; depth = (p - p_atm) / (rho g) from the ``water`` section (the sensor is
                        taken at the body reference point: no lever arm).
    dvl/velocity        DVL velocity of the transducer point (frame "body": FRD axes; frame "dvl": device axes,
                        rotated here by body_R_dvl). Model ``v_dvl = R^T v + omega x r_dvl`` with the lever arm
                        r_dvl = frames.body_T_dvl. Rejected: invalid / lock loss, figure of merit above
                        ``ekf.dvl_max_fom_mps``, non-finite values, innovations beyond the chi-square gate.
    nav/fix             world-NED position fixes (USBL / iLBL), fused in ``ekf.mode = "absolute"`` only, with a
                        chi-square(3) outlier gate; ignored (counted) in "dvl" mode.

Time: everything is ordered by message stamps. The filter time is the stamp of the last prediction. IMU
samples at or before it are out of order and skipped; a measurement ahead of it waits in a small buffer until
the IMU interval that contains it, which is then split at the measurement stamp; one behind it by at most
``ekf.max_lag_s`` is applied at once, an older one is stale and skipped. An IMU interval longer than
``ekf.imu_max_gap_s`` is coasted (constant velocity/attitude, inflated noise), and so is the filter up to a
measurement that far ahead of a silent IMU. All skips are counted in :class:`EkfStats` and shown in health.

Output ``nav/odometry`` (nav_msgs/Odometry, every ``ekf.odometry_decimation``-th IMU step): header frame
"world", child "body"; pose = body in world NED; pose.covariance 6x6 row-major in ROS order
[x y z rotx roty rotz], position in world NED (m^2), rotation about the fixed world axes (rad^2,
``R_true = exp(dphi) R``); twist = body-FRD velocity of the body reference point and bias-corrected rate,
twist.covariance [vx vy vz wx wy wz] (angular block = gyro-bias estimate covariance). The covariance is the
*absolute* one; for the relative motion between two keyframes use :mod:`onboard.mapping.relative`, which turns a
run of odometry messages into a gtsam-ordered [rot, trans] relative pose covariance.

A state or covariance that turns non-finite resets the filter (counted); it restarts from the next IMU sample
at the last good position.

Lock loss: while the DVL is invalid nothing corrects the velocity, so velocity and position covariance grow
with the IMU noise. By default (``ekf.smooth_position = true``) DVL, attitude and depth updates never move the
horizontal position: it changes only by integrating velocity (and by fixes in absolute mode), so regaining
lock corrects velocity (and the biases/attitude that explain the error) but the position does not jump, and
heading updates do not shift it either (odometry like a REP-105 odom frame). The Joseph-form update keeps the
covariance consistent with that gain.
"""

from __future__ import annotations

import bisect
import logging
import math
from collections.abc import Callable
from dataclasses import dataclass, field, fields
from typing import Any

import numpy as np
from scipy.stats import chi2

from onboard.bus import types as msgs
from onboard.config import OasisConfig
from onboard.frames import RigidTransform, quat_from_rot, rot_from_quat, rot_from_rpy
from onboard.nav.checkpoint import ekf_state, restore_ekf
from onboard.nav.ins import BG, P_, ImuStep, InsEkf, InsNoise, UpdateResult, euler_from_rot
from onboard.runtime import HEALTH_DEGRADED, HEALTH_OK, HEALTH_STARTING, Output
from onboard.state import CheckpointStore

log = logging.getLogger("oasis.nav.ekf")

IMU, ATTITUDE, PRESSURE, DVL, FIX = (
    "autopilot/imu",
    "autopilot/attitude",
    "autopilot/pressure",
    "dvl/velocity",
    "nav/fix",
)
ODOMETRY = "nav/odometry"


@dataclass
class EkfStats:
    """What the EKF did with its inputs (all counts since start)."""

    imu: int = 0
    imu_out_of_order: int = 0
    imu_gaps: int = 0
    coasted_s: float = 0.0
    dvl_used: int = 0
    dvl_invalid: int = 0
    dvl_fom_rejected: int = 0
    dvl_gated: int = 0
    depth_used: int = 0
    depth_gated: int = 0
    attitude_used: int = 0
    attitude_skipped: int = 0
    fix_used: int = 0
    fix_gated: int = 0
    fix_forced: int = 0
    fix_ignored: int = 0
    stale: int = 0
    before_init: int = 0
    buffer_overflow: int = 0
    malformed: int = 0
    resets: int = 0
    published: int = 0

    def as_dict(self) -> dict[str, float]:
        return {f.name: getattr(self, f.name) for f in fields(self)}


@dataclass(order=True)
class _Pending:
    stamp_ns: int
    seq: int
    stream: str = field(compare=False)
    msg: Any = field(compare=False)


def _vec(v: Any) -> np.ndarray:
    return np.array([v.x, v.y, v.z], dtype=float)


class EkfComponent:
    """Runtime component ``ekf`` (see the module docstring)."""

    name = "ekf"
    inputs = (IMU, ATTITUDE, PRESSURE, DVL, FIX)

    def __init__(self, config: OasisConfig | None = None) -> None:
        cfg = config or OasisConfig()
        self.cfg = cfg.ekf
        self.water = cfg.water
        self.dvl_cfg = cfg.dvl
        e = self.cfg
        self.filter = InsEkf(
            InsNoise(
                e.gyro_noise_rps,
                e.accel_noise_mps2,
                e.gyro_bias_walk,
                e.accel_bias_walk,
                e.coast_accel_sigma_mps2,
                e.coast_rate_sigma_rps,
                math.radians(e.heading_bias_sigma_deg),
                e.heading_bias_correlation_s,
            ),
            cfg.water.gravity_mps2,
            e.dvl_rate_smoothing_s,
        )
        body_T_dvl = RigidTransform.from_config(cfg.frames.body_T_dvl)
        self.dvl_lever = body_T_dvl.t.copy()
        self.body_R_dvl = body_T_dvl.R.copy()
        self.absolute = e.mode == "absolute"
        self.stats = EkfStats()
        self._gate = float(chi2.ppf(e.gate_confidence, 3))
        self._gate1 = float(chi2.ppf(e.gate_confidence, 1))
        self._fix_gate = float(chi2.ppf(e.fix_gate_confidence, 3))
        self._att_sigma = math.radians(e.attitude_sigma_deg)
        self._head_sigma = math.radians(e.heading_sigma_deg)
        self._max_pitch = math.radians(e.max_euler_pitch_deg)
        self._rho_g = cfg.water.fluid_density_kgm3 * cfg.water.gravity_mps2
        # states an update may correct: not x, y with smooth_position; not the compass bias in DVL mode, where
        # it is unobservable and kept as a Schmidt "consider" state (its variance then stays the prior exactly,
        # instead of shrinking from linearisation errors as an unobservable EKF state does)
        mask = np.ones(16, dtype=bool)
        if e.smooth_position:
            mask[0:2] = False
        if not self.absolute:
            mask[15] = False
        self._mask = None if mask.all() else mask
        self.t_ns: int | None = None  # filter time
        self.initialised_at_ns: int | None = None
        self._last_imu: tuple[np.ndarray, np.ndarray] | None = None
        self._last_imu_ns: int | None = None
        self._pending: list[_Pending] = []
        self._seq = 0
        self._steps = 0
        self._latest_ns = 0  # newest stamp seen on any input
        self._init_attitude: tuple[int, np.ndarray] | None = None
        self._init_depth: tuple[int, float, float] | None = None
        self._init_accel: list[np.ndarray] = []
        self._first_imu_ns: int | None = None
        self._rejections = {DVL: 0, PRESSURE: 0, FIX: 0}
        self._last_used: dict[str, int | None] = {DVL: None, FIX: None, ATTITUDE: None, PRESSURE: None}
        self._dvl_state = "no data"
        self._last_good: tuple[np.ndarray, float] | None = None  # (position, horizontal sigma) last published
        # state that survives a restart (onboard/nav/checkpoint.py, onboard/state.py)
        self._store = CheckpointStore.for_component(cfg, self.name)
        self.resume_note = self._resume()

    # --- runtime interface -------------------------------------------------------------------
    @property
    def initialised(self) -> bool:
        return self.t_ns is not None

    def handle(self, stream: str, msg: Any) -> list[Output]:
        try:
            stamp = msgs.stamp_ns(msg)
        except (AttributeError, TypeError, ValueError):
            self.stats.malformed += 1
            return []
        self._latest_ns = max(self._latest_ns, stamp)
        if stream == IMU:
            return self._on_imu(stamp, msg)
        if stream == FIX and not self.absolute:
            self.stats.fix_ignored += 1
            return []
        if stream not in (ATTITUDE, PRESSURE, DVL, FIX):
            return []
        if not self.initialised:
            self._remember_for_init(stream, stamp, msg)
            return []
        if stamp < self.t_ns - int(self.cfg.max_lag_s * 1e9):
            self.stats.stale += 1
            return []
        if stamp <= self.t_ns:
            self._apply(stream, msg)
            return []
        bisect.insort(self._pending, _Pending(stamp, self._seq, stream, msg))
        self._seq += 1
        if len(self._pending) > self.cfg.measurement_buffer:
            self._pending.pop(0)
            self.stats.buffer_overflow += 1
        # a measurement this far ahead means the IMU is silent: coast to it (and to anything before it)
        if stamp - self.t_ns > int(self.cfg.imu_max_gap_s * 1e9):
            return self._coast_through(stamp)
        return []

    def health_status(self) -> tuple[int, str]:
        s = self.stats
        if not self.initialised:
            extra = f", {s.resets} resets" if s.resets else ""
            return HEALTH_STARTING, f"waiting for IMU/attitude (imu {s.imu}, before-init {s.before_init}{extra})"
        sig = self.position_sigma_m()
        counts = (
            f"imu {s.imu} (ooo {s.imu_out_of_order}, gaps {s.imu_gaps}), dvl {s.dvl_used} "
            f"(invalid {s.dvl_invalid}, fom {s.dvl_fom_rejected}, gated {s.dvl_gated}), stale {s.stale}"
        )
        timeout = int(self.cfg.sensor_timeout_s * 1e9)
        problems = []
        if self._last_imu_ns is None or self._latest_ns - self._last_imu_ns > int(self.cfg.imu_max_gap_s * 1e9):
            problems.append("no IMU, coasting")
        last_dvl = self._last_used[DVL]
        if not self.absolute and (last_dvl is None or self._latest_ns - last_dvl > timeout):
            problems.append(f"DVL {self._dvl_state}: dead-reckoning on the IMU")
        if self.absolute:
            last_fix = self._last_used[FIX]
            if last_fix is None:
                problems.append("no position fix yet")
            elif self._latest_ns - last_fix > timeout:
                problems.append(f"no fix for {(self._latest_ns - last_fix) / 1e9:.1f} s")
        text = f"position sigma {sig:.2f} m; " + counts
        if self._store.enabled:
            text += f"; {self.resume_note}" if self.resume_note.startswith("resumed") else "; fresh start"
        if problems:
            return HEALTH_DEGRADED, "; ".join(problems) + "; " + text
        return HEALTH_OK, text

    def position_sigma_m(self) -> float:
        """Horizontal position 1-sigma (sqrt of the larger eigenvalue of the xy covariance), metres."""
        if not self.initialised:
            return math.inf
        return float(math.sqrt(max(np.linalg.eigvalsh(self.filter.P[0:2, 0:2]))))

    # --- IMU and prediction ------------------------------------------------------------------
    def _on_imu(self, stamp: int, msg: Any) -> list[Output]:
        gyro, accel = _vec(msg.angular_velocity), _vec(msg.linear_acceleration)
        if not (np.isfinite(gyro).all() and np.isfinite(accel).all()):
            self.stats.malformed += 1
            return []
        if not self.initialised:
            return self._try_initialise(stamp, gyro, accel)
        if stamp <= self.t_ns:
            self.stats.imu_out_of_order += 1
            return []
        self.stats.imu += 1
        prev = self._last_imu
        # a gap since the previous IMU sample (even if measurements made the filter coast meanwhile)
        gap = prev is None or (stamp - self._last_imu_ns) > int(self.cfg.imu_max_gap_s * 1e9)
        if gap:
            self.stats.imu_gaps += 1
        step_gyro = gyro if prev is None else 0.5 * (prev[0] + gyro)
        step_accel = accel if prev is None else 0.5 * (prev[1] + accel)
        while self._pending and self._pending[0].stamp_ns <= stamp:
            m = self._pending.pop(0)
            self._predict_to(m.stamp_ns, step_gyro, step_accel, gap)
            self._apply(m.stream, m.msg)
        self._predict_to(stamp, step_gyro, step_accel, gap)
        self._last_imu = (gyro, accel)
        self._last_imu_ns = stamp
        if gap:
            # the filter's rate is unknown after a coast; use this sample's
            self.filter.omega = self.filter.omega_lp = gyro - self.filter.x[BG]
        self._steps += 1
        if not (np.isfinite(self.filter.x).all() and np.isfinite(self.filter.P).all()):
            self._reset("the state or covariance became non-finite")
            return []
        if self._steps % self.cfg.odometry_decimation == 0:
            self._last_good = (self.filter.x[P_].copy(), math.sqrt(float(np.trace(self.filter.P[0:2, 0:2]))))
            if self._store.due():
                self.save_checkpoint()
            return [(ODOMETRY, self.odometry())]
        return []

    def save_checkpoint(self) -> bool:
        """Write the filter state now (atomic; at most every ``run.checkpoint_interval_s`` from the IMU loop)."""
        state = ekf_state(self)
        return state is not None and self._store.save(state, self.t_ns)

    def _resume(self) -> str:
        """Continue from this dive's checkpoint when there is a young enough one (else start fresh, saying why)."""
        found = self._store.load_for_resume()
        if found.state is not None and restore_ekf(self, found.state):
            log.warning(
                "EKF %s: continuing at %s (t %.3f s)",
                found.reason,
                np.array2string(self.filter.x[P_], precision=2),
                self.t_ns / 1e9,
            )
            return found.reason
        if self._store.enabled:
            log.info("EKF: %s", found.reason)
        return found.reason

    def _reset(self, why: str) -> None:
        """Start again from the next IMU sample (counted; health reports it)."""
        log.error("EKF reset: %s", why)
        self.stats.resets += 1
        self.t_ns = None
        self._pending.clear()
        self._last_imu = None
        self._first_imu_ns = None
        self._init_accel.clear()

    def _predict_to(self, stamp: int, gyro: np.ndarray, accel: np.ndarray, coast: bool) -> None:
        dt = (stamp - self.t_ns) / 1e9
        if dt <= 0:
            return
        if coast:
            self.filter.coast(dt)
            self.stats.coasted_s += dt
        else:
            self.filter.propagate(ImuStep(dt, gyro, accel))
        self.t_ns = stamp

    def _coast_through(self, stamp: int) -> list[Output]:
        out = []
        while self._pending and self._pending[0].stamp_ns <= stamp:
            m = self._pending.pop(0)
            self._predict_to(m.stamp_ns, np.zeros(3), np.zeros(3), True)
            self._apply(m.stream, m.msg)
            out.append((ODOMETRY, self.odometry()))
        return out

    # --- initialisation ------------------------------------------------------------------------
    def _remember_for_init(self, stream: str, stamp: int, msg: Any) -> None:
        self.stats.before_init += 1
        if stream == ATTITUDE:
            q = msg.quaternion
            wxyz = np.array([q.w, q.x, q.y, q.z], dtype=float)
            if np.isfinite(wxyz).all() and np.linalg.norm(wxyz) > 0.5:
                self._init_attitude = (stamp, rot_from_quat(wxyz))
        elif stream == PRESSURE:
            depth, var = self._depth_of(msg)
            if depth is not None:
                self._init_depth = (stamp, depth, var)

    def _try_initialise(self, stamp: int, gyro: np.ndarray, accel: np.ndarray) -> list[Output]:
        e = self.cfg
        if self._first_imu_ns is None:
            self._first_imu_ns = stamp
        fresh = int(1e9)
        heading_sigma = math.radians(e.init_heading_sigma_deg)
        if self._init_attitude is not None and abs(stamp - self._init_attitude[0]) <= fresh:
            rot = self._init_attitude[1]
        else:
            self._init_accel.append(accel)
            if (stamp - self._first_imu_ns) < int(e.init_wait_s * 1e9):
                self.stats.before_init += 1
                return []
            f = np.mean(self._init_accel, axis=0)
            # at rest f = R^T (0, 0, -g): roll = atan2(-f_y, -f_z), pitch = atan2(f_x, sqrt(f_y^2 + f_z^2))
            roll = math.atan2(-f[1], -f[2])
            pitch = math.atan2(f[0], math.hypot(f[1], f[2]))
            rot = rot_from_rpy(roll, pitch, 0.0)
            heading_sigma = math.pi
        if self._init_depth is not None and abs(stamp - self._init_depth[0]) <= fresh:
            depth, depth_sigma = self._init_depth[1], math.sqrt(self._init_depth[2])
        else:
            depth, depth_sigma = 0.0, e.init_depth_sigma_m
        xy_sigma = e.init_position_sigma_m if self.absolute else 1e-3
        xy = np.zeros(2)
        if self._last_good is not None and not self.absolute:
            # a restart after a reset continues from the last good position, with its uncertainty
            xy, xy_sigma = self._last_good[0][:2], max(xy_sigma, self._last_good[1])
        att = math.radians(e.init_attitude_sigma_deg)
        # attitude error is body-frame; at small roll/pitch the body z axis is close to the world z axis
        sigmas = np.array(
            [xy_sigma, xy_sigma, depth_sigma]
            + [e.init_velocity_sigma_mps] * 3
            + [att, att, heading_sigma]
            + [e.init_gyro_bias_sigma_rps] * 3
            + [e.init_accel_bias_sigma_mps2] * 3
            + [math.radians(e.heading_bias_sigma_deg)]
        )
        self.filter.initialise(np.array([xy[0], xy[1], depth]), np.zeros(3), rot, np.zeros(3), np.zeros(3), sigmas)
        self._init_accel.clear()
        self.filter.omega = gyro.copy()
        self.filter.omega_lp = gyro.copy()
        self.t_ns = self.initialised_at_ns = stamp
        self._last_imu = (gyro, accel)
        self._last_imu_ns = stamp
        self.stats.imu += 1
        log.info(
            "EKF initialised at %.3f s (heading %s)",
            stamp / 1e9,
            "from the autopilot" if heading_sigma < math.pi else "unknown",
        )
        return []

    # --- measurements --------------------------------------------------------------------------
    def _apply(self, stream: str, msg: Any) -> None:
        stamp = msgs.stamp_ns(msg)
        try:
            if stream == DVL:
                self._apply_dvl(stamp, msg)
            elif stream == PRESSURE:
                self._apply_depth(stamp, msg)
            elif stream == ATTITUDE:
                self._apply_attitude(stamp, msg)
            elif stream == FIX:
                self._apply_fix(stamp, msg)
        except (AttributeError, TypeError, ValueError, np.linalg.LinAlgError) as exc:
            self.stats.malformed += 1
            log.debug("EKF: skipped a %s message: %s", stream, exc)

    def _gated_update(
        self, stream: str, attempt: Callable[[float | None], UpdateResult], gate: float, inflate: Callable[[], None]
    ) -> tuple[UpdateResult, bool]:
        """Run ``attempt(gate)``; after ``max_consecutive_rejections`` rejections in a row, ``inflate()`` the
        covariance and force the measurement in, so a filter that has drifted cannot lock itself out.
        Returns (result, forced)."""
        res = attempt(gate)
        if res.accepted:
            self._rejections[stream] = 0
            return res, False
        self._rejections[stream] += 1
        if self._rejections[stream] < self.cfg.max_consecutive_rejections:
            return res, False
        self._rejections[stream] = 0
        inflate()
        return attempt(None), True

    def _apply_dvl(self, stamp: int, msg: Any) -> None:
        v = _vec(msg.velocity)
        if not msg.valid:
            self.stats.dvl_invalid += 1
            self._dvl_state = "lock lost"
            return
        fom = float(msg.figure_of_merit_mps)
        if math.isfinite(fom) and fom >= 0 and fom > self.cfg.dvl_max_fom_mps:
            self.stats.dvl_fom_rejected += 1
            self._dvl_state = f"figure of merit {fom:.3f} m/s too high"
            return
        if not np.isfinite(v).all():
            self.stats.malformed += 1
            return
        C = np.asarray(msg.covariance, dtype=float).reshape(3, 3) if len(msg.covariance) == 9 else np.zeros((3, 3))
        if not np.isfinite(C).all() or (np.diag(C) <= 0).any():
            C = np.eye(3) * self.dvl_cfg.velocity_sigma_mps**2
        if msg.header.frame_id == "dvl":
            v = self.body_R_dvl @ v
            C = self.body_R_dvl @ C @ self.body_R_dvl.T
        C = 0.5 * (C + C.T)
        floor = self.cfg.dvl_sigma_floor_mps**2
        lo = float(np.linalg.eigvalsh(C)[0])
        if lo < floor:
            C = C + np.eye(3) * (floor - lo)
        f = self.filter
        C = C + f.lever_noise(self.dvl_lever)

        def attempt(gate: float | None) -> UpdateResult:
            return f.measure(v, *f.dvl_model(self.dvl_lever), C, gate=gate, gain_mask=self._mask)

        def inflate() -> None:  # the velocity estimate has run away (long loss, bad bias): widen it
            y = v - f.dvl_model(self.dvl_lever)[0]
            f.inflate_velocity(float(y @ y))

        res, _ = self._gated_update(DVL, attempt, self._gate, inflate)
        if res.accepted:
            self.stats.dvl_used += 1
            self._last_used[DVL] = stamp
            self._dvl_state = "ok"
        else:
            self.stats.dvl_gated += 1
            self._dvl_state = "rejected by the gate"

    def _depth_of(self, msg: Any) -> tuple[float | None, float]:
        p = float(msg.fluid_pressure)
        if not math.isfinite(p) or p <= 0:
            return None, 0.0
        depth = (p - self.water.atmospheric_pressure_pa) / self._rho_g
        var = self.cfg.depth_sigma_m**2
        mv = float(msg.variance)
        if math.isfinite(mv) and mv > 0:
            var = max(var, mv / self._rho_g**2)
        return depth, var

    def _apply_depth(self, stamp: int, msg: Any) -> None:
        depth, var = self._depth_of(msg)
        if depth is None:
            self.stats.malformed += 1
            return
        f = self.filter
        z, R = np.array([depth]), np.array([[var]])

        def inflate() -> None:
            f.P[2, 2] += float((depth - f.x[2]) ** 2)

        res, _ = self._gated_update(
            PRESSURE,
            lambda gate: f.measure(z, *f.depth_model(), R, gate=gate, gain_mask=self._mask),
            self._gate1,
            inflate,
        )
        if res.accepted:
            self.stats.depth_used += 1
            self._last_used[PRESSURE] = stamp
        else:
            self.stats.depth_gated += 1

    def _apply_attitude(self, stamp: int, msg: Any) -> None:
        q = msg.quaternion
        wxyz = np.array([q.w, q.x, q.y, q.z], dtype=float)
        if not np.isfinite(wxyz).all() or np.linalg.norm(wxyz) < 0.5:
            self.stats.malformed += 1
            return
        z = euler_from_rot(rot_from_quat(wxyz))
        if abs(z[1]) > self._max_pitch or abs(euler_from_rot(self.filter.rot)[1]) > self._max_pitch:
            self.stats.attitude_skipped += 1
            return
        use_heading = self.cfg.use_heading
        hx, H = self.filter.euler_model(use_heading)
        sig = [self._att_sigma, self._att_sigma] + ([self._head_sigma] if use_heading else [])
        R = np.diag(np.square(sig))
        self.filter.measure(z[: len(sig)], hx, H, R, residual=self.filter.angle_residual, gain_mask=self._mask)
        self.stats.attitude_used += 1
        self._last_used[ATTITUDE] = stamp

    def _apply_fix(self, stamp: int, msg: Any) -> None:
        p = _vec(msg.pose.pose.position)
        if not np.isfinite(p).all():
            self.stats.malformed += 1
            return
        C6 = np.asarray(msg.pose.covariance, dtype=float)
        C = C6.reshape(6, 6)[:3, :3] if C6.size == 36 else np.zeros((3, 3))
        if not np.isfinite(C).all() or (np.diag(C) <= 0).any():
            C = np.eye(3) * self.cfg.fix_sigma_m**2
        C = 0.5 * (C + C.T)
        f = self.filter
        miss = float(np.linalg.norm(p - f.x[P_]))

        def inflate() -> None:  # several fixes in a row disagree with the estimate: the estimate is what is wrong
            f.inflate_position(miss**2)

        res, forced = self._gated_update(
            FIX, lambda gate: f.measure(p, *f.position_model(), C, gate=gate), self._fix_gate, inflate
        )
        if forced:
            self.stats.fix_forced += 1
            log.warning(
                "EKF: %d fixes rejected in a row; forced one %.1f m from the estimate",
                self.cfg.max_consecutive_rejections,
                miss,
            )
        if res.accepted:
            self.stats.fix_used += 1
            self._last_used[FIX] = stamp
        else:
            self.stats.fix_gated += 1

    # --- output -------------------------------------------------------------------------------
    def odometry(self) -> Any:
        """The current estimate as nav_msgs/Odometry (see the module docstring for frames and ordering)."""
        f = self.filter
        pose = msgs.Pose(position=msgs.point(f.x[P_]), orientation=msgs.quaternion(quat_from_rot(f.rot)))
        twist = msgs.Twist(linear=msgs.vector3(f.body_velocity()), angular=msgs.vector3(f.omega))
        self.stats.published += 1
        return msgs.Odometry(
            header=msgs.header(self.t_ns, "world"),
            child_frame_id="body",
            pose=msgs.PoseWithCovariance(pose=pose, covariance=msgs.f64(f.pose_covariance_ros(), 36)),
            twist=msgs.TwistWithCovariance(twist=twist, covariance=msgs.f64(f.twist_covariance(), 36)),
        )


__all__ = ["EkfComponent", "EkfStats"]
