"""Checkpoint and resume of the landmark mapper (:class:`onboard.mapping.mapper.Mapper`), see onboard/state.py.

Saved, as plain arrays (no gtsam serialisation: ``PoseTranslationPrior3D`` has none, and plain
records do not depend on the gtsam build):

- the keyframes (stamp, the EKF sample at the keyframe: pose, covariance, twist);
- the factors of the iSAM2 graph by kind: the first-pose prior, the point priors of a prior map's
  landmarks (onboard/mapping/prior_map.py), the between factors (measured
  relative pose and covariance), the landmark bearing-range factors (keyframe, landmark, measured
  body point, base covariance); the per-keyframe depth and roll/pitch priors are rebuilt from the
  keyframe samples and the configuration, the robust kernel from the configuration;
- the current estimate of every live pose and landmark (the initial values of the rebuild);
- with fixed-lag smoothing (``mapper.smoother_window_s``): the index of the first live keyframe, the
  estimates the marginalised keyframes left the window with, and the summary factor on the live
  variables as arrays (keys, augmented information matrix, linearisation point; onboard/mapping/summary.py);
- the landmark table (positions, covariances, embedding sums, counts, class/truth votes, tentative
  observations, views, id counter) and the mapper's counters.

Resume rebuilds one iSAM2 from those factors and values in one batch update (plus a few
iterations), so a restarted mapper continues with the same map and trajectory.
"""

from __future__ import annotations

import logging
from collections import Counter
from typing import Any

import gtsam
import numpy as np
from gtsam.symbol_shorthand import L, X

from onboard.mapping.association import Measurement
from onboard.mapping.landmarks import Landmark, PendingObservation
from onboard.mapping.odometry import OdometrySample
from onboard.mapping.summary import Summary, summary_factor

log = logging.getLogger("oasis.mapping.checkpoint")
_X, _L = ord("x"), ord("l")


def _noise_cov(noise: Any) -> np.ndarray:
    base = noise.noise() if hasattr(noise, "robust") and hasattr(noise, "noise") else noise
    return np.asarray(base.covariance(), dtype=float)


class _Records:
    """Factor records of one iSAM2 instance already converted (its graph only grows), so a checkpoint converts only
    what is new since the previous one; rebuilt from scratch when iSAM2 was replaced (a recovery or a
    marginalisation rebuild: the new graph is the live window)."""

    def __init__(self, isam: Any) -> None:
        self.isam = isam
        self.n_factors = 0
        self.kinds: dict[str, list] = {"prior": [], "between": [], "lm": [], "pp": []}


class _KeyframeRecords:
    """Keyframe records already converted (the keyframe list only grows)."""

    def __init__(self) -> None:
        self.n_keyframes = 0
        self.kf: dict[str, list] = {k: [] for k in ("stamp", "pose", "cov", "linear", "angular", "twist_cov", "known")}
        self.n_frozen = 0
        self.frozen: list[np.ndarray] = []  # world_T_body (4x4) of the marginalised keyframes


def _convert(f: Any, kinds: dict[str, list]) -> None:
    if isinstance(f, gtsam.PriorFactorPose3):
        kinds["prior"].append((f.keys()[0], f.prior().matrix(), _noise_cov(f.noiseModel())))
    elif isinstance(f, gtsam.BetweenFactorPose3):
        kinds["between"].append((f.keys()[0], f.keys()[1], f.measured().matrix(), _noise_cov(f.noiseModel())))
    elif isinstance(f, gtsam.PriorFactorPoint3):  # a landmark of a prior map
        kinds["pp"].append((f.keys()[0], np.asarray(f.prior()), _noise_cov(f.noiseModel())))
    elif isinstance(f, gtsam.BearingRangeFactor3D):
        m = f.measured()
        kinds["lm"].append(
            (f.keys()[0], f.keys()[1], np.asarray(m.bearing().point3()) * float(m.range()), _noise_cov(f.noiseModel()))
        )


