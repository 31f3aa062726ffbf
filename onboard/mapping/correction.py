"""The applied map->odom correction (ROS REP-105): what reaches the autopilot.

Component ``correction``: inputs ``nav/odometry`` (nav_msgs/Odometry, world_T_body) and ``nav/map_correction``
(MapCorrection: the correction the mapper estimates after each keyframe update); outputs ``nav/corrected`` (the
position sent, one per odometry sample) and ``nav/correction_status`` (NavCorrectionStatus, on change and at 1 Hz).

The mapper says where the map puts the vehicle; this module decides what the autopilot is told. A correction is a
translation ``t`` (world NED, m) and a rotation ``yaw`` about world down (rad): ``p_sent = Rz(yaw) p_odom + t``,
``R_sent = Rz(yaw) R_odom``. Roll and pitch are never corrected: they are the autopilot's own attitude.

- :class:`PlanarCorrection` is that transform; :func:`planar_correction` the one that maps an odometry pose onto a
  map pose (exact in position and heading at that pose).
- :class:`ConsistencyGate` decides whether the map is trusted, with hysteresis: it leaves (stops trusting) when the
  map's pose lies beyond the ``correction.gate_leave_confidence`` chi-square(3) quantile of the odometry's and the
  map's position covariance (plus ``gate_floor_m``), and enters again only when an estimate lies within the lower
  ``gate_enter_confidence`` quantile and at least ``gate_min_dwell_s`` after the last leave. Leaving is immediate (an
  inconsistent map must not steer the vehicle for a dwell time).
- :class:`AppliedCorrection` holds the applied correction and moves it toward the trusted estimate at a bounded
  rate, measured at the vehicle's position (so a heading correction far from the origin does not swing the position
  through its lever arm): per step at most ``hold_translation_rate_mps * dt + translation_per_metre * travelled``,
  capped at ``max_translation_rate_mps * dt`` (the heading likewise, ``*_yaw_*``). Spread over the vehicle's own
  motion, a correction adds at most ``translation_per_metre`` to the drift per metre travelled. Those slow budgets
  alone leave a large gap open for hundreds of metres (a 0.5 m drift found when the map is first trusted closes at
  ~1-3 cm per metre), so the step may instead be ``(gap - deadband) * dt / convergence_time_s``, if larger: a first-
  order convergence of the part of the gap beyond ``convergence_deadband_m`` (ArduSub's least assumed position noise)
  and beyond ``convergence_deadband_sigma`` of the map's own 1-sigma at that keyframe (a map that says it is uncertain
  is not chased), still never faster than the maximum rates. The maximum rate is the innovation bound: EKF3 fuses the
  sent position with at least ``VISO_POS_M_NSE`` (0.2 m) of noise, and at 5 cm/s a 5 Hz output moves 1 cm per message,
  a twentieth of that, which it takes as slow motion (a position hold creeps after it), never as a jump.
  Measured trade-off (simulated Run 4, the correction re-run alone by onboard/harness/eval/correction_replay.py): the
  sent APE approaches the map's only as fast as it inherits the map's jumps (the map estimate's RPE is ~3x the
  odometry's); with no deadband, 20 s gave +14 % APE over the map's at 1.4x the odometry's RPE, 5 s +3 % at 1.8x. While the map is not trusted the applied
  correction is held (not dropped back to the odometry): a gate switch is continuous. A gap larger than
  ``reset_gap_m`` / ``reset_gap_deg`` for ``reset_confirm_s`` on end (a map that jumped for a few keyframes is not
  followed by a step) is closed at once as a *declared reset*, at most one per ``reset_min_interval_s``; ``reset_count`` counts them and the MAVLink output bumps its ``reset_counter`` on each
  (and on nothing else).

Optional, off by default (``filter_map_noise_m`` 0): a :class:`CorrectionFilter` between the gate and the applied
correction, a Kalman filter on the map->odom offset at the vehicle (process noise the odometry's drift per metre and
per second, measurement noise the map correction's keyframe-to-keyframe jitter), so what the applied correction
converges on is an average of the trusted estimates rather than the newest; and ``convergence_distance_m``, a
first-order convergence per metre travelled (the RPE is scored per metre, so a correction spread over the motion
costs least). A declared reset is still decided on the map's own estimate, and closes onto it (the filter restarts
there). Measured (correction replay, parameters chosen on Runs 1-2, Runs 3-5 held out): a filter of 0.6 m / 5 deg
with a 5 m convergence distance and no deadband gave Run 4 +21 % sent APE over the map's (from +32 %) but Run 3
+21 % (from +14 %) at 1.50x the odometry's RPE, so it is not the default: the lag after a persistent loop-closure
step (Run 4 at ~100 s: 0.8 m within 1 s, held after) is what the sent APE pays, and no fixed gain told that step from
the map's heading flips on these runs.

Also optional, off by default (``filter_step_false_alarm_updates`` 0): a :class:`StepDetector` in the filter, a two-
sided CUSUM per axis (x, y, z, heading) on the innovations divided by their predicted 1-sigma. A persistent step
gives a run of same-sign innovations, whose sum passes the threshold; flips alternate and cancel. The reference
``k`` is half ``filter_step_shift_sigma``; the threshold ``h`` gives one false alarm per
``filter_step_false_alarm_updates`` on white noise over the eight one-sided tests (Siegmund's run-length
approximation, :func:`cusum_threshold`; k 0.5 and one false alarm per 3600 updates give h 8.4). On an alarm the filter
takes the estimate (gain one), and the applied correction closes the gap without the sigma deadband, still at most
at the maximum rates, until it is within ``convergence_deadband_m`` / ``_deg``. With ``filter_as_target`` False the
target stays the newest trusted estimate (as without the filter) and the filter only watches for steps. Measured
(correction replay, filter 0.6 m / 5 deg, one false alarm per 3600 updates, k 0.5 sigma; no alarm on Runs 1-3 and 5,
whose sent streams are unchanged): as a detector only, Run 4 one alarm at 110 s (the step at ~100 s), sent APE +22.5 %
over the map's (from +32 %) at 1.34x the odometry's RPE (from 1.24x); with the filter as target Run 3 +21.9 % and Run 4
+23.0 %. Run 3's +13.9 % (heading flips, no step) is untouched and Run 4 stays above +10 %, so it is not the default.

Covariance of what is sent (ROS order x, y, z, rx, ry, rz, world axes): the sent position differs from the map's
estimate by the remaining gap ``d_m`` and from the odometry by the applied offset ``d_o``; both
``P_map(t) + d_m d_m^T`` and ``P_odom(t) + d_o d_o^T`` bound its error, and the one with the smaller trace is
published. ``P_map(t)`` is the map's keyframe covariance plus the odometry's covariance growth since that keyframe.
Yaw the same way; roll and pitch are the odometry's.
"""

