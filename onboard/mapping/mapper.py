"""The iSAM2 landmark mapper: keyframes from EKF odometry, object landmarks, the corrected pose.

Component ``mapper``: inputs ``nav/odometry`` (nav_msgs/Odometry, world_T_body, ROS covariance)
and ``perception/measurements`` (ObjectMeasurements: points in body FRD with 3x3 covariance);
outputs ``nav/map_estimate`` (at ``mapper.corrected_rate_hz`` from :meth:`Mapper.tick`: what the map says the
pose is), ``nav/map_correction`` (after every keyframe update: the map->odom correction it implies, marked valid
once the map holds ``mapper.min_landmarks_for_correction`` landmarks, as a map of one or two points does not fix a
pose) and ``map/landmarks`` (on change, at most every ``mapper.map_min_interval_s``). The map estimate is the
newest keyframe's estimate composed with the odometry since (the odometry itself until the map is valid).
What reaches the autopilot is decided elsewhere, off this thread: :mod:`onboard.mapping.correction` moves the applied
correction toward this one at a bounded rate, gated for consistency with hysteresis (ROS REP-105's map->odom).

Graph (gtsam, keys ``X(k)`` keyframe poses world_T_body, ``L(j)`` landmark points world NED):

- ``PriorFactorPose3`` on the first keyframe with the EKF's covariance there;
- ``BetweenFactorPose3`` between consecutive keyframes: the EKF's relative motion with its
  relative covariance from :mod:`onboard.mapping.relative` (an accumulator fed every odometry
  message; end points only where a keyframe is placed in the past), given the configured
  floors (:func:`onboard.mapping.odometry.with_floor`) so an EKF without covariance cannot make
  the graph singular;
- a depth prior per keyframe: ``PoseTranslationPrior3D`` with zero precision on north/east (so
  only world z is constrained, whatever the attitude) and ``depth_prior_sigma_m`` on down;
- a roll/pitch prior per keyframe: ``AttitudeFactorPose3`` (the gravity direction in the body
  frame, 2-dof, heading free) with ``roll_pitch_prior_sigma_deg``;
- ``BearingRangeFactor3D`` per landmark observation (native C++; the body-frame point becomes a
  ``Unit3`` bearing and a range; its 3x3 covariance is mapped to the factor's (tangent-2,
  range) space with ``J = [B^T / r; u^T]``, B the Unit3 tangent basis), optionally wrapped in a
  Huber or Cauchy kernel.

Keyframes: on the first odometry sample, then every ``keyframe_interval_s`` or
``keyframe_distance_m`` of travel; an object frame starts its own keyframe at its stamp when the
last keyframe is at least ``keyframe_min_interval_s`` older, otherwise (it arrived late, or
right after a keyframe) it is attached to the nearest keyframe in time by composing the EKF
motion between the two stamps (points and covariances transformed, the relative odometry
covariance added). Object frames newer than the newest odometry wait for it.

Association (:mod:`onboard.mapping.association`) needs the joint marginal of the frame's pose and
the candidate landmarks: one ``ISAM2.jointMarginalCovariance`` per frame. For a frame starting a
new keyframe the pose is not in the graph yet; the joint marginal of the previous keyframe is
propagated through the odometry increment instead (``Ad(D^-1)`` on the pose block and cross
terms, plus the increment covariance), so each keyframe costs a single ``ISAM2.update``. The
marginal of the newest keyframe (for the corrected covariance) is taken once per update.

One ``ISAM2.update`` per keyframe: landmark factors of an object frame attached to an existing
keyframe are staged and enter the graph with the next keyframe's update (at most
``keyframe_interval_s`` later), so an object frame never costs a second update.

Corrected pose: ``world_T_corrected = T_correction * world_T_odom`` with
``T_correction = X(k)_est * odom(k)^-1`` of the newest keyframe, so the published pose keeps the
EKF's rate and smoothness between keyframes; its covariance is the keyframe marginal propagated
by the EKF relative motion since the keyframe.

Fixed-lag smoothing (:mod:`onboard.mapping.summary`): after an update, once ``mapper.smoother_batch_keyframes``
keyframes lie more than ``mapper.smoother_window_s`` behind the newest, their poses are eliminated into one linear
summary factor on the oldest live pose and the landmarks, and iSAM2 is rebuilt on the live window (one batch solve per
batch). Landmarks are never marginalised, so loop closures on old landmarks still correct the live trajectory; the
marginalised keyframes keep the estimate they left with (:meth:`Mapper.keyframe_trajectory`). Object frames whose
nearest keyframe was marginalised are dropped (``frames_behind_window``).

``association.method = odometry`` runs no graph: the corrected pose is the EKF's, and the map is
built from odometry (nearest neighbour, world-point fusion), see :mod:`onboard.mapping.association`.
"""

from __future__ import annotations

import bisect
import dataclasses
import logging
import math
import time
from collections import Counter, deque
from dataclasses import dataclass
from typing import Any

import gtsam
import numpy as np
from gtsam.symbol_shorthand import L, X
from scipy.stats import chi2

from onboard.bus import types as msgs
from onboard.config import OasisConfig
from onboard.mapping.association import Associator, Candidate, FramePose, Measurement, world_point
from onboard.mapping.checkpoint import mapper_state, restore_mapper
from onboard.mapping.prior_map import load_map, prior_map_path
from onboard.mapping.summary import Summary, marginalise
from onboard.mapping.landmarks import Landmark, LandmarkTable, PendingObservation, parse_embedding
from onboard.mapping.odometry import (
    OdometryBuffer,
    OdometrySample,
    compose_covariance,
    odometry_msg,
    ros_cov_from_gtsam,
    sample_from_msg,
    with_floor,
)
from onboard.mapping import relative as navrel
from onboard.runtime import HEALTH_DEGRADED, HEALTH_OK, HEALTH_STARTING, Output
from onboard.state import CheckpointStore

log = logging.getLogger("oasis.mapper")

_DOWN = np.array([0.0, 0.0, 1.0])
_MIN_POINT_VAR = 1e-6  # m^2, floor on measurement covariance eigenvalues
_MIN_RANGE_M = 0.05
_MAX_PENDING_FRAMES = 32
_FIRST_POSE_FLOOR = np.array([1e-3] * 3 + [1e-3] * 3)  # rad, m