def mapper_state(mapper: Any) -> dict | None:
    """The resumable state of a mapper with at least one keyframe (None before). Incremental: factors and
    keyframes converted by an earlier call are reused (see :class:`_Records`)."""
    if not mapper.keyframes:
        return None
    kfs = mapper.keyframes
    live_from = int(getattr(mapper, "_live_from", 0))
    krec = getattr(mapper, "_checkpoint_kf_records", None)
    if krec is None or krec.n_keyframes > len(kfs) or krec.n_frozen > live_from:
        krec = mapper._checkpoint_kf_records = _KeyframeRecords()
    for k in kfs[krec.n_keyframes :]:
        o = k.odom
        for name, value in (
            ("stamp", k.stamp_ns),
            ("pose", o.pose.matrix()),
            ("cov", o.cov),
            ("linear", o.linear),
            ("angular", o.angular),
            ("twist_cov", o.twist_cov),
            ("known", bool(o.cov_known)),
        ):
            krec.kf[name].append(value)
    krec.n_keyframes = len(kfs)
    for k in kfs[krec.n_frozen : live_from]:
        krec.frozen.append((k.estimate if k.estimate is not None else k.odom.pose).matrix())
    krec.n_frozen = live_from
    rec = getattr(mapper, "_checkpoint_records", None)
    if rec is None or rec.isam is not mapper.isam:
        rec = mapper._checkpoint_records = _Records(mapper.isam)
    state: dict = {
        "kf_stamp": np.array(krec.kf["stamp"], dtype=np.int64),
        "kf_pose": np.array(krec.kf["pose"]),
        "kf_cov": np.array(krec.kf["cov"]),
        "kf_linear": np.array(krec.kf["linear"]),
        "kf_angular": np.array(krec.kf["angular"]),
        "kf_twist_cov": np.array(krec.kf["twist_cov"]),
        "kf_cov_known": np.array(krec.kf["known"]),
        "live_from": live_from,
        "kf_frozen_pose": np.array(krec.frozen).reshape(-1, 4, 4),
        "counters": {k: int(v) for k, v in mapper.counters.items()},
        "correcting": bool(mapper._correcting),
        "table": _table_state(mapper.table),
    }
    if mapper.uses_graph and mapper.isam is not None:
        factors = mapper.isam.getFactorsUnsafe()
        for i in range(rec.n_factors, factors.size()):
            f = factors.at(i)
            if f is not None:
                _convert(f, rec.kinds)
        rec.n_factors = factors.size()
        staged: dict[str, list] = {"prior": [], "between": [], "lm": [], "pp": []}
        for i in range(mapper._lm_graph.size()):  # landmark factors waiting for the next keyframe
            _convert(mapper._lm_graph.at(i), staged)
        prior, between = rec.kinds["prior"], rec.kinds["between"]
        lm, point_prior = rec.kinds["lm"] + staged["lm"], rec.kinds["pp"] + staged["pp"]
        est = mapper.isam.calculateEstimate()
        est.insert(mapper._lm_values) if mapper._lm_values.size() else None
        x_keys = [X(k.index) for k in kfs[live_from:]]
        l_keys = [int(k) for k in est.keys() if gtsam.Symbol(k).chr() == _L]
        state["graph"] = {
            "prior_key": np.array([p[0] for p in prior], dtype=np.uint64),
            "prior_pose": np.array([p[1] for p in prior]).reshape(-1, 4, 4),
            "prior_cov": np.array([p[2] for p in prior]).reshape(-1, 6, 6),
            "between_keys": np.array([(b[0], b[1]) for b in between], dtype=np.uint64).reshape(-1, 2),
            "between_pose": np.array([b[2] for b in between]).reshape(-1, 4, 4),
            "between_cov": np.array([b[3] for b in between]).reshape(-1, 6, 6),
            "lm_keys": np.array([(f[0], f[1]) for f in lm], dtype=np.uint64).reshape(-1, 2),
            "lm_point": np.array([f[2] for f in lm]).reshape(-1, 3),
            "lm_cov": np.array([f[3] for f in lm]).reshape(-1, 3, 3),
            "pp_key": np.array([q[0] for q in point_prior], dtype=np.uint64),
            "pp_point": np.array([q[1] for q in point_prior]).reshape(-1, 3),
            "pp_cov": np.array([q[2] for q in point_prior]).reshape(-1, 3, 3),
            "x_keys": np.array(x_keys, dtype=np.uint64),
            "x_pose": _poses(est, x_keys),
            "l_keys": np.array(l_keys, dtype=np.uint64),
            "l_point": np.array([np.asarray(est.atPoint3(k)) for k in l_keys]).reshape(-1, 3),
        }
        summary = getattr(mapper, "_summary", None)
        if summary is not None:
            sx = [k for k in summary.keys if gtsam.Symbol(k).chr() == _X]
            sl = [k for k in summary.keys if gtsam.Symbol(k).chr() == _L]
            state["graph"]["summary"] = {
                "keys": np.array(summary.keys, dtype=np.uint64),
                "augmented": np.asarray(summary.augmented, dtype=float),
                "x_keys": np.array(sx, dtype=np.uint64),
                "x_pose": np.array([summary.linpoint.atPose3(k).matrix() for k in sx]).reshape(-1, 4, 4),
                "l_keys": np.array(sl, dtype=np.uint64),
                "l_point": np.array([np.asarray(summary.linpoint.atPoint3(k)) for k in sl]).reshape(-1, 3),
            }
    return state