from __future__ import annotations

import logging
import math
from collections import Counter
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from scipy.optimize import brentq
from scipy.stats import chi2

from onboard.bus import types as msgs
from onboard.config import CorrectionConfig, OasisConfig
from onboard.frames import quat_from_rot, rot_from_quat, rot_z
from onboard.runtime import HEALTH_DEGRADED, HEALTH_OK, HEALTH_STARTING, Output
from onboard.state import CheckpointStore

log = logging.getLogger("oasis.correction")

ODOMETRY, CORRECTING, HOLDING = "odometry", "correcting", "holding"
_MAX_STEP_S = 0.2  # longest interval one rate-limited step may use (an odometry gap is not a licence to jump)
_STATUS_PERIOD_NS = 1_000_000_000


def yaw_of(R: np.ndarray) -> float:
    """Heading (rad, about world down) of a world_R_body rotation, ZYX convention."""
    return math.atan2(R[1, 0], R[0, 0])


def wrap(a: float) -> float:
    """Angle in [-pi, pi)."""
    return math.remainder(a, 2 * math.pi)


@dataclass(frozen=True)
class PlanarCorrection:
    """map->odom correction: ``p_map = Rz(yaw) p_odom + t`` (world NED, m; yaw rad about world down)."""

    t: np.ndarray = field(default_factory=lambda: np.zeros(3))
    yaw: float = 0.0

    def position(self, p_odom: np.ndarray) -> np.ndarray:
        return rot_z(self.yaw) @ np.asarray(p_odom, dtype=float) + self.t

    def rotation(self, R_odom: np.ndarray) -> np.ndarray:
        return rot_z(self.yaw) @ np.asarray(R_odom, dtype=float)

    def is_identity(self) -> bool:
        return not np.any(self.t) and self.yaw == 0.0


def planar_correction(p_map: np.ndarray, yaw_map: float, p_odom: np.ndarray, yaw_odom: float) -> PlanarCorrection:
    """The correction that carries the odometry pose (p_odom, yaw_odom) onto the map pose (p_map, yaw_map)."""
    yaw = wrap(yaw_map - yaw_odom)
    return PlanarCorrection(np.asarray(p_map, dtype=float) - rot_z(yaw) @ np.asarray(p_odom, dtype=float), yaw)


@dataclass(frozen=True)
class CorrectionEstimate:
    """The mapper's correction at one keyframe (a MapCorrection message).

    ``map_cov`` / ``odom_cov``: 4x4 (x, y, z, yaw; world NED) of the map's and the odometry's pose there;
    ``odom_position``: the odometry's position there (world NED, m).
    """

    stamp_ns: int
    valid: bool
    correction: PlanarCorrection
    map_cov: np.ndarray
    odom_position: np.ndarray
    odom_cov: np.ndarray
    landmarks: int = 0

    @staticmethod
    def from_msg(msg: Any) -> CorrectionEstimate:
        """Parse a MapCorrection; raises ValueError on non-finite content."""
        t = np.array([msg.translation.x, msg.translation.y, msg.translation.z], dtype=float)
        p = np.array([msg.odometry_position.x, msg.odometry_position.y, msg.odometry_position.z], dtype=float)
        mc = np.asarray(msg.covariance, dtype=float)
        oc = np.asarray(msg.odometry_covariance, dtype=float)
        if mc.size != 16 or oc.size != 16:
            raise ValueError("covariances must have 16 entries")
        if not (
            np.isfinite(t).all()
            and np.isfinite(p).all()
            and math.isfinite(msg.yaw)
            and np.isfinite(mc).all()
            and np.isfinite(oc).all()
        ):
            raise ValueError("non-finite map correction")
        return CorrectionEstimate(
            msgs.stamp_ns(msg),
            bool(msg.valid),
            PlanarCorrection(t, wrap(float(msg.yaw))),
            _sym(mc.reshape(4, 4)),
            p,
            _sym(oc.reshape(4, 4)),
            int(msg.landmarks),
        )

    def position_sigma(self) -> tuple[float, float]:
        """The map's 1-sigma at the keyframe: position (m, root of the position covariance's trace) and heading (rad)."""
        return (
            math.sqrt(max(float(np.trace(self.map_cov[:3, :3])), 0.0)),
            math.sqrt(max(float(self.map_cov[3, 3]), 0.0)),
        )

    def consistency_statistic(self, floor_m: float) -> float:
        """Squared Mahalanobis distance between the map's and the odometry's position at the keyframe, in their
        summed position covariance plus ``floor_m``^2 I (chi-square, 3 dof when both are honest)."""
        e = self.correction.position(self.odom_position) - self.odom_position
        P = self.map_cov[:3, :3] + self.odom_cov[:3, :3] + floor_m**2 * np.eye(3)
        try:
            return float(e @ np.linalg.solve(P, e))
        except np.linalg.LinAlgError:
            return math.inf