@dataclass
class Keyframe:
    index: int
    stamp_ns: int
    odom: OdometrySample  # the EKF at the keyframe stamp (world_T_body, absolute covariance)
    estimate: gtsam.Pose3 | None = None  # world_T_body when it left the live window (marginalised), else None


def bearing_range_noise(point_body: np.ndarray, cov_body: np.ndarray) -> np.ndarray:
    """3x3 covariance of (Unit3 tangent error, range) for a body-frame point with covariance ``cov_body``.

    ``BearingRangeFactor3D``'s error is (the 2-D tangent of the bearing in the measured Unit3's
    basis B, range). To first order d(tangent)/dp = B^T / r and d(range)/dp = u^T.
    """
    r = float(np.linalg.norm(point_body))
    u = gtsam.Unit3(point_body)
    B = u.basis()
    J = np.vstack([B.T / r, (point_body / r)[None, :]])
    S = J @ cov_body @ J.T
    return 0.5 * (S + S.T)


def parse_measurements(msg, extent_sigma_m: float = 0.0) -> tuple[list[Measurement], int]:
    """Usable measurements of an ObjectMeasurements message, and the count of malformed ones.

    ``extent_sigma_m`` is added isotropically to each covariance (``mapper.object_extent_sigma_m``).
    """
    out, bad = [], 0
    extent = np.eye(3) * extent_sigma_m**2
    for m in msg.measurements:
        p = np.array([m.point_body.x, m.point_body.y, m.point_body.z], dtype=float)
        c = np.asarray(m.covariance_body, dtype=float)
        if c.size != 9 or not np.isfinite(p).all() or not np.isfinite(c).all() or np.linalg.norm(p) < _MIN_RANGE_M:
            bad += 1
            continue
        c = c.reshape(3, 3)
        c = 0.5 * (c + c.T)
        w, V = np.linalg.eigh(c)
        if w[-1] <= 0:
            bad += 1
            continue
        c = (V * np.maximum(w, _MIN_POINT_VAR)) @ V.T + extent
        emb = parse_embedding(m.embedding_kind, m.embedding_rows, m.embedding)
        out.append(Measurement(p, c, emb, m.embedding_kind, int(m.class_id), int(m.truth_id)))
    return out, bad