def _poses(values: Any, keys: list[int]) -> np.ndarray:
    """(N, 4, 4) world_T_body of ``keys`` (``gtsam.utilities.extractPose3``: one row per Pose3 in key order,
    R row-major then t)."""
    rows = np.asarray(gtsam.utilities.extractPose3(values), dtype=float).reshape(-1, 12)
    pose_keys = [int(k) for k in values.keys() if gtsam.Symbol(k).chr() == _X]
    index = {k: i for i, k in enumerate(pose_keys)}
    rows = rows[[index[int(k)] for k in keys]]
    out = np.tile(np.eye(4), (len(keys), 1, 1))
    out[:, :3, :3] = rows[:, :9].reshape(-1, 3, 3)
    out[:, :3, 3] = rows[:, 9:12]
    return out


def _table_state(table: Any) -> dict:
    out = []
    for lm in table.landmarks.values():
        out.append(
            {
                "id": lm.id,
                "tentative": lm.tentative,
                "position": np.asarray(lm.position),
                "cov": np.asarray(lm.cov),
                "first_ns": int(lm.first_ns),
                "last_ns": int(lm.last_ns),
                "last_keyframe": int(lm.last_keyframe),
                "count": int(lm.count),
                "embedding_kind": lm.embedding_kind,
                "emb_sum": None if lm._emb_sum is None else np.array(lm._emb_sum),  # (summed into in place)
                "class_counts": [[int(k), int(v)] for k, v in lm.class_counts.items()],
                "truth_counts": [[int(k), int(v)] for k, v in lm.truth_counts.items()],
                "pending": [[int(p.keyframe), np.asarray(p.point), np.asarray(p.cov)] for p in lm.pending],
                "view_min": lm.view_min,
                "view_max": lm.view_max,
                "info": lm._info,
                "info_vec": lm._info_vec,
            }
        )
    return {"landmarks": out, "next_id": int(table._next_id), "discarded": int(table.discarded)}


def _restore_table(table: Any, state: dict) -> None:
    table.landmarks.clear()
    for d in state["landmarks"]:
        lm = Landmark(
            int(d["id"]),
            bool(d["tentative"]),
            np.asarray(d["position"], dtype=float),
            np.asarray(d["cov"], dtype=float),
            int(d["first_ns"]),
            int(d["last_ns"]),
        )
        lm.last_keyframe, lm.count, lm.embedding_kind = (
            int(d["last_keyframe"]),
            int(d["count"]),
            str(d["embedding_kind"]),
        )
        lm._emb_sum = None if d["emb_sum"] is None else np.asarray(d["emb_sum"], dtype=float)
        lm.class_counts = Counter({int(k): int(v) for k, v in d["class_counts"]})
        lm.truth_counts = Counter({int(k): int(v) for k, v in d["truth_counts"]})
        lm.pending = [
            PendingObservation(int(k), np.asarray(p, dtype=float), np.asarray(c, dtype=float))
            for k, p, c in d["pending"]
        ]
        for name in ("view_min", "view_max"):
            setattr(lm, name, None if d[name] is None else np.asarray(d[name], dtype=float))
        lm._info = None if d["info"] is None else np.asarray(d["info"], dtype=float)
        lm._info_vec = None if d["info_vec"] is None else np.asarray(d["info_vec"], dtype=float)
        table.landmarks[lm.id] = lm
    table._next_id, table.discarded = int(state["next_id"]), int(state["discarded"])