def _sym(M: np.ndarray) -> np.ndarray:
    return 0.5 * (M + M.T)


def _psd(M: np.ndarray) -> np.ndarray:
    w, V = np.linalg.eigh(_sym(M))
    return (V * np.maximum(w, 0.0)) @ V.T


class ConsistencyGate:
    """Whether the map is trusted, with hysteresis (see the module docstring). Times in ns of the run clock."""

    def __init__(self, enter_confidence: float, leave_confidence: float, min_dwell_s: float) -> None:
        if enter_confidence > leave_confidence:
            raise ValueError("the gate's enter quantile must not exceed its leave quantile")
        self.enter_threshold = float(chi2.ppf(enter_confidence, 3)) if enter_confidence < 1.0 else math.inf
        self.leave_threshold = float(chi2.ppf(leave_confidence, 3)) if leave_confidence < 1.0 else math.inf
        self.min_dwell_ns = int(min_dwell_s * 1e9)
        self.trusted = False
        self.enter_count = 0
        self.leave_count = 0
        self.last_leave_ns: int | None = None
        self.last_statistic = math.nan

    def update(self, stamp_ns: int, statistic: float) -> bool:
        """Feed one estimate's statistic; returns whether the map is trusted after it."""
        self.last_statistic = statistic
        if self.trusted:
            if not statistic <= self.leave_threshold:  # NaN leaves too
                self.trusted = False
                self.leave_count += 1
                self.last_leave_ns = stamp_ns
        elif statistic <= self.enter_threshold and (
            self.last_leave_ns is None or stamp_ns - self.last_leave_ns >= self.min_dwell_ns
        ):
            self.trusted = True
            self.enter_count += 1
        return self.trusted

    def distrust(self, stamp_ns: int) -> None:
        """Leave now (the estimate went invalid or stale)."""
        if self.trusted:
            self.trusted = False
            self.leave_count += 1
            self.last_leave_ns = stamp_ns


def cusum_run_length(k: float, h: float) -> float:
    """Mean run length (samples) to a false alarm of a one-sided CUSUM ``g = max(0, g + x - k)``, alarm at ``g > h``,
    on unit-variance white normal ``x`` of mean zero: Siegmund's approximation
    ``(exp(2 k b) - 2 k b - 1) / (2 k^2)``, ``b = h + 1.166``."""
    b = h + 1.166
    return (math.exp(2 * k * b) - 2 * k * b - 1) / (2 * k * k)


def cusum_threshold(k: float, run_length: float) -> float:
    """The threshold ``h`` at which a one-sided CUSUM of reference ``k`` (sigma) raises a false alarm once per
    ``run_length`` samples of white unit-variance noise (:func:`cusum_run_length` inverted)."""
    if run_length <= cusum_run_length(k, 0.0):
        return 0.0
    upper = math.log(2 * k * k * run_length + 10.0) / (2 * k) + 10.0  # exp(2 k b) past 2 k^2 L there: a bracket
    return float(brentq(lambda h: cusum_run_length(k, h) - run_length, 0.0, upper))


class StepDetector:
    """Two-sided CUSUM per axis on normalised innovations: a persistent same-sign bias (a step the filter trails)
    accumulates, alternating flips cancel. ``k`` is half the designed shift (sigma); the threshold ``h`` makes the
    ``2 * axes`` one-sided tests together raise a false alarm once per ``false_alarm_updates`` on white noise."""

    def __init__(self, axes: int, shift_sigma: float, false_alarm_updates: float) -> None:
        self.k = 0.5 * shift_sigma
        self.h = cusum_threshold(self.k, 2 * axes * false_alarm_updates)
        self.high = np.zeros(axes)
        self.low = np.zeros(axes)
        self.alarms = 0

    def update(self, normalised: np.ndarray) -> bool:
        """Feed one update's normalised innovations; True (and the sums restart) on an alarm."""
        x = np.nan_to_num(np.asarray(normalised, dtype=float), nan=0.0, posinf=0.0, neginf=0.0)
        self.high = np.maximum(0.0, self.high + x - self.k)
        self.low = np.maximum(0.0, self.low - x - self.k)
        if max(float(self.high.max()), float(self.low.max())) > self.h:
            self.alarms += 1
            self.restart()
            return True
        return False

    def restart(self) -> None:
        self.high[:] = 0.0
        self.low[:] = 0.0