class Mapper:
    """iSAM2 semantic landmark mapper (a runtime Component)."""

    name = "mapper"
    inputs = ("nav/odometry", "perception/measurements")

    def __init__(self, config: OasisConfig) -> None:
        self.config = config
        self.mcfg, self.acfg = config.mapper, config.association
        self.method = self.acfg.method
        self.uses_graph = self.method != "odometry"
        self.associator = Associator(self.acfg)
        # the copy-merge's appearance-free test (see _merge_target): the same gate without the cosine or class test
        self._place_associator = Associator(dataclasses.replace(self.acfg, method="uncertainty"))
        self.table = LandmarkTable(self.acfg.group_cosine_min)
        self.odom = OdometryBuffer(self.mcfg.odometry_buffer_s)
        self.acc = navrel.RelativeMotionAccumulator.from_config(config)  # motion since the newest keyframe
        self._gyro_noise = config.ekf.gyro_noise_rps
        self.keyframes: list[Keyframe] = []
        self._kf_stamps: list[int] = []
        self._pending: deque[tuple[int, list[Measurement]]] = deque()
        self.counters: Counter = Counter()
        # evaluation only (the association never reads it): (truth id, outcome) of every measurement the association
        # saw, outcome one of matched / new / ambiguous / uncertain / dropped (onboard/harness/eval/audit.py)
        self.truth_outcomes: Counter = Counter()
        self.update_times_s: deque[float] = deque(maxlen=2000)
        self._floor_rot = math.radians(self.mcfg.odometry_floor_sigma_deg)
        self._depth_noise = gtsam.noiseModel.Diagonal.Precisions(
            np.array([0.0, 0.0, self.mcfg.depth_prior_sigma_m**-2])
        )
        self._attitude_noise = gtsam.noiseModel.Isotropic.Sigma(2, math.radians(self.mcfg.roll_pitch_prior_sigma_deg))
        self._nref = gtsam.Unit3(_DOWN)
        ap = self.mcfg.absolute_prior
        self._absolute = ap == "on" or (ap == "auto" and config.ekf.mode == "absolute")
        self._last_absolute_ns = -(2**62)
        self.isam: gtsam.ISAM2 | None = None
        if self.uses_graph:
            p = gtsam.ISAM2Params()
            p.setRelinearizeThreshold(self.mcfg.relinearize_threshold)
            p.relinearizeSkip = self.mcfg.relinearize_skip
            p.enablePartialRelinearizationCheck = self.mcfg.partial_relinearization_check
            self.isam = gtsam.ISAM2(p)
        # staged for the next ISAM2.update: keyframe motion (between + priors) and landmark parts apart, so that a
        # failing update can be retried without the landmark factors
        self._graph = gtsam.NonlinearFactorGraph()
        self._values = gtsam.Values()
        self._lm_graph = gtsam.NonlinearFactorGraph()
        self._lm_values = gtsam.Values()
        self._lm_promoted: list[int] = []
        self._staged = False
        self._extra_iterations = 0
        self._new_kf_delta: tuple[gtsam.Pose3, np.ndarray] | None = None  # increment to the newest keyframe
        self.correction = gtsam.Pose3()  # world_T_corrected * odom^-1 at the newest keyframe
        self._last_estimate: gtsam.Pose3 | None = None
        self._last_marginal = np.zeros((6, 6))  # marginal of the newest keyframe (gtsam tangent)
        self._map_dirty = False
        self._last_map_ns: int | None = None
        self._last_corrected_ns: int | None = None
        self._last_corrected_stamp: int | None = None
        self._cov_stale: set[int] = set()
        self._cov_cursor = 0
        self._last_tick_ns = 0
        self.tick_hz = self.mcfg.corrected_rate_hz
        self._correcting = False  # see :attr:`correcting`
        self._live_from = 0  # keyframes before this index are marginalised (onboard/mapping/summary.py)
        self._summary: Summary | None = None  # their linear marginal, one factor in the graph
        self._store = CheckpointStore.for_component(config, self.name)  # onboard/mapping/checkpoint.py
        self._first_pose_floor = _FIRST_POSE_FLOOR
        self.resume_note = self._resume()
        self.prior_map_note = "" if self.keyframes else self._seed_prior_map()
        self._correction_dirty = False  # a keyframe update since the last nav/map_correction
        conf = self.mcfg.landmark_factor_reject_confidence
        self._reject_d2 = float(chi2.ppf(conf, 3)) if conf < 1.0 else math.inf
        self._lm_watch: list[
            tuple[int, np.ndarray, int, int]
        ] = []  # staged (index in _lm_graph, S^-1, keyframe, landmark)
        self._lm_factor_count: Counter = Counter()  # landmark factors in the graph, per landmark
        self._remove_indices: list[int] = []  # rejected factors, removed with the next update

    # --- persistence (onboard/mapping/checkpoint.py) --------------------------------------------

    def save_checkpoint(self, now_ns: int, *, background: bool = False) -> bool:
        """Write the map and trajectory now (atomic; from :meth:`tick` every ``run.checkpoint_interval_s``)."""
        state = mapper_state(self)
        return state is not None and self._store.save(state, now_ns, background=background)

    def _resume(self) -> str:
        found = self._store.load_for_resume()
        if found.state is not None and restore_mapper(self, found.state):
            log.warning(
                "mapper %s: %d keyframes, %d landmarks", found.reason, len(self.keyframes), len(self.table.promoted())
            )
            return found.reason
        if self._store.enabled:
            log.info("mapper: %s", found.reason)
        return found.reason

    def _seed_prior_map(self) -> str:
        """A fresh dive with a prior map (onboard/mapping/prior_map.py): its landmarks as promoted landmarks, each
        held by a point prior (staged for the first update), and a wide prior on the first keyframe."""
        path = prior_map_path(self.config)
        if path is None:
            return ""
        try:
            records = load_map(path)
        except ValueError as exc:
            log.error("mapper: prior map not used: %s", exc)
            self.counters["prior_map_errors"] += 1
            return f"prior map not used: {exc}"
        for r in records:
            lm = self.table.create(0, np.asarray(r["position"], dtype=float), np.asarray(r["cov"], dtype=float))
            lm.tentative = False
            lm.count = int(r.get("count", 1))
            emb = r.get("embedding")
            if emb is not None:
                lm._emb_sum = np.asarray(emb, dtype=float) * max(1, lm.count)
                lm.embedding_kind = str(r.get("embedding_kind", ""))
            lm.class_counts = Counter({int(k): int(v) for k, v in r.get("class_counts", [])})
            if self.uses_graph:
                self._lm_values.insert(L(lm.id), gtsam.Point3(*lm.position))
                self._lm_graph.add(
                    gtsam.PriorFactorPoint3(
                        L(lm.id), gtsam.Point3(*lm.position), gtsam.noiseModel.Gaussian.Covariance(lm.cov)
                    )
                )
                self._staged = True
        xy, yaw = self.mcfg.prior_map_start_sigma_m, math.radians(self.mcfg.prior_map_start_yaw_sigma_deg)
        self._first_pose_floor = np.array([1e-3, 1e-3, yaw, xy, xy, 1e-3])
        self.counters["prior_map_landmarks"] = len(records)
        log.info("mapper: dive starts from the prior map %s (%d landmarks)", path, len(records))
        return f"prior map {path.name}: {len(records)} landmarks"

    # --- component interface ------------------------------------------------------------------

    def handle(self, stream: str, msg) -> list[Output]:
        if stream == "nav/odometry":
            self._on_odometry(msg)
        elif stream == "perception/measurements":
            self._on_measurements(msg)
        if self._correction_dirty and self.keyframes:
            self._correction_dirty = False
            return [("nav/map_correction", self.correction_msg())]
        return []

    def tick(self, now_ns: int) -> list[Output]:
        """nav/map_estimate at ``corrected_rate_hz`` and map/landmarks when it changed."""
        self._last_tick_ns = max(self._last_tick_ns, now_ns)
        if self._store.due():
            self.save_checkpoint(now_ns, background=True)  # the npz encoding and fsync off the mapper's loop
        out: list[Output] = []
        period = int(1e9 / self.mcfg.corrected_rate_hz)
        latest = self.odom.latest
        if (
            latest is not None
            and latest.stamp_ns != self._last_corrected_stamp
            and (self._last_corrected_ns is None or now_ns - self._last_corrected_ns >= period - period // 10)
        ):
            out.append(("nav/map_estimate", self.corrected_msg(latest)))
            self._last_corrected_ns, self._last_corrected_stamp = now_ns, latest.stamp_ns
        if self._map_dirty and (
            self._last_map_ns is None or now_ns - self._last_map_ns >= int(self.mcfg.map_min_interval_s * 1e9)
        ):
            out.append(("map/landmarks", self.map_msg()))
            self._map_dirty = False
            self._last_map_ns = now_ns
        return out

    def health_status(self) -> tuple[int, str]:
        n_lm = len(self.table.promoted())
        text = (
            f"{len(self.keyframes)} keyframes, {n_lm} landmarks ({len(self.table) - n_lm} tentative), "
            f"method {self.method}"
        )
        if self.uses_graph:
            text += (
                ", correcting"
                if self.correcting
                else f", odometry until {self.mcfg.min_landmarks_for_correction} landmarks"
            )
        if self.update_times_s:
            text += f", update p50 {1e3 * float(np.median(self.update_times_s)):.1f} ms"
        if self.resume_note.startswith("resumed"):
            text += f", {self.resume_note}"
        if self.prior_map_note:
            text += f", {self.prior_map_note}"
        if not self.keyframes:
            return HEALTH_STARTING, "waiting for odometry"
        latest = self.odom.latest
        if latest is not None and self._last_tick_ns and self._last_tick_ns - latest.stamp_ns > 2_000_000_000:
            return HEALTH_DEGRADED, "no odometry for 2 s; " + text
        return HEALTH_OK, text

    # --- odometry and keyframes ---------------------------------------------------------------

    def _on_odometry(self, msg) -> None:
        try:
            s = sample_from_msg(msg)
        except (ValueError, AttributeError) as exc:
            self.counters["odometry_bad"] += 1
            log.debug("odometry skipped: %s", exc)
            return
        if not self.odom.push(s):
            self.counters["odometry_out_of_order"] += 1
            return
        while self._pending and self._pending[0][0] <= s.stamp_ns:
            stamp, meas = self._pending.popleft()
            self._process_frame(stamp, meas)
        if not self.keyframes:
            self._timed(lambda: self._keyframe_update(s, None))
            return
        self.acc.add(s.to_nav())
        last = self.keyframes[-1]
        due = s.stamp_ns - last.stamp_ns >= int(self.mcfg.keyframe_interval_s * 1e9)
        moved = np.linalg.norm(last.odom.pose.between(s.pose).translation()) >= self.mcfg.keyframe_distance_m
        if due or moved:
            taken = self.acc.take()
            rel = self._between(taken) if taken is not None else self._relative(last.odom, s)
            self._timed(lambda: self._keyframe_update(s, rel))

    def _timed(self, fn) -> None:
        t0 = time.perf_counter()
        fn()
        self.update_times_s.append(time.perf_counter() - t0)

    def _keyframe_update(self, s: OdometrySample, rel: tuple[gtsam.Pose3, np.ndarray] | None) -> None:
        self._add_keyframe(s, rel)
        self._commit()

    def _between(self, rel) -> tuple[gtsam.Pose3, np.ndarray]:
        """(a_T_b, covariance) of an :class:`onboard.mapping.relative.RelativeMotion`, with the configured floors."""
        delta = gtsam.Pose3(gtsam.Rot3(rel.rotation), np.asarray(rel.translation, dtype=float))
        dist = float(np.linalg.norm(rel.translation))
        ft = max(self.mcfg.odometry_floor_sigma_m, self.mcfg.odometry_floor_fraction * dist)
        return delta, with_floor(rel.covariance, np.array([self._floor_rot] * 3 + [ft] * 3))

    def _relative(self, a: OdometrySample, b: OdometrySample) -> tuple[gtsam.Pose3, np.ndarray]:
        """a_T_b and its covariance from the two end samples (either time order)."""
        if b.stamp_ns >= a.stamp_ns:
            return self._between(
                navrel.relative_motion(a.to_nav(), b.to_nav(), gyro_noise_density_rps=self._gyro_noise)
            )
        back, qb = self._between(
            navrel.relative_motion(b.to_nav(), a.to_nav(), gyro_noise_density_rps=self._gyro_noise)
        )
        A = back.AdjointMap()
        return back.inverse(), A @ qb @ A.T

    def _keyframe_increment(self, s: OdometrySample) -> tuple[gtsam.Pose3, np.ndarray]:
        """Increment from the newest keyframe to a new one at ``s`` (an object frame's stamp); re-anchors the accumulator."""
        last = self.acc.last
        if last is not None and last.stamp_ns <= s.stamp_ns:
            self.acc.add(s.to_nav())
            return self._between(self.acc.take())
        rel = self._relative(self.keyframes[-1].odom, s)
        self.acc.start(s.to_nav())  # replay the odometry already past the new keyframe
        for later in self.odom.after(s.stamp_ns):
            self.acc.add(later.to_nav())
        return rel

    def _add_keyframe(
        self, s: OdometrySample, rel: tuple[gtsam.Pose3, np.ndarray] | None
    ) -> tuple[Keyframe, FramePose]:
        """Stage a keyframe at sample ``s`` (``rel`` = increment from the previous keyframe); returns it
        with its predicted pose and covariance."""
        k = len(self.keyframes)
        kf = Keyframe(k, s.stamp_ns, s)
        if k == 0:
            self.acc.start(s.to_nav())
            for later in self.odom.after(s.stamp_ns):
                self.acc.add(later.to_nav())
            guess = s.pose
            cov = with_floor(s.cov, self._first_pose_floor) if s.cov_known else np.diag(self._first_pose_floor**2)
            if self.uses_graph:
                self._graph.add(gtsam.PriorFactorPose3(X(0), s.pose, gtsam.noiseModel.Gaussian.Covariance(cov)))
        else:
            prev = self.keyframes[-1]
            delta, q = rel
            base = self._last_estimate if self._last_estimate is not None else prev.odom.pose
            guess = base.compose(delta)
            cov = compose_covariance(delta, self._last_marginal, q) if self.uses_graph else s.cov
            if self.uses_graph:
                self._graph.add(
                    gtsam.BetweenFactorPose3(X(k - 1), X(k), delta, gtsam.noiseModel.Gaussian.Covariance(q))
                )
            self._new_kf_delta = (delta, q)
        if self.uses_graph:
            self._values.insert(X(k), guess)
            t = s.pose.translation()
            self._graph.add(gtsam.PoseTranslationPrior3D(X(k), gtsam.Point3(t[0], t[1], t[2]), self._depth_noise))
            if (
                k > 0
                and self._absolute
                and s.cov_known
                and (s.stamp_ns - self._last_absolute_ns >= int(self.mcfg.keyframe_interval_s * 1e9))
            ):
                # absolute odometry (ekf.mode = absolute: fixes and compass, the paper's Run 5): the EKF pose is a
                # measurement of where the keyframe is, not only of how far it moved; at most one per
                # keyframe_interval_s, about one position fix each, so consecutive priors are nearly independent
                self._graph.add(
                    gtsam.PriorFactorPose3(
                        X(k), s.pose, gtsam.noiseModel.Gaussian.Covariance(with_floor(s.cov, _FIRST_POSE_FLOOR))
                    )
                )
                self._last_absolute_ns = s.stamp_ns
                self.counters["absolute_priors"] += 1
            b_down = gtsam.Unit3(s.pose.rotation().matrix().T @ _DOWN)
            self._graph.add(gtsam.AttitudeFactorPose3(X(k), self._nref, self._attitude_noise, b_down))
            self._staged = True
        else:
            guess = s.pose
        self.keyframes.append(kf)
        self._kf_stamps.append(kf.stamp_ns)
        return kf, FramePose(guess.rotation().matrix(), np.asarray(guess.translation()), cov)

    def _commit(self) -> None:
        """One iSAM2 update with everything staged; refresh the correction and the newest marginal.

        Tentative landmarks not re-observed within ``tentative_max_age_s`` of the newest keyframe are dropped here.
        """
        k = len(self.keyframes) - 1
        if self.table.expire(
            max(self._kf_stamps[-1], self.odom.latest.stamp_ns if self.odom.latest else 0),
            int(self.acfg.tentative_max_age_s * 1e9),
        ):
            self._map_dirty = True
        if not self.uses_graph:
            self._last_estimate = self.keyframes[-1].odom.pose
            self.correction = gtsam.Pose3()
            self._last_marginal = self.keyframes[-1].odom.cov
            self._map_dirty = True
            return
        if self._staged:
            graph, values = gtsam.NonlinearFactorGraph(self._graph), gtsam.Values(self._values)
            graph.push_back(self._lm_graph)
            values.insert(self._lm_values)
            n_before = self.isam.getFactorsUnsafe().size()
            remove, self._remove_indices = self._remove_indices, []
            try:
                result = self.isam.update(graph, values, remove)
                for _ in range(self._extra_iterations):
                    self.isam.update()
                self._screen_landmark_factors(graph, result, self._graph.size())
            except RuntimeError as exc:  # an ill-posed landmark batch must not take the mapper down
                self._recover(n_before, exc)
            self._graph, self._values = gtsam.NonlinearFactorGraph(), gtsam.Values()
            self._lm_graph, self._lm_values, self._lm_promoted = gtsam.NonlinearFactorGraph(), gtsam.Values(), []
            self._lm_watch = []
            self._staged = False
            self._extra_iterations = 0
        self._marginalise_old()
        est = self.isam.calculateEstimatePose3(X(k))
        self._last_estimate = est
        self.correction = est.compose(self.keyframes[-1].odom.pose.inverse())
        self._last_marginal = self.isam.marginalCovariance(X(k))
        for lm in self.table.promoted():
            lm.position = np.asarray(self.isam.calculateEstimatePoint3(L(lm.id)))
        self._map_dirty = True
        self._correction_dirty = True

    def _marginalise_old(self) -> None:
        """Fixed-lag smoothing: once ``mapper.smoother_batch_keyframes`` keyframes are older than
        ``mapper.smoother_window_s`` behind the newest, eliminate their poses into the summary factor
        (onboard/mapping/summary.py) and rebuild iSAM2 on the live window. Landmarks stay variables, so the graph is
        bounded by the window and the number of landmarks; the frozen poses stay in :attr:`keyframes`."""
        window = self.mcfg.smoother_window_s
        if window <= 0 or len(self.keyframes) < 2:
            return
        cutoff = self._kf_stamps[-1] - int(window * 1e9)
        end = min(bisect.bisect_left(self._kf_stamps, cutoff, lo=self._live_from), len(self.keyframes) - 1)
        if end - self._live_from < self.mcfg.smoother_batch_keyframes:
            return
        drop = [X(i) for i in range(self._live_from, end)]
        dropped = set(drop)
        est = self.isam.calculateEstimate()
        factors = self.isam.getFactorsUnsafe()
        removed = set(self._remove_indices)
        kept, touching = gtsam.NonlinearFactorGraph(), gtsam.NonlinearFactorGraph()
        for i in range(factors.size()):
            f = factors.at(i)
            if f is None or i in removed:
                continue
            (touching if any(key in dropped for key in f.keys()) else kept).add(f)
        try:
            summary = marginalise(touching, est, drop)
            kept.add(summary.factor())
            values = gtsam.Values(est)
            for key in drop:
                values.erase(key)
            isam = gtsam.ISAM2(self.isam.params())
            isam.update(kept, values)
        except RuntimeError as exc:  # keep the full graph rather than lose the mapper
            self.counters["marginalise_failed"] += 1
            log.warning("marginalising %d keyframes failed (%s): the graph keeps them", len(drop), exc)
            return
        for i in range(self._live_from, end):
            self.keyframes[i].estimate = est.atPose3(X(i))
        self.isam, self._summary, self._live_from = isam, summary, end
        self._remove_indices = []  # those factors were left out of the rebuild
        self.counters["keyframes_marginalised"] += len(drop)
        self.counters["smoother_rebuilds"] += 1

    def _screen_landmark_factors(
        self, graph: gtsam.NonlinearFactorGraph, result: gtsam.ISAM2Result, offset: int
    ) -> None:
        """Landmark factors of this update that the updated estimate still does not explain (residual beyond the
        ``mapper.landmark_factor_reject_confidence`` chi-square(3) quantile of their own measurement covariance) are
        removed with the next update: a wrong association or a wrong sonar range that got past the gates must not bend
        the graph (the robust kernel only bounds each factor's pull; a look-alike confused frame after frame adds
        up). A landmark keeps at least two factors. Counted in ``landmark_factors_rejected``."""
        indices = result.getNewFactorsIndices()
        for i, S_inv, k, j in self._lm_watch:
            self._lm_factor_count[j] += 1
            if math.isinf(self._reject_d2) or self._lm_factor_count[j] <= 2 or offset + i >= len(indices):
                continue
            v = gtsam.Values()
            v.insert(X(k), self.isam.calculateEstimatePose3(X(k)))
            v.insert(L(j), self.isam.calculateEstimatePoint3(L(j)))
            factor: Any = graph.at(offset + i)  # a BearingRangeFactor; the stubs type at() as NonlinearFactor
            e = np.asarray(factor.unwhitenedError(v), dtype=float)
            if float(e @ S_inv @ e) > self._reject_d2:
                self._remove_indices.append(int(indices[offset + i]))
                self._lm_factor_count[j] -= 1
                self.counters["landmark_factors_rejected"] += 1

    def _recover(self, n_before: int, exc: Exception) -> None:
        """Rebuild iSAM2 without the landmark part of a failed update (a failed update leaves its factors and values
        inside ISAM2, so it cannot simply be retried). Costs one batch solve; counted in ``update_failed``."""
        self.counters["update_failed"] += 1
        first = str(exc).strip().splitlines()
        log.warning(
            "iSAM2 update failed (%s): rebuilding without its %d landmark factors",
            first[0] if first else type(exc).__name__,
            self._lm_graph.size(),
        )
        old = self.isam
        factors = old.getFactorsUnsafe()
        keep = gtsam.NonlinearFactorGraph()
        for i in range(min(n_before, factors.size())):
            f = factors.at(i)
            if f is not None:
                keep.add(f)
        keep.push_back(self._graph)
        values = gtsam.Values(old.getLinearizationPoint())
        for key in list(self._values.keys()) + list(self._lm_values.keys()):
            if values.exists(key):
                values.erase(key)
        values.insert(self._values)
        self.isam = gtsam.ISAM2(old.params())
        self.isam.update(keep, values)
        for i in self._lm_promoted:  # their L(i) never reached the graph: forget them
            self.table.landmarks.pop(i, None)
            self.counters["landmarks_dropped"] += 1

    # --- measurements -------------------------------------------------------------------------

    def _on_measurements(self, msg) -> None:
        try:
            stamp = msgs.stamp_ns(msg)
            meas, bad = parse_measurements(msg, self.mcfg.object_extent_sigma_m)
        except (ValueError, AttributeError, TypeError) as exc:
            self.counters["measurements_bad"] += 1
            log.debug("measurements skipped: %s", exc)
            return
        self.counters["measurements_malformed"] += bad
        if not meas:
            return
        latest = self.odom.latest
        if latest is None or stamp > latest.stamp_ns:
            if len(self._pending) >= _MAX_PENDING_FRAMES:
                self._pending.popleft()
                self.counters["frames_dropped_waiting"] += 1
            self._pending.append((stamp, meas))
            return
        self._process_frame(stamp, meas)

    def _process_frame(self, stamp: int, meas: list[Measurement]) -> None:
        t0 = time.perf_counter()
        s = self.odom.at(stamp)
        if s is None:
            self.counters["frames_no_odometry"] += len(meas)
            return
        self.counters["frames"] += 1
        new_kf = not self.keyframes or stamp - self._kf_stamps[-1] >= int(self.mcfg.keyframe_min_interval_s * 1e9)
        if new_kf:
            kf, pose = self._add_keyframe(s, self._keyframe_increment(s) if self.keyframes else None)
            joint = self._joint_new_keyframe
        else:
            kf = self._nearest_keyframe(stamp)
            if kf.index < self._live_from:  # older than the smoother's window: its pose is no longer a variable
                self.counters["frames_behind_window"] += 1
                return
            meas = self._attach(kf, s, meas)
            pose = self._keyframe_pose(kf)
            joint = lambda ids: self._joint_existing(kf.index, ids)  # noqa: E731
            self.counters["frames_attached"] += 1
        cands = self._candidates()
        result = self.associator.associate(meas, pose, cands, joint if self.associator.uses_marginals else None)
        self.counters.update({f"assoc_{k}": v for k, v in result.stats.items()})
        self._apply(stamp, kf, pose, meas, result)
        if new_kf:
            self._commit()
        else:  # factors on an existing keyframe ride with the next keyframe's update (one update per keyframe)
            self._map_dirty = True
        self.update_times_s.append(time.perf_counter() - t0)

    def _nearest_keyframe(self, stamp: int) -> Keyframe:
        i = bisect.bisect_left(self._kf_stamps, stamp)
        if i >= len(self._kf_stamps):
            return self.keyframes[-1]
        if i > 0 and stamp - self._kf_stamps[i - 1] <= self._kf_stamps[i] - stamp:
            return self.keyframes[i - 1]
        return self.keyframes[i]

    def _attach(self, kf: Keyframe, s: OdometrySample, meas: list[Measurement]) -> list[Measurement]:
        """Measurements taken at ``s`` re-expressed in keyframe ``kf``'s body frame (odometry composition)."""
        delta, q = self._relative(kf.odom, s)
        Rd, td = delta.rotation().matrix(), np.asarray(delta.translation())
        out = []
        for m in meas:
            p, c = world_point(Rd, td, m.point, q, m.cov)
            out.append(Measurement(p, c, m.embedding, m.embedding_kind, m.class_id, m.truth_id))
        return out

    def _keyframe_pose(self, kf: Keyframe) -> FramePose:
        if self.uses_graph:
            est = self.isam.calculateEstimatePose3(X(kf.index))
            cov = (
                self._last_marginal
                if kf.index == len(self.keyframes) - 1
                else self.isam.marginalCovariance(X(kf.index))
            )
        else:
            est, cov = kf.odom.pose, kf.odom.cov
        return FramePose(est.rotation().matrix(), np.asarray(est.translation()), cov)

    def _joint_new_keyframe(self, ids: list[int]) -> np.ndarray:
        """Joint covariance of [new keyframe, landmarks] propagated from the previous keyframe's joint marginal."""
        k = len(self.keyframes) - 1
        delta, q = self._new_kf_delta
        J = self.isam.jointMarginalCovariance([X(k - 1)] + [L(i) for i in ids]).fullMatrix()
        A = delta.inverse().AdjointMap()
        out = J.copy()
        out[:6, :6] = A @ J[:6, :6] @ A.T + q
        out[:6, 6:] = A @ J[:6, 6:]
        out[6:, :6] = out[:6, 6:].T
        self.counters["joint_marginals"] += 1
        return out

    def _joint_existing(self, k: int, ids: list[int]) -> np.ndarray:
        self.counters["joint_marginals"] += 1
        return self.isam.jointMarginalCovariance([X(k)] + [L(i) for i in ids]).fullMatrix()

    def _candidates(self) -> list[Candidate]:
        out = []
        for lm in self.table.landmarks.values():
            in_graph = self.uses_graph and not lm.tentative and self.isam.valueExists(L(lm.id))
            out.append(Candidate(lm.id, lm.position, lm.cov, lm.embedding, lm.class_id, in_graph=in_graph))
        return out

    def _landmark_noise(self, m: Measurement):
        base = gtsam.noiseModel.Gaussian.Covariance(bearing_range_noise(m.point, m.cov))
        kernel = self.mcfg.robust_kernel
        if kernel == "huber":
            return gtsam.noiseModel.Robust.Create(gtsam.noiseModel.mEstimator.Huber.Create(self.mcfg.robust_k), base)
        if kernel == "cauchy":
            return gtsam.noiseModel.Robust.Create(gtsam.noiseModel.mEstimator.Cauchy.Create(self.mcfg.robust_k), base)
        return base

    def _add_observation_factor(self, kf_index: int, lm_id: int, m: Measurement) -> None:
        r = float(np.linalg.norm(m.point))
        self._lm_watch.append(
            (self._lm_graph.size(), np.linalg.inv(bearing_range_noise(m.point, m.cov)), kf_index, lm_id)
        )
        self._lm_graph.add(
            gtsam.BearingRangeFactor3D(X(kf_index), L(lm_id), gtsam.Unit3(m.point), r, self._landmark_noise(m))
        )
        self._staged = True
        self.counters["landmark_factors"] += 1

    def _apply(self, stamp: int, kf: Keyframe, pose: FramePose, meas: list[Measurement], result) -> None:
        world = [world_point(pose.R, pose.t, m.point, pose.cov, m.cov) for m in meas]
        for match in result.matches:
            m = meas[match.measurement]
            lm = self.table.landmarks[match.landmark]
            if not lm.tentative and self.uses_graph:
                if stamp - lm.last_ns >= int(self.mcfg.loop_closure_gap_s * 1e9):
                    self._extra_iterations = max(self._extra_iterations, self.mcfg.loop_closure_iterations)
                    self.counters["loop_closures"] += 1
                self._add_observation_factor(kf.index, lm.id, m)
                self._cov_stale.add(lm.id)
            else:
                lm.fuse(*world[match.measurement])
                if lm.tentative:
                    lm.pending.append(PendingObservation(kf.index, m.point, m.cov))
            lm.observe(stamp, kf.index, m.embedding, m.embedding_kind, m.class_id, m.truth_id)
            if lm.tentative:
                lm.note_view(pose.t)
                if self._promotable(lm):
                    self._promote_or_merge(lm)
        for i in result.new:
            m = meas[i]
            lm = self.table.create(stamp, *world[i])
            lm.pending.append(PendingObservation(kf.index, m.point, m.cov))
            lm.observe(stamp, kf.index, m.embedding, m.embedding_kind, m.class_id, m.truth_id)
            lm.note_view(pose.t)
            if self._promotable(lm):
                self._promote_or_merge(lm)
        self.counters["ambiguous"] += len(result.ambiguous)
        self.counters["dropped"] += len(result.dropped)
        for outcome, idx in (
            ("matched", [mt.measurement for mt in result.matches]),
            ("new", result.new),
            ("ambiguous", result.ambiguous),
            ("uncertain", result.uncertain),
            ("dropped", result.dropped),
        ):
            for i in idx:
                self.truth_outcomes[(meas[i].truth_id, outcome)] += 1

    def _promotable(self, lm: Landmark) -> bool:
        """k consistent observations (``promote_after``) from views ``promote_min_baseline_m`` apart."""
        return lm.count >= self.acfg.promote_after and lm.baseline_m >= self.acfg.promote_min_baseline_m

    def _promote_or_merge(self, lm: Landmark) -> None:
        """A tentative landmark that has earned promotion becomes a landmark, unless it is a landmark already seen."""
        target = self._merge_target(lm)
        if target is None:
            self._promote(lm)
        else:
            self._merge(lm, target)

    def _merge_target(self, lm: Landmark) -> Landmark | None:
        """The confirmed landmark that tentative ``lm`` is a second copy of, or None (``association.merge_on_promotion``).

        Single measurements get split off their object by the gates (a view whose embedding fails the cosine test,
        a range on another part of the object); the copy they start gathers observations of its own and would become
        a duplicate. At promotion the copy is the fusion of several observations, so it is associated as a whole,
        exactly like one measurement (:class:`onboard.mapping.association.Associator`: the method's appearance test,
        the Mahalanobis gate with the iSAM2 joint marginal of the pose and the landmarks, the maximum-likelihood
        choice) from the newest of its keyframes in the graph: its fused position in that keyframe's body frame, with
        the information sum of its observations' own covariances (no pose term: the joint marginal brings the pose
        and landmark uncertainty, cross terms included), its mean embedding and majority class. The relative motion
        between its keyframes is left out of that covariance, which makes the test stricter, not looser. Mahalanobis
        methods only; the Euclidean baselines keep their plain rule (no merge)."""
        if not self.acfg.merge_on_promotion or not self.associator.uses_marginals or self.isam is None:
            return None
        cands = [c for c in self._candidates() if c.in_graph and c.id != lm.id]
        kfs = [o.keyframe for o in lm.pending if o.keyframe >= self._live_from and self.isam.valueExists(X(o.keyframe))]
        if not cands or not kfs:
            return None
        k = max(kfs)
        pose = self._keyframe_pose(self.keyframes[k])
        info = np.zeros((3, 3))
        for o in lm.pending:  # observation covariances in world axes (odometry attitude: only relative turns matter)
            Ro = self.keyframes[o.keyframe].odom.pose.rotation().matrix()
            info += np.linalg.inv(Ro @ o.cov @ Ro.T)
        R_k = self.keyframes[k].odom.pose.rotation().matrix()
        cov = R_k.T @ np.linalg.inv(info) @ R_k
        point = pose.R.T @ (lm.position - pose.t)
        whole = Measurement(point, 0.5 * (cov + cov.T), lm.embedding, lm.embedding_kind, lm.class_id, lm.truth_id)
        joint = lambda ids: self._joint_existing(k, ids)  # noqa: E731
        result = self.associator.associate([whole], pose, cands, joint)
        if result.matches:
            return self.table.landmarks.get(result.matches[0].landmark)
        if self.associator.method not in ("semantic", "oracle") or self.acfg.object_min_separation_m <= 0:
            return None
        # appearance changes with the view (the same object from its other side); two distinct objects cannot
        # share a place: a copy passing the geometric gate within object_min_separation_m is the landmark
        result = self._place_associator.associate([whole], pose, cands, joint)
        if not result.matches:
            return None
        target = self.table.landmarks.get(result.matches[0].landmark)
        if target is None or np.linalg.norm(target.position - lm.position) >= self.acfg.object_min_separation_m:
            return None
        self.counters["merged_by_place"] += 1
        return target

    def _merge(self, lm: Landmark, into: Landmark) -> None:
        """Tentative ``lm``'s observations become factors on landmark ``into`` and ``lm`` is forgotten."""
        if self.uses_graph:
            for obs in lm.pending:
                if obs.keyframe < self._live_from:
                    self.counters["observations_behind_window"] += 1
                    continue
                self._add_observation_factor(obs.keyframe, into.id, Measurement(obs.point, obs.cov))
            self._cov_stale.add(into.id)
        into.absorb(lm)
        del self.table.landmarks[lm.id]
        self.counters["merged_on_promotion"] += 1

    def _promote(self, lm: Landmark) -> None:
        lm.tentative = False
        self.counters["promoted"] += 1
        if self.uses_graph:
            self._lm_values.insert(L(lm.id), gtsam.Point3(*lm.position))
            self._lm_promoted.append(lm.id)
            for obs in lm.pending:
                if obs.keyframe < self._live_from:  # its keyframe was marginalised while the landmark was tentative
                    self.counters["observations_behind_window"] += 1
                    continue
                self._add_observation_factor(obs.keyframe, lm.id, Measurement(obs.point, obs.cov))
            self._cov_stale.add(lm.id)
        lm.pending = []

    # --- outputs ------------------------------------------------------------------------------

    @property
    def correcting(self) -> bool:
        """Whether the map is trusted to correct the pose (``mapper.min_landmarks_for_correction``)."""
        if not self.uses_graph:
            return False
        if not self._correcting and len(self.table.promoted()) >= self.mcfg.min_landmarks_for_correction:
            self._correcting = True  # once on, it stays on (the promoted landmarks stay in the graph)
            log.info("%d landmarks in the map: nav/map_correction now valid", len(self.table.promoted()))
        return self._correcting

    def corrected_pose(self, s: OdometrySample) -> tuple[gtsam.Pose3, np.ndarray]:
        """world_T_body corrected by the map, and its gtsam-tangent covariance, at EKF sample ``s``
        (the odometry itself until the map is trusted: :attr:`correcting`)."""
        if not self.correcting or not self.keyframes:
            return s.pose, s.cov
        pose = self.correction.compose(s.pose)
        last = self.acc.last
        if last is not None and last.stamp_ns == s.stamp_ns and s.stamp_ns > self.keyframes[-1].stamp_ns:
            rel = self.acc.relative()
            if rel is not None:
                delta, q = self._between(rel)
                return pose, compose_covariance(delta, self._last_marginal, q)
        elif s.stamp_ns > self.keyframes[-1].stamp_ns:
            delta, q = self._relative(self.keyframes[-1].odom, s)
            return pose, compose_covariance(delta, self._last_marginal, q)
        return pose, self._last_marginal

    def corrected_msg(self, s: OdometrySample):
        pose, cov = self.corrected_pose(s)
        return odometry_msg(s.stamp_ns, pose, cov, linear=s.linear, angular=s.angular, twist_cov=s.twist_cov)

    def correction_msg(self):
        """nav/map_correction at the newest keyframe: the map->odom correction (translation, yaw) that carries the
        odometry's keyframe pose onto the map's, with the map's and the odometry's (x, y, z, yaw) covariance there."""
        kf = self.keyframes[-1]
        odom_pose = kf.odom.pose
        est = self._last_estimate if self._last_estimate is not None else odom_pose
        R_o, R_m = odom_pose.rotation().matrix(), est.rotation().matrix()
        yaw_o, yaw_m = math.atan2(R_o[1, 0], R_o[0, 0]), math.atan2(R_m[1, 0], R_m[0, 0])
        dyaw = math.remainder(yaw_m - yaw_o, 2 * math.pi)
        c, sn = math.cos(dyaw), math.sin(dyaw)
        Rz = np.array([[c, -sn, 0.0], [sn, c, 0.0], [0.0, 0.0, 1.0]])
        p_o = np.asarray(odom_pose.translation(), dtype=float)
        t = np.asarray(est.translation(), dtype=float) - Rz @ p_o
        valid = self.correcting
        if not valid:
            t, dyaw = np.zeros(3), 0.0
        idx = [0, 1, 2, 5]  # ROS order x y z rx ry rz: (x, y, z, yaw about world down)
        map_cov = ros_cov_from_gtsam(R_m, self._last_marginal if self.uses_graph else kf.odom.cov)[np.ix_(idx, idx)]
        odom_cov = ros_cov_from_gtsam(R_o, kf.odom.cov)[np.ix_(idx, idx)]
        return msgs.MapCorrection(
            header=msgs.header(kf.stamp_ns, "world"),
            valid=bool(valid),
            landmarks=len(self.table.promoted()),
            keyframe=kf.index,
            translation=msgs.vector3(t),
            yaw=float(dyaw),
            covariance=msgs.f64(map_cov, 16),
            odometry_position=msgs.point(p_o),
            odometry_covariance=msgs.f64(odom_cov, 16),
        )

    def map_msg(self):
        if self.uses_graph:
            self._refresh_covariances()
        stamp = self.keyframes[-1].stamp_ns if self.keyframes else 0
        return self.table.to_msg(stamp, len(self.keyframes), use_class_groups=self.method == "oracle")

    def _refresh_covariances(self, round_robin: int = 4) -> None:
        """Landmark marginals for the map: those observed since the last map, plus a few others in turn."""
        promoted = sorted(lm.id for lm in self.table.promoted())
        if not promoted:
            return
        ids = set(i for i in self._cov_stale if i in self.table.landmarks)
        self._cov_stale.clear()
        for _ in range(min(round_robin, len(promoted))):
            ids.add(promoted[self._cov_cursor % len(promoted)])
            self._cov_cursor += 1
        for i in ids:
            lm = self.table.landmarks[i]
            if not lm.tentative and self.isam.valueExists(L(i)):
                lm.cov = np.asarray(self.isam.marginalCovariance(L(i)))
            else:
                self._cov_stale.add(i)  # staged: not in the Bayes tree until the next keyframe

    # --- inspection (evaluation, tests, benchmark) ----------------------------------------------

    def keyframe_trajectory(self) -> list[tuple[int, gtsam.Pose3]]:
        """(stamp_ns, world_T_body) of every keyframe: the smoothed estimate (or odometry without a graph)."""
        if not self.uses_graph or not self.keyframes:
            return [(kf.stamp_ns, kf.odom.pose) for kf in self.keyframes]
        est = self.isam.calculateBestEstimate()  # full back-substitution (deltas of untouched cliques may be stale)
        return [
            (kf.stamp_ns, kf.estimate if kf.estimate is not None else est.atPose3(X(kf.index))) for kf in self.keyframes
        ]

    def graph_size(self) -> tuple[int, int]:
        """(variables, factors) in the live iSAM2 graph (0, 0 without a graph)."""
        if not self.uses_graph:
            return 0, 0
        factors = self.isam.getFactorsUnsafe()
        return self.isam.getLinearizationPoint().size(), sum(
            1 for i in range(factors.size()) if factors.at(i) is not None
        )