def restore_mapper(mapper: Any, state: dict) -> bool:
    """Rebuild a fresh mapper from a saved state; False (nothing changed) when it cannot be used."""
    from onboard.mapping.mapper import _DOWN, Keyframe  # here: the mapper imports this module

    stamps = np.asarray(state["kf_stamp"], dtype=np.int64)
    if stamps.size == 0:
        return False
    kfs = []
    for i in range(stamps.size):
        s = OdometrySample(
            int(stamps[i]),
            gtsam.Pose3(np.asarray(state["kf_pose"][i], dtype=float)),
            np.asarray(state["kf_cov"][i], dtype=float),
            np.asarray(state["kf_linear"][i], dtype=float),
            np.asarray(state["kf_angular"][i], dtype=float),
            np.asarray(state["kf_twist_cov"][i], dtype=float),
            bool(state["kf_cov_known"][i]),
        )
        kfs.append(Keyframe(i, int(stamps[i]), s))
    graph_state = state.get("graph")
    if mapper.uses_graph:
        if graph_state is None:
            return False
        g = gtsam.NonlinearFactorGraph()
        gs = graph_state
        Gauss = gtsam.noiseModel.Gaussian.Covariance
        for key, pose, cov in zip(gs["prior_key"], gs["prior_pose"], gs["prior_cov"]):
            g.add(gtsam.PriorFactorPose3(int(key), gtsam.Pose3(pose), Gauss(cov)))
        for keys, pose, cov in zip(gs["between_keys"], gs["between_pose"], gs["between_cov"]):
            g.add(gtsam.BetweenFactorPose3(int(keys[0]), int(keys[1]), gtsam.Pose3(pose), Gauss(cov)))
        for key, point, cov in zip(gs.get("pp_key", []), gs.get("pp_point", []), gs.get("pp_cov", [])):
            g.add(gtsam.PriorFactorPoint3(int(key), gtsam.Point3(*point), Gauss(cov)))
        live_from = int(state.get("live_from", 0))
        frozen = np.asarray(state.get("kf_frozen_pose", np.zeros((0, 4, 4))), dtype=float)
        if not 0 <= live_from < len(kfs) or len(frozen) != live_from:
            return False
        for kf, pose in zip(kfs, frozen):
            kf.estimate = gtsam.Pose3(pose)
        summary = None
        if gs.get("summary") is not None:
            sd = gs["summary"]
            linpoint = gtsam.Values()
            for key, pose in zip(sd["x_keys"], sd["x_pose"]):
                linpoint.insert(int(key), gtsam.Pose3(pose))
            for key, point in zip(sd["l_keys"], sd["l_point"]):
                linpoint.insert(int(key), gtsam.Point3(*point))
            summary = Summary([int(k) for k in sd["keys"]], np.asarray(sd["augmented"], dtype=float), linpoint)
            try:
                g.add(summary_factor(summary.keys, summary.augmented, summary.linpoint))
            except ValueError as exc:
                log.warning("mapper checkpoint: summary factor unusable (%s): not resumed", exc)
                return False
        for kf in kfs[live_from:]:
            t = kf.odom.pose.translation()
            g.add(gtsam.PoseTranslationPrior3D(X(kf.index), gtsam.Point3(t[0], t[1], t[2]), mapper._depth_noise))
            b_down = gtsam.Unit3(kf.odom.pose.rotation().matrix().T @ _DOWN)
            g.add(gtsam.AttitudeFactorPose3(X(kf.index), mapper._nref, mapper._attitude_noise, b_down))
        for keys, point, cov in zip(gs["lm_keys"], gs["lm_point"], gs["lm_cov"]):
            base = Gauss(cov)
            m = Measurement(np.asarray(point, dtype=float), np.eye(3))
            noise = mapper._landmark_noise(m)
            noise = gtsam.noiseModel.Robust.Create(noise.robust(), base) if hasattr(noise, "robust") else base
            g.add(
                gtsam.BearingRangeFactor3D(
                    int(keys[0]), int(keys[1]), gtsam.Unit3(point), float(np.linalg.norm(point)), noise
                )
            )
        values = gtsam.Values()
        for key, pose in zip(gs["x_keys"], gs["x_pose"]):
            values.insert(int(key), gtsam.Pose3(pose))
        for key, point in zip(gs["l_keys"], gs["l_point"]):
            values.insert(int(key), gtsam.Point3(*point))
        if any(not values.exists(X(kf.index)) for kf in kfs[live_from:]):
            return False
        try:
            mapper.isam = gtsam.ISAM2(mapper.isam.params())
            mapper.isam.update(g, values)
            for _ in range(2):
                mapper.isam.update()
        except RuntimeError as exc:
            log.warning("mapper checkpoint: rebuilding the graph failed (%s): not resumed", exc)
            return False
        mapper._live_from, mapper._summary = live_from, summary
    mapper.keyframes = kfs
    mapper._kf_stamps = [k.stamp_ns for k in kfs]
    _restore_table(mapper.table, state["table"])
    mapper.counters = Counter({k: int(v) for k, v in dict(state.get("counters", {})).items()})
    mapper._correcting = bool(state.get("correcting", False))
    last = kfs[-1]
    mapper.acc.start(last.odom.to_nav())
    k = last.index
    if mapper.uses_graph:
        est = mapper.isam.calculateEstimatePose3(X(k))
        mapper._last_estimate = est
        mapper.correction = est.compose(last.odom.pose.inverse())
        mapper._last_marginal = mapper.isam.marginalCovariance(X(k))
        for lm in mapper.table.promoted():
            if mapper.isam.valueExists(L(lm.id)):
                lm.position = np.asarray(mapper.isam.calculateEstimatePoint3(L(lm.id)))
    else:
        mapper._last_estimate, mapper._last_marginal = last.odom.pose, last.odom.cov
    mapper._map_dirty = True
    return True