class CorrectionFilter:
    """Kalman filter on the map->odom offset at the vehicle: what the applied correction converges on.

    State: the offset ``d = p_map - p_odom`` (world NED, m) at the vehicle's odometry position and the heading offset
    ``psi`` (rad), kept as a :class:`PlanarCorrection` plus its 4x4 covariance (x, y, z, yaw) at the position
    ``p_ref`` where it was last updated. Carried to the vehicle's new position ``p`` (the correction itself fixed),
    the offset moves by ``(Rz(psi) - I)(p - p_ref)``, so the heading's uncertainty reaches the position through that
    lever arm (F = [[I, dRz/dpsi (p - p_ref)], [0, 1]]). Process noise is the odometry's drift since the last update
    (``filter_drift_m_per_sqrt_m`` and ``_per_sqrt_s``, heading ``filter_drift_deg_*``: a random walk per metre
    travelled and per second), measurement noise the map correction's jitter between keyframes
    (``filter_map_noise_m`` / ``_deg``): the map's own marginal covariance is dominated by the unobservable global
    heading and cannot tell a real gap from noise. A map that keeps saying the same thing is followed; one that jumps
    back and forth is averaged. The first update starts from ``prior`` (the applied correction, with the odometry's
    covariance at that keyframe: before the map, the offset is the odometry's drift), so the first trusted map
    estimate is taken almost whole.

    With ``filter_step_false_alarm_updates`` > 0 a :class:`StepDetector` watches the innovations, each divided by its
    predicted 1-sigma (white, unit variance while the map only jitters as the measurement noise says): when one
    axis's same-sign sum passes the threshold, the map's offset has moved for real (a loop closure it keeps
    saying), the filter takes that estimate (gain one, covariance the measurement noise) and ``step_detected`` is
    set for the applied correction, which then closes the gap at its maximum rates.
    """

    def __init__(self, cfg: CorrectionConfig) -> None:
        self.cfg = cfg
        self.correction: PlanarCorrection | None = None
        self.cov = np.zeros((4, 4))
        self.p_ref = np.zeros(3)
        self.travelled_m = 0.0  # since the last update
        self.elapsed_s = 0.0
        self.updates = 0
        self.last_nis = math.nan  # normalised innovation squared of the last update (chi-square 4 when tuned)
        self.detector = (
            StepDetector(4, cfg.filter_step_shift_sigma, cfg.filter_step_false_alarm_updates)
            if cfg.filter_step_false_alarm_updates > 0.0
            else None
        )
        self.step_detected = False  # the last update raised a step alarm (the filter jumped to the estimate)

    @property
    def enabled(self) -> bool:
        return self.cfg.filter_map_noise_m > 0.0

    def advance(self, dt: float, travelled_m: float) -> None:
        """The odometry moved ``travelled_m`` over ``dt`` seconds (accumulated until the next update)."""
        self.travelled_m += travelled_m
        self.elapsed_s += dt

    def _process_cov(self) -> np.ndarray:
        c = self.cfg
        q_p = c.filter_drift_m_per_sqrt_m**2 * self.travelled_m + c.filter_drift_m_per_sqrt_s**2 * self.elapsed_s
        q_y = (
            math.radians(c.filter_drift_deg_per_sqrt_m) ** 2 * self.travelled_m
            + math.radians(c.filter_drift_deg_per_sqrt_s) ** 2 * self.elapsed_s
        )
        return np.diag([q_p, q_p, q_p, q_y])

    def update(self, est: CorrectionEstimate, p_odom: np.ndarray, prior: PlanarCorrection) -> PlanarCorrection:
        """Fuse one trusted estimate with the vehicle at odometry position ``p_odom``; returns the filtered one."""
        p = np.asarray(p_odom, dtype=float)
        if self.correction is None:
            self.correction = prior
            self.cov = _psd(est.odom_cov)
            self.p_ref = p
        c = self.correction
        lever = p - self.p_ref
        dR = rot_z(c.yaw + math.pi / 2)  # d Rz / d yaw
        dR[2, 2] = 0.0
        F = np.eye(4)
        F[:3, 3] = dR @ lever
        P = F @ self.cov @ F.T + self._process_cov()
        d = c.position(p) - p
        z = est.correction.position(p) - p
        innov = np.append(z - d, wrap(est.correction.yaw - c.yaw))
        r_p, r_y = self.cfg.filter_map_noise_m, math.radians(self.cfg.filter_map_noise_deg)
        S = P + np.diag([r_p**2] * 3 + [r_y**2])
        K = np.linalg.solve(S, P).T  # P S^-1 (both symmetric)
        x = K @ innov
        self.last_nis = float(innov @ np.linalg.solve(S, innov))
        self.step_detected = self.detector is not None and self.detector.update(
            innov / np.sqrt(np.maximum(np.diag(S), 1e-18))
        )
        if self.step_detected:  # a persistent step: take the estimate whole
            self.correction = est.correction
            self.cov = np.diag([r_p**2] * 3 + [r_y**2])
            self.p_ref = p
            self.travelled_m = self.elapsed_s = 0.0
            self.updates += 1
            return self.correction
        yaw = wrap(c.yaw + float(x[3]))
        d_new = d + x[:3]
        self.correction = PlanarCorrection(p + d_new - rot_z(yaw) @ p, yaw)
        self.cov = _psd((np.eye(4) - K) @ P)
        self.p_ref = p
        self.travelled_m = self.elapsed_s = 0.0
        self.updates += 1
        return self.correction

    def reset_to(self, est: CorrectionEstimate, p_odom: np.ndarray) -> None:
        """After a declared reset the applied correction is the map's: so is the filter's, at the map's noise."""
        r_p, r_y = self.cfg.filter_map_noise_m, math.radians(self.cfg.filter_map_noise_deg)
        self.correction = est.correction
        self.cov = np.diag([r_p**2] * 3 + [r_y**2])
        self.p_ref = np.asarray(p_odom, dtype=float)
        self.travelled_m = self.elapsed_s = 0.0
        self.step_detected = False
        if self.detector is not None:
            self.detector.restart()


@dataclass(frozen=True)
class SentPose:
    """One corrected pose: world_T_body (position m, rotation matrix), ROS 6x6 covariance, and the state."""

    stamp_ns: int
    position: np.ndarray
    rotation: np.ndarray
    cov_ros: np.ndarray
    state: str
    reset: bool  # this pose is the first after a declared reset


class AppliedCorrection:
    """The applied correction and its bounded-rate motion toward the trusted estimate (module docstring)."""

    def __init__(self, cfg: CorrectionConfig) -> None:
        self.cfg = cfg
        self.gate = ConsistencyGate(cfg.gate_enter_confidence, cfg.gate_leave_confidence, cfg.gate_min_dwell_s)
        self.applied = PlanarCorrection()
        self.estimate: CorrectionEstimate | None = None  # the newest valid estimate
        self.trusted_estimate: CorrectionEstimate | None = None  # the newest one the gate accepted
        self.smoother = CorrectionFilter(cfg)
        self.filtered: PlanarCorrection | None = None  # the smoother's correction (None before the first trusted one)
        self.closing_step = False  # the smoother detected a persistent step: close it at the maximum rates
        self.ever_corrected = False
        self.reset_count = 0
        self.reset_stamp_ns = 0
        self._last_reset_ns: int | None = None
        self._big_gap_since_ns: int | None = None  # since when the gap has been beyond the reset thresholds
        self._last_step_ns: int | None = None
        self.gap_m = 0.0
        self.gap_yaw = 0.0
        self.counters: Counter = Counter()
        self._last_odom_position: np.ndarray | None = None
        self._last_odom_sigma: tuple[float, float] | None = None  # odometry position / heading 1-sigma (m, rad)

    # --- estimates ------------------------------------------------------------------------------

    def on_estimate(self, est: CorrectionEstimate) -> None:
        """A new mapper estimate: update the gate (only valid estimates can be trusted)."""
        if est.stamp_ns < (self.estimate.stamp_ns if self.estimate is not None else -1):
            self.counters["estimates_out_of_order"] += 1
            return
        if not est.valid:
            self.counters["estimates_invalid"] += 1
            self.gate.distrust(est.stamp_ns)
            self.estimate = None
            return
        self.estimate = est
        stat = est.consistency_statistic(self.cfg.gate_floor_m)
        before = self.gate.trusted
        if self.gate.update(est.stamp_ns, stat):
            self.trusted_estimate = est
            if self.smoother.enabled:
                p = est.odom_position if self._last_odom_position is None else self._last_odom_position
                self.filtered = self.smoother.update(est, p, self.applied)
                if self.smoother.step_detected:
                    self.closing_step = True
                    self.counters["steps_detected"] += 1
                    log.info("persistent step in the map's correction: closing it at the maximum rate")
        if before and not self.gate.trusted:
            log.warning(
                "map pose %.1f sigma from the odometry: holding the applied correction", math.sqrt(max(stat, 0.0))
            )
        elif not before and self.gate.trusted:
            log.info("map consistent with the odometry (%d landmarks): correcting", est.landmarks)

    @property
    def state(self) -> str:
        if self.gate.trusted:
            return CORRECTING
        return HOLDING if self.ever_corrected else ODOMETRY

    # --- per odometry sample --------------------------------------------------------------------

    def step(self, stamp_ns: int, p_odom: np.ndarray, R_odom: np.ndarray, cov_odom_ros: np.ndarray) -> SentPose:
        """The pose to send at odometry sample (world NED position, world_R_body, ROS 6x6 covariance)."""
        dt = 0.0 if self._last_step_ns is None else min(max((stamp_ns - self._last_step_ns) * 1e-9, 0.0), _MAX_STEP_S)
        travelled = (
            0.0
            if self._last_odom_position is None or dt == 0.0
            else float(np.linalg.norm(np.asarray(p_odom, dtype=float) - self._last_odom_position))
        )
        self._last_step_ns = stamp_ns
        self._last_odom_position = np.array(p_odom, dtype=float)
        C = np.asarray(cov_odom_ros, dtype=float).reshape(6, 6)
        sigma = (math.sqrt(max(float(np.trace(C[:3, :3])), 0.0)), math.sqrt(max(float(C[5, 5]), 0.0)))
        growth = (
            (0.0, 0.0)
            if self._last_odom_sigma is None or dt == 0.0
            else (max(sigma[0] - self._last_odom_sigma[0], 0.0), max(sigma[1] - self._last_odom_sigma[1], 0.0))
        )
        self._last_odom_sigma = sigma
        self.smoother.advance(dt, travelled)
        est = self.estimate
        if self.gate.trusted and est is not None and stamp_ns - est.stamp_ns > int(self.cfg.estimate_max_age_s * 1e9):
            self.gate.distrust(stamp_ns)
            self.counters["estimate_stale"] += 1
            log.warning("no map estimate for %.0f s: holding the applied correction", self.cfg.estimate_max_age_s)
        reset = False
        raw = self.trusted_estimate.correction if self.gate.trusted and self.trusted_estimate is not None else None
        use_filter = self.smoother.enabled and self.cfg.filter_as_target and self.filtered is not None
        target = self.filtered if raw is not None and use_filter else raw
        if raw is None:
            self._big_gap_since_ns = None
            self.closing_step = False
        p_app = self.applied.position(p_odom)
        if target is not None and raw is not None:
            self.ever_corrected = True
            p_tgt = target.position(p_odom)
            gap = p_tgt - p_app
            gap_yaw = wrap(target.yaw - self.applied.yaw)
            raw_gap = raw.position(p_odom) - p_app  # a reset is decided on the map's own estimate, not the filter's
            raw_gap_yaw = wrap(raw.yaw - self.applied.yaw)
            big = np.linalg.norm(raw_gap) > self.cfg.reset_gap_m or abs(raw_gap_yaw) > math.radians(
                self.cfg.reset_gap_deg
            )
            if not big:
                self._big_gap_since_ns = None
            elif self._big_gap_since_ns is None:
                self._big_gap_since_ns = stamp_ns
            confirmed = big and stamp_ns - self._big_gap_since_ns >= int(self.cfg.reset_confirm_s * 1e9)
            allowed = self._last_reset_ns is None or stamp_ns - self._last_reset_ns >= int(
                self.cfg.reset_min_interval_s * 1e9
            )
            if confirmed and allowed:
                self.applied = raw
                if self.smoother.enabled and self.trusted_estimate is not None:
                    self.smoother.reset_to(self.trusted_estimate, p_odom)
                    self.filtered = raw
                self.closing_step = False
                self.reset_count += 1
                self.reset_stamp_ns = stamp_ns
                self._last_reset_ns = stamp_ns
                reset = True
                log.warning(
                    "declared reset %d: applied correction off by %.2f m / %.1f deg, closed at once",
                    self.reset_count,
                    float(np.linalg.norm(raw_gap)),
                    math.degrees(raw_gap_yaw),
                )
                target = raw
            elif dt > 0.0:
                ref = self.trusted_estimate
                gap_n = float(np.linalg.norm(gap))
                max_step = (self.cfg.max_translation_rate_mps * dt, math.radians(self.cfg.max_yaw_rate_deg_s) * dt)
                if self.closing_step and (
                    gap_n <= max(self.cfg.convergence_deadband_m, max_step[0])
                    and abs(gap_yaw) <= max(math.radians(self.cfg.convergence_deadband_deg), max_step[1])
                ):
                    self.closing_step = False  # the step is closed (within the deadband or one step)
                limits = self.step_limits(
                    dt,
                    travelled,
                    *growth,
                    gap_m=gap_n,
                    gap_yaw=abs(gap_yaw),
                    map_sigma=(0.0, 0.0) if self.closing_step else self._target_sigma(ref),  # a real step is chased
                )
                self.applied = self._toward(p_odom, p_app, gap, gap_yaw, limits)
            p_app = self.applied.position(p_odom)
            self.gap_m = float(np.linalg.norm(target.position(p_odom) - p_app))
            self.gap_yaw = wrap(target.yaw - self.applied.yaw)
        R_sent = self.applied.rotation(R_odom)
        return SentPose(
            stamp_ns, p_app, R_sent, self._covariance(p_odom, R_odom, p_app, cov_odom_ros), self.state, reset
        )

    def _target_sigma(self, ref: CorrectionEstimate | None) -> tuple[float, float]:
        """1-sigma (position m, heading rad) of what the applied correction converges on: the smoother's when it
        runs, else the map's at its keyframe."""
        if self.smoother.enabled and self.cfg.filter_as_target and self.filtered is not None:
            P = self.smoother.cov
            return math.sqrt(max(float(np.trace(P[:3, :3])), 0.0)), math.sqrt(max(float(P[3, 3]), 0.0))
        return ref.position_sigma() if ref is not None else (0.0, 0.0)

    def step_limits(
        self,
        dt: float,
        travelled_m: float,
        sigma_growth_m: float = 0.0,
        yaw_sigma_growth: float = 0.0,
        *,
        gap_m: float = 0.0,
        gap_yaw: float = 0.0,
        map_sigma: tuple[float, float] = (0.0, 0.0),
    ) -> tuple[float, float]:
        """Largest position (m) and heading (rad) change of the applied correction over one step of ``dt`` seconds in
        which the odometry moved ``travelled_m`` and its position 1-sigma grew by ``sigma_growth_m`` (heading by
        ``yaw_sigma_growth`` rad).

        The slow budget: the hold rate, plus the per-metre share, plus ``odometry_growth_factor`` times the odometry's
        own uncertainty growth. The convergence term: ``(gap - deadband) * dt / convergence_time_s`` for a gap of
        ``gap_m`` / ``gap_yaw`` (rad) to an estimate of 1-sigma ``map_sigma`` (m, rad), the deadband the larger of
        ``convergence_deadband_m`` (``_deg``) and ``convergence_deadband_sigma * map_sigma``. The larger of the two, capped by the maximum rate."""
        c = self.cfg
        k = c.odometry_growth_factor
        pos = c.hold_translation_rate_mps * dt + c.translation_per_metre * travelled_m + k * sigma_growth_m
        yaw = (
            math.radians(c.hold_yaw_rate_deg_s) * dt
            + math.radians(c.yaw_per_metre_deg) * travelled_m
            + k * yaw_sigma_growth
        )
        n_sigma = c.convergence_deadband_sigma
        band_m = max(c.convergence_deadband_m, n_sigma * map_sigma[0])
        band_yaw = max(math.radians(c.convergence_deadband_deg), n_sigma * map_sigma[1])
        excess_m, excess_yaw = max(gap_m - band_m, 0.0), max(gap_yaw - band_yaw, 0.0)
        if c.convergence_time_s > 0.0:
            pos = max(pos, excess_m * dt / c.convergence_time_s)
            yaw = max(yaw, excess_yaw * dt / c.convergence_time_s)
        if c.convergence_distance_m > 0.0:
            pos = max(pos, excess_m * travelled_m / c.convergence_distance_m)
            yaw = max(yaw, excess_yaw * travelled_m / c.convergence_distance_m)
        return min(c.max_translation_rate_mps * dt, pos), min(math.radians(c.max_yaw_rate_deg_s) * dt, yaw)

    def _toward(
        self, p_odom: np.ndarray, p_app: np.ndarray, gap: np.ndarray, gap_yaw: float, limits: tuple[float, float]
    ) -> PlanarCorrection:
        """The applied correction moved toward the target by at most ``limits`` (:meth:`step_limits`) at the
        vehicle's position, the translation re-solved so the position step is exactly the clipped one."""
        lim_p, lim_yaw = limits
        n = float(np.linalg.norm(gap))
        step = gap if n <= lim_p else gap * (lim_p / n)
        dyaw = float(np.clip(gap_yaw, -lim_yaw, lim_yaw))
        yaw = wrap(self.applied.yaw + dyaw)
        return PlanarCorrection(p_app + step - rot_z(yaw) @ np.asarray(p_odom, dtype=float), yaw)

    def _covariance(
        self, p_odom: np.ndarray, R_odom: np.ndarray, p_sent: np.ndarray, cov_odom_ros: np.ndarray
    ) -> np.ndarray:
        """ROS 6x6 covariance of the sent pose (module docstring)."""
        C = _sym(np.asarray(cov_odom_ros, dtype=float).reshape(6, 6))
        Rz = rot_z(self.applied.yaw)
        P_o = Rz @ C[:3, :3] @ Rz.T
        yaw_var_o = C[5, 5]
        d_o = p_sent - np.asarray(p_odom, dtype=float)
        pos = P_o + np.outer(d_o, d_o)
        yaw_var = yaw_var_o + self.applied.yaw**2
        ref = self.trusted_estimate if self.trusted_estimate is not None else None
        if ref is not None:
            growth_pos = _psd(C[:3, :3] - ref.odom_cov[:3, :3])
            growth_yaw = max(yaw_var_o - ref.odom_cov[3, 3], 0.0)
            d_m = p_sent - ref.correction.position(p_odom)
            pos_m = ref.map_cov[:3, :3] + Rz @ growth_pos @ Rz.T + np.outer(d_m, d_m)
            if np.trace(pos_m) < np.trace(pos):
                pos = pos_m
                yaw_var = ref.map_cov[3, 3] + growth_yaw + wrap(self.applied.yaw - ref.correction.yaw) ** 2
        out = C.copy()
        out[:3, :3] = pos
        out[:3, 3:] = 0.0
        out[3:, :3] = 0.0
        out[5, 5] = yaw_var
        out[3:5, 5] = out[5, 3:5] = 0.0
        return _sym(out)

    # --- state for a checkpoint (a restarted worker resumes without a jump) ---------------------

    def state_dict(self) -> dict:
        """What a restarted worker needs to continue without a jump: the applied correction and the reset count."""
        return {
            "t": [float(v) for v in self.applied.t],
            "yaw": float(self.applied.yaw),
            "reset_count": int(self.reset_count),
            "ever_corrected": bool(self.ever_corrected),
        }

    def load_state(self, state: dict) -> None:
        """Resume from :meth:`state_dict` (held until the map is trusted again)."""
        self.applied = PlanarCorrection(np.asarray(state["t"], dtype=float).reshape(3), wrap(float(state["yaw"])))
        self.reset_count = int(state.get("reset_count", 0))
        self.ever_corrected = bool(state.get("ever_corrected", not self.applied.is_identity()))


class CorrectionComponent:
    """The ``correction`` runtime component (module docstring)."""

    name = "correction"
    inputs = ("nav/odometry", "nav/map_correction")

    def __init__(self, config: OasisConfig) -> None:
        self.config = config
        self.filter = AppliedCorrection(config.correction)
        self.counters: Counter = Counter()
        self.tick_hz = 1.0
        self._last_status_ns: int | None = None
        self._last_stamp_ns: int | None = None
        self._published_state: tuple | None = None
        self._store = CheckpointStore.for_component(config, self.name)  # survives a restart: onboard/state.py
        self.resume_note = self._resume()

    def checkpoint_state(self) -> dict:
        """:meth:`AppliedCorrection.state_dict` plus the reset rate limit's clock (no second reset right after a
        restart) and the gate's counts."""
        f = self.filter
        return {
            **f.state_dict(),
            "reset_stamp_ns": int(f.reset_stamp_ns),
            "last_reset_ns": -1 if f._last_reset_ns is None else int(f._last_reset_ns),
            "gate_enter_count": int(f.gate.enter_count),
            "gate_leave_count": int(f.gate.leave_count),
        }

    def _resume(self) -> str:
        """Continue this dive's applied correction and declared resets (onboard/state.py) when a young enough
        checkpoint exists: the sent position then does not fall back onto the odometry after a restart."""
        found = self._store.load_for_resume()
        if found.state is not None:
            st, f = found.state, self.filter
            f.load_state(st)
            f.reset_stamp_ns = int(st.get("reset_stamp_ns", 0))
            last = int(st.get("last_reset_ns", -1))
            f._last_reset_ns = None if last < 0 else last
            f.gate.enter_count = int(st.get("gate_enter_count", 0))
            f.gate.leave_count = int(st.get("gate_leave_count", 0))
            log.warning(
                "correction %s: applied (%.2f, %.2f) m %.1f deg, %d declared resets",
                found.reason,
                *self.filter.applied.t[:2],
                math.degrees(self.filter.applied.yaw),
                self.filter.reset_count,
            )
            return found.reason
        if self._store.enabled:
            log.info("correction: %s", found.reason)
        return found.reason

    def handle(self, stream: str, msg: Any) -> list[Output]:
        if stream == "nav/map_correction":
            try:
                est = CorrectionEstimate.from_msg(msg)
            except (ValueError, AttributeError, TypeError) as exc:
                self.counters["map_correction_bad"] += 1
                log.debug("map correction skipped: %s", exc)
                return []
            self.filter.on_estimate(est)
            return self._status_if_changed()
        if stream == "nav/odometry":
            return self._on_odometry(msg)
        return []

    def _on_odometry(self, msg: Any) -> list[Output]:
        try:
            stamp = msgs.stamp_ns(msg)
            p, q = msg.pose.pose.position, msg.pose.pose.orientation
            pos = np.array([p.x, p.y, p.z], dtype=float)
            quat = np.array([q.w, q.x, q.y, q.z], dtype=float)
            cov = np.asarray(msg.pose.covariance, dtype=float).reshape(6, 6)
        except (AttributeError, TypeError, ValueError) as exc:
            self.counters["odometry_bad"] += 1
            log.debug("odometry skipped: %s", exc)
            return []
        if (
            not (np.isfinite(pos).all() and np.isfinite(quat).all() and np.isfinite(cov).all())
            or not 0.5 < np.linalg.norm(quat) < 1.5
        ):
            self.counters["odometry_bad"] += 1
            return []
        if self._last_stamp_ns is not None and stamp <= self._last_stamp_ns:
            self.counters["odometry_out_of_order"] += 1
            return []
        self._last_stamp_ns = stamp
        R = rot_from_quat(quat / np.linalg.norm(quat))
        sent = self.filter.step(stamp, pos, R, cov)
        out: list[Output] = [("nav/corrected", self._odometry_msg(msg, sent))]
        if sent.reset:
            self.counters["resets"] += 1
        return out + self._status_if_changed()

    @staticmethod
    def _odometry_msg(src: Any, sent: SentPose) -> Any:
        q = quat_from_rot(sent.rotation)
        return msgs.Odometry(
            header=msgs.header(sent.stamp_ns, "world"),
            child_frame_id="body",
            pose=msgs.PoseWithCovariance(
                pose=msgs.Pose(position=msgs.point(sent.position), orientation=msgs.quaternion(q)),
                covariance=msgs.f64(sent.cov_ros, 36),
            ),
            twist=src.twist,
        )  # body FRD: unchanged by a world-frame correction

    def tick(self, now_ns: int) -> list[Output]:
        if self._store.due():
            self._store.save(self.checkpoint_state(), now_ns)
        if self._last_status_ns is None or now_ns - self._last_status_ns >= _STATUS_PERIOD_NS:
            return [("nav/correction_status", self.status_msg(max(now_ns, self._last_stamp_ns or 0)))]
        return []

    def _status_if_changed(self) -> list[Output]:
        f = self.filter
        key = (f.state, f.reset_count, f.gate.enter_count, f.gate.leave_count)
        if key == self._published_state:
            return []
        return [("nav/correction_status", self.status_msg(self._last_stamp_ns or 0))]

    def status_msg(self, stamp_ns: int) -> Any:
        f = self.filter
        self._last_status_ns = stamp_ns
        self._published_state = (f.state, f.reset_count, f.gate.enter_count, f.gate.leave_count)
        stat = f.gate.last_statistic
        return msgs.NavCorrectionStatus(
            header=msgs.header(stamp_ns),
            state=f.state,
            reset_count=int(f.reset_count),
            reset_stamp=msgs.time_from_ns(f.reset_stamp_ns),
            gate_enter_count=int(f.gate.enter_count),
            gate_leave_count=int(f.gate.leave_count),
            gate_statistic=float(stat) if math.isfinite(stat) else -1.0,
            gap_m=float(f.gap_m),
            gap_yaw=float(f.gap_yaw),
            applied_translation=msgs.vector3(f.applied.t),
            applied_yaw=float(f.applied.yaw),
        )

    def health_status(self) -> tuple[int, str]:
        f = self.filter
        text = (
            f"{f.state}, applied ({f.applied.t[0]:+.2f}, {f.applied.t[1]:+.2f}, {f.applied.t[2]:+.2f}) m "
            f"{math.degrees(f.applied.yaw):+.1f} deg, gap {f.gap_m:.2f} m, {f.reset_count} resets, "
            f"gate in/out {f.gate.enter_count}/{f.gate.leave_count}"
        )
        if self._last_stamp_ns is None:
            return HEALTH_STARTING, "waiting for odometry"
        if f.state == HOLDING:
            return HEALTH_DEGRADED, "map not trusted, holding the applied correction; " + text
        return HEALTH_OK, text
