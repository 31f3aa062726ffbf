"""The iSAM2 mapper: factors, tentative promotion, phantom rejection, a 2-lap loop closure, outputs."""

from __future__ import annotations

import dataclasses
import math

import gtsam
import numpy as np
import pytest
from gtsam.symbol_shorthand import L, X

from onboard.bus import types as msgs
from onboard.config import OasisConfig
from onboard.mapping.mapper import Mapper, bearing_range_noise
from onboard.mapping.landmarks import PendingObservation
from onboard.mapping.odometry import odometry_msg, sample_from_msg
from onboard.harness.synthetic.mapping import DiveSpec, ape_rmse, make_dive

pytestmark = pytest.mark.slow(seconds=40)  # runs the real mapper (gtsam) over simulated dives

NS = 1_000_000_000


def _config(method: str = "semantic", **mapper) -> OasisConfig:
    cfg = OasisConfig()
    cfg.association = dataclasses.replace(cfg.association, method=method)
    cfg.mapper = dataclasses.replace(cfg.mapper, **mapper)
    return cfg


def _run(mapper: Mapper, messages, tick_ns: int = 100_000_000, on_message=None) -> dict[str, list]:
    """Feed messages in order with ticks at the run clock; collect the outputs by stream (``on_message(mapper)`` after
    each message, if given)."""
    out: dict[str, list] = {"nav/map_estimate": [], "nav/map_correction": [], "map/landmarks": []}
    next_tick = None
    for stream, stamp, msg in messages:
        next_tick = stamp if next_tick is None else next_tick
        while next_tick <= stamp:
            for name, m in mapper.tick(next_tick):
                out[name].append(m)
            next_tick += tick_ns
        for name, m in mapper.handle(stream, msg):
            out[name].append(m)
        if on_message is not None:
            on_message(mapper)
    for name, m in mapper.tick(next_tick + NS):
        out[name].append(m)
    return out


# --- factors ---------------------------------------------------------------------------------------------------------


def test_bearing_range_noise_reproduces_the_point_mahalanobis_distance():
    p = np.array([4.0, 1.5, 0.8])
    A = np.array([[0.02, 0.005, 0.0], [0.005, 0.03, 0.004], [0.0, 0.004, 0.01]])
    C = A @ A.T * 10
    T = gtsam.Pose3(gtsam.Rot3.Ypr(0.2, 0.05, -0.1), np.array([1.0, 2.0, 3.0]))
    f = gtsam.BearingRangeFactor3D(
        X(0),
        L(0),
        gtsam.Unit3(p),
        float(np.linalg.norm(p)),
        gtsam.noiseModel.Gaussian.Covariance(bearing_range_noise(p, C)),
    )
    for d in (np.array([0.01, 0.0, 0.0]), np.array([0.0, -0.008, 0.004]), np.array([0.003, 0.003, -0.01])):
        v = gtsam.Values()
        v.insert(X(0), T)
        v.insert(L(0), T.transformFrom(p + d))
        assert 2 * f.error(v) == pytest.approx(d @ np.linalg.solve(C, d), rel=0.02)


def _still_odometry(n: int, dt_ns: int = 50_000_000, pitch: float = 0.2):
    pose = gtsam.Pose3(gtsam.Rot3.Ypr(0.3, pitch, 0.1), np.array([1.0, 2.0, 5.0]))
    cov = np.diag([1e-4, 1e-4, 1e-4, 1e-4, 1e-4, 1e-4])
    return [("nav/odometry", i * dt_ns, odometry_msg(i * dt_ns, pose, cov)) for i in range(n)], pose


def test_depth_and_attitude_priors_constrain_only_depth_and_roll_pitch():
    """Even with the vehicle pitched, the depth prior leaves north/east free and the attitude prior leaves yaw free."""
    cfg = _config()
    m = Mapper(cfg)
    msgs_, pose = _still_odometry(5)
    _run(m, msgs_)
    factors = m.isam.getFactorsUnsafe()
    depth = [factors.at(i) for i in range(factors.size()) if isinstance(factors.at(i), gtsam.PoseTranslationPrior3D)]
    att = [factors.at(i) for i in range(factors.size()) if isinstance(factors.at(i), gtsam.AttitudeFactorPose3)]
    assert depth and att

    def err(f, T):
        v = gtsam.Values()
        v.insert(f.keys()[0], T)
        return 2 * f.error(v)

    moved_ne = gtsam.Pose3(pose.rotation(), np.asarray(pose.translation()) + [10.0, -7.0, 0.0])
    deeper = gtsam.Pose3(pose.rotation(), np.asarray(pose.translation()) + [0.0, 0.0, cfg.mapper.depth_prior_sigma_m])
    assert err(depth[0], moved_ne) == pytest.approx(0.0, abs=1e-9)
    assert err(depth[0], deeper) == pytest.approx(1.0, rel=1e-6)
    ypr = pose.rotation().ypr()
    yawed = gtsam.Pose3(gtsam.Rot3.Ypr(ypr[0] + 1.0, ypr[1], ypr[2]), pose.translation())
    s = math.radians(cfg.mapper.roll_pitch_prior_sigma_deg)
    pitched = gtsam.Pose3(gtsam.Rot3.Ypr(ypr[0], ypr[1] + s, ypr[2]), pose.translation())
    assert err(att[0], yawed) == pytest.approx(0.0, abs=1e-9)
    assert err(att[0], pitched) == pytest.approx(1.0, rel=0.02)


# --- tentative landmarks ----------------------------------------------------------------------------------------------


def _object_frame(stamp: int, pose: gtsam.Pose3, world_point: np.ndarray, emb: np.ndarray, truth_id: int = 0, rng=None):
    p = pose.transformTo(world_point)
    if rng is not None:
        p = p + rng.normal(scale=0.03, size=3)
    m = msgs.ObjectMeasurement(
        observation_index=0,
        truth_id=truth_id,
        class_id=1,
        bearing_rad=0.0,
        elevation_rad=0.0,
        range_m=float(np.linalg.norm(p)),
        point_body=msgs.point(p),
        covariance_body=msgs.f64(np.eye(3) * 0.05**2, 9),
        embedding_kind="pa",
        embedding_rows=1,
        embedding=msgs.f32(emb),
    )
    return (
        "perception/measurements",
        stamp,
        msgs.ObjectMeasurements(
            header=msgs.header(stamp, "body"), sonar_stamp_ns=stamp, unranged_count=0, measurements=[m]
        ),
    )


def _merge(*streams):
    out = [x for s in streams for x in s]
    out.sort(key=lambda x: (x[1], x[0] != "nav/odometry"))
    return out


def test_a_landmark_is_promoted_after_k_consistent_observations():
    cfg = _config()
    cfg.association = dataclasses.replace(cfg.association, promote_min_baseline_m=0.0)  # a still vehicle
    k = cfg.association.promote_after
    m = Mapper(cfg)
    odo, pose = _still_odometry(200)
    obj = pose.transformFrom(np.array([5.0, 0.5, 0.5]))
    emb = np.ones(8) / np.sqrt(8)
    rng = np.random.default_rng(0)
    frames = [_object_frame((10 + 10 * i) * 50_000_000, pose, obj, emb, rng=rng) for i in range(k + 2)]
    seen = []
    for item in _merge(odo, frames):
        m.handle(item[0], item[2])
        if item[0] == "perception/measurements":
            lm = next(iter(m.table.landmarks.values()))
            seen.append((lm.count, lm.tentative, m.isam.valueExists(L(lm.id))))
    assert [s[0] for s in seen] == list(range(1, k + 3))
    assert all(t and not g for c, t, g in seen[: k - 1])  # tentative, not in the graph
    assert all(not t and g for c, t, g in seen[k - 1 :])  # promoted with all its observations
    lm = next(iter(m.table.landmarks.values()))
    n_factors = sum(
        1
        for i in range(m.isam.getFactorsUnsafe().size())
        if isinstance(m.isam.getFactorsUnsafe().at(i), gtsam.BearingRangeFactor3D)
    )
    assert n_factors == k + 2
    assert np.linalg.norm(lm.position - obj) < 0.05
    assert len(m.table) == 1


def _moving_odometry(n: int, speed_mps: float, dt_ns: int = 50_000_000):
    """A vehicle flying north at ``speed_mps`` (world NED), level, heading north."""
    cov = np.diag([1e-4] * 6)
    out = []
    for i in range(n):
        pose = gtsam.Pose3(gtsam.Rot3(), np.array([speed_mps * i * dt_ns * 1e-9, 0.0, 5.0]))
        out.append(("nav/odometry", i * dt_ns, odometry_msg(i * dt_ns, pose, cov)))
    return out


def _pose_at(odo, stamp: int) -> gtsam.Pose3:
    return sample_from_msg(next(m for _, t, m in odo if t == stamp)).pose


def test_promotion_waits_for_views_the_min_baseline_apart():
    """Hand-worked: views every 0.5 s at 0.4 m/s are 0.2 m apart, so with k = 3 and a 0.5 m baseline the
    third observation (views 0.4 m apart) is not enough; the fourth (0.6 m) promotes. A station-keeping
    vehicle never promotes whatever the count."""
    cfg = _config()
    cfg.association = dataclasses.replace(cfg.association, promote_after=3, promote_min_baseline_m=0.5)
    emb = np.ones(8) / np.sqrt(8)
    obj = np.array([8.0, 1.0, 6.0])
    odo = _moving_odometry(200, 0.4)
    m = Mapper(cfg)
    states = []
    frames = [
        _object_frame((10 + 10 * i) * 50_000_000, _pose_at(odo, (10 + 10 * i) * 50_000_000), obj, emb) for i in range(5)
    ]
    for item in _merge(odo, frames):
        m.handle(item[0], item[2])
        if item[0] == "perception/measurements":
            lm = next(iter(m.table.landmarks.values()))
            states.append((lm.count, round(lm.baseline_m, 3), lm.tentative))
    # views are tracked only while tentative (the baseline is a promotion test), so it stays at 0.6 afterwards
    assert states == [(1, 0.0, True), (2, 0.2, True), (3, 0.4, True), (4, 0.6, False), (5, 0.6, False)]

    still, pose = _still_odometry(200)
    m = Mapper(cfg)
    frames = [
        _object_frame((10 + 10 * i) * 50_000_000, pose, pose.transformFrom(np.array([5.0, 0.5, 0.5])), emb)
        for i in range(8)
    ]
    _run(m, _merge(still, frames))
    (lm,) = m.table.landmarks.values()
    assert lm.count == 8 and lm.tentative and lm.baseline_m == 0.0 and m.counters["promoted"] == 0


def test_one_bad_range_does_not_leave_a_phantom():
    cfg = _config()
    cfg.association = dataclasses.replace(cfg.association, tentative_max_age_s=2.0)
    m = Mapper(cfg)
    odo, pose = _still_odometry(200)
    emb = np.ones(8) / np.sqrt(8)
    phantom = _object_frame(20 * 50_000_000, pose, pose.transformFrom(np.array([7.5, 0.0, 0.3])), emb)
    out = _run(m, _merge(odo, [phantom]))
    assert m.counters["promoted"] == 0 and len(m.table) == 0 and m.table.discarded == 1
    final = out["map/landmarks"][-1]
    assert len(final.landmarks) == 0
    assert any(len(mm.landmarks) == 1 and mm.landmarks[0].tentative for mm in out["map/landmarks"])


def test_malformed_inputs_are_counted_not_raised():
    m = Mapper(_config())
    odo, pose = _still_odometry(20)
    bad = odometry_msg(10 * 50_000_000 + 1, pose, np.eye(6))
    bad.pose.pose.orientation.w = float("nan")
    frame = _object_frame(15 * 50_000_000, pose, np.array([6.0, 2.0, 5.5]), np.ones(4) / 2)
    frame[2].measurements[0].point_body.x = float("inf")
    _run(m, _merge(odo, [("nav/odometry", bad.header.stamp.sec * NS + bad.header.stamp.nanosec, bad), frame]))
    assert m.counters["odometry_bad"] == 1
    assert m.counters["measurements_malformed"] == 1
    assert len(m.table) == 0


# --- the 2-lap dive ---------------------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def dive():
    return make_dive(DiveSpec(seed=1))


def _evaluate(dive, mapper: Mapper, out) -> dict[str, float]:
    truth = dict(dive.truth)
    odo = np.array([sample_from_msg(o).pose.translation() for _, o in dive.odometry])
    ref = np.array([p.translation() for _, p in dive.truth])
    kt = mapper.keyframe_trajectory()
    smoothed = ape_rmse(
        np.array([p.translation() for _, p in kt]), np.array([dive.truth_at(t).translation() for t, _ in kt])
    )
    half = dive.stats["duration_s"] / 2 * 1e9
    lap2 = [(msgs.stamp_ns(o), o.pose.pose.position) for o in out["nav/map_estimate"] if msgs.stamp_ns(o) > half]
    odo_by_t = {t: sample_from_msg(o).pose.translation() for t, o in dive.odometry}
    lap2_c = np.sqrt(np.mean([np.sum((np.array([p.x, p.y, p.z]) - truth[t].translation()) ** 2) for t, p in lap2]))
    lap2_o = np.sqrt(np.mean([np.sum((odo_by_t[t] - truth[t].translation()) ** 2) for t, _ in lap2]))
    lms = mapper.table.promoted()
    return {
        "odometry": ape_rmse(odo, ref),
        "smoothed": smoothed,
        "lap2_corrected": float(lap2_c),
        "lap2_odometry": float(lap2_o),
        "landmarks": len(lms),
        "objects": len({lm.truth_id for lm in lms}),
        "purity": float(np.mean([lm.truth_counts[lm.truth_id] / lm.count for lm in lms])) if lms else 0.0,
    }


@pytest.fixture(scope="module")
def semantic_run(dive):
    m = Mapper(_config("semantic"))
    out = _run(m, dive.messages())
    return m, out, _evaluate(dive, m, out)


def test_the_mapper_closes_the_loop_and_beats_odometry(dive, semantic_run):
    m, out, r = semantic_run
    seen = {mm.truth_id for _, f in dive.measurements for mm in f.measurements}
    assert m.counters["loop_closures"] > 0
    assert r["smoothed"] < 0.6 * r["odometry"], r  # the smoothed trajectory (APE after Umeyama)
    assert r["lap2_corrected"] < 0.75 * r["lap2_odometry"], r  # the map's estimate, on the revisit
    assert r["landmarks"] == r["objects"] == len(seen), r  # every object once: no duplicates
    assert r["purity"] == 1.0
    final = out["map/landmarks"][-1]
    assert len([lm for lm in final.landmarks if not lm.tentative]) == r["landmarks"]
    for lm in final.landmarks:  # positions within 4 sigma of the truth
        obj = dive.objects[m.table.landmarks[lm.id].truth_id]
        err = np.array([lm.position.x, lm.position.y, lm.position.z]) - obj
        cov = np.asarray(lm.covariance).reshape(3, 3)
        assert err @ np.linalg.solve(cov, err) < 4.0**2 * 3, (lm.id, err, np.sqrt(np.diag(cov)))


def test_map_estimate_stream(dive, semantic_run):
    m, out, _ = semantic_run
    stamps = [msgs.stamp_ns(o) for o in out["nav/map_estimate"]]
    assert stamps == sorted(set(stamps))  # no repeats, in order
    rate = (len(stamps) - 1) / ((stamps[-1] - stamps[0]) / NS)
    assert rate == pytest.approx(m.mcfg.corrected_rate_hz, rel=0.05)
    last = out["nav/map_estimate"][-1]
    assert last.header.frame_id == "world" and last.child_frame_id == "body"
    cov = np.asarray(last.pose.covariance).reshape(6, 6)
    assert np.all(np.linalg.eigvalsh(cov) > 0) and math.sqrt(cov[0, 0]) < 1.0


def test_the_map_correction_is_valid_only_once_the_map_has_enough_landmarks(dive):
    """mapper.min_landmarks_for_correction: a map of one or two points does not fix the pose, so the map estimate is
    the odometry and nav/map_correction is marked invalid (identity) until the map holds that many landmarks."""
    need = 3
    m = Mapper(_config("semantic", min_landmarks_for_correction=need))
    odo = {t: sample_from_msg(o).pose.translation() for t, o in dive.odometry}
    switched_at = None
    gaps = []
    corrections = []
    for stream, stamp, msg in dive.messages():
        corrections += [o for name, o in m.handle(stream, msg) if name == "nav/map_correction"]
        if stream != "nav/odometry":
            continue
        for name, out in m.tick(stamp):
            if name != "nav/map_estimate":
                continue
            p = out.pose.pose.position
            gap = float(np.linalg.norm(np.array([p.x, p.y, p.z]) - odo[msgs.stamp_ns(out)]))
            if len(m.table.promoted()) < need:
                assert gap < 1e-9 and not m.correcting
            elif switched_at is None:
                switched_at = stamp
            gaps.append(gap)
    assert m.correcting and switched_at is not None, len(m.table.promoted())
    assert max(gaps) > 0.05  # after that, the map's correction is carried
    assert "correcting" in m.health_status()[1]
    assert len(corrections) >= len(m.keyframes) - 5  # one per keyframe update
    invalid = [c for c in corrections if not c.valid]
    assert invalid and all(c.landmarks < need and c.translation.x == c.translation.y == c.yaw == 0.0 for c in invalid)
    assert all(c.landmarks >= need for c in corrections if c.valid)


def test_the_map_correction_carries_the_keyframe_odometry_onto_the_map_estimate(dive, semantic_run):
    m, out, _ = semantic_run
    from onboard.mapping.correction import CorrectionEstimate

    last = out["nav/map_correction"][-1]
    est = CorrectionEstimate.from_msg(last)
    kf = m.keyframes[last.keyframe]
    pose = m.isam.calculateEstimatePose3(X(kf.index))
    assert np.allclose(est.correction.position(kf.odom.pose.translation()), pose.translation(), atol=1e-6)
    R = pose.rotation().matrix()
    assert est.correction.yaw == pytest.approx(
        math.remainder(
            math.atan2(R[1, 0], R[0, 0])
            - math.atan2(kf.odom.pose.rotation().matrix()[1, 0], kf.odom.pose.rotation().matrix()[0, 0]),
            2 * math.pi,
        ),
        abs=1e-9,
    )
    assert np.all(np.linalg.eigvalsh(est.map_cov) > 0) and np.all(np.linalg.eigvalsh(est.odom_cov) > 0)
    # a consistent dive: the map and the odometry agree within the gate's quantile
    assert est.consistency_statistic(0.5) < 16.27


def test_odometry_method_builds_a_map_but_never_corrects(dive):
    m = Mapper(_config("odometry"))
    out = _run(m, dive.messages())
    odo = {t: sample_from_msg(o).pose for t, o in dive.odometry}
    assert not out["nav/map_correction"]  # no graph, no correction
    for o in out["nav/map_estimate"][::20]:
        p = o.pose.pose.position
        assert np.allclose([p.x, p.y, p.z], odo[msgs.stamp_ns(o)].translation(), atol=1e-9)
    assert m.isam is None and m.counters["landmark_factors"] == 0
    assert len(m.table.promoted()) >= len({mm.truth_id for _, f in dive.measurements for mm in f.measurements})


def test_late_measurements_are_attached_by_odometry_composition(dive, semantic_run):
    """Perception latency: every object frame arrives 0.6 s after its stamp, behind the odometry."""
    delay = 600_000_000
    late = [("nav/odometry", t, o) for t, o in dive.odometry] + [
        ("perception/measurements", t + delay, f) for t, f in dive.measurements
    ]
    late.sort(key=lambda x: (x[1], x[0] != "nav/odometry"))
    m = Mapper(_config("semantic"))
    out = _run(m, late)
    r = _evaluate(dive, m, out)
    assert m.counters["frames_attached"] > 0.5 * m.counters["frames"]
    assert r["smoothed"] < 0.6 * r["odometry"], r
    assert r["landmarks"] == r["objects"], r
    assert r["smoothed"] < semantic_run[2]["smoothed"] + 0.1


def test_outlier_ranges_are_absorbed(dive):
    spec = dataclasses.replace(dive.spec, outlier_rate=0.05)
    d = make_dive(spec)
    assert d.stats["outliers"] > 3
    m = Mapper(_config("semantic"))
    out = _run(m, d.messages())
    r = _evaluate(d, m, out)
    assert r["smoothed"] < 0.6 * r["odometry"], r
    assert r["purity"] == 1.0


def test_a_failing_update_is_recovered_without_its_landmark_batch():
    """An ill-posed landmark batch (zero-information factors) makes ISAM2.update throw; the mapper rebuilds
    the graph without that batch, drops the landmark, and keeps mapping."""
    cfg = _config()
    m = Mapper(cfg)
    odo, pose = _still_odometry(400)
    obj = pose.transformFrom(np.array([5.0, 0.5, 0.5]))
    emb = np.ones(8) / np.sqrt(8)
    rng = np.random.default_rng(1)
    frames = [_object_frame((10 + 10 * i) * 50_000_000, pose, obj, emb, rng=rng) for i in range(12)]
    good_noise = m._landmark_noise
    m._landmark_noise = lambda meas: gtsam.noiseModel.Diagonal.Precisions(np.zeros(3))
    items = _merge(odo, frames)
    for item in items:
        if item[1] > 60 * 50_000_000:
            m._landmark_noise = good_noise
        m.handle(item[0], item[2])
    assert m.counters["update_failed"] >= 1 and m.counters["landmarks_dropped"] >= 1
    assert len(m.table.promoted()) == 1
    lm = m.table.promoted()[0]
    assert m.isam.valueExists(L(lm.id)) and np.linalg.norm(lm.position - obj) < 0.05
    assert all(m.isam.valueExists(X(k.index)) for k in m.keyframes)
    est = m.isam.calculateEstimatePose3(X(len(m.keyframes) - 1))
    assert est.equals(pose, 1e-2)


def test_absolute_odometry_enters_as_keyframe_priors_only_in_absolute_mode():
    """Run 5's case: with ekf.mode = absolute the EKF pose is a prior on the keyframes (about one per second)."""
    for mode, expect in (("absolute", True), ("dvl", False)):
        cfg = _config("geometric")
        cfg = dataclasses.replace(cfg, ekf=dataclasses.replace(cfg.ekf, mode=mode))
        m = Mapper(cfg)
        odo = _moving_odometry(80, 0.25)  # 4 s at 20 Hz
        _run(m, odo)
        assert (m.counters["absolute_priors"] >= 2) is expect
        assert m.counters["absolute_priors"] <= 4


# --- fixed-lag smoothing (mapper.smoother_window_s) -------------------------------------------------------------------


def test_the_smoother_window_bounds_the_live_graph_and_a_late_loop_closure_still_corrects(dive, semantic_run):
    """With a 30 s window the keyframes behind it are marginalised: the live graph stops growing with the dive, and
    re-seeing the landmarks of lap 1 on lap 2 (every pose that saw them marginalised) still corrects the pose as the
    unbounded graph does."""
    m = Mapper(_config("semantic", smoother_window_s=30.0, smoother_batch_keyframes=10, odometry_buffer_s=10.0))
    sizes: list[tuple[int, int, int]] = []  # (keyframes, live variables, live factors) after each new keyframe

    def note(mapper: Mapper) -> None:
        if not sizes or len(mapper.keyframes) > sizes[-1][0]:
            sizes.append((len(mapper.keyframes), *mapper.graph_size()))

    out = _run(m, dive.messages(), on_message=note)
    assert m.counters["keyframes_marginalised"] > len(m.keyframes) // 2
    n = len(sizes)
    mid = max(v for k, v, f in sizes[n // 3 : 2 * n // 3])
    late = max(v for k, v, f in sizes[2 * n // 3 :])
    assert late <= mid + len(m.table.landmarks), (mid, late)  # flat: not growing with the keyframes
    assert max(v for _, v, _ in sizes) < 0.5 * len(m.keyframes)
    assert max(f for _, _, f in sizes) < 0.5 * sizes[-1][0] * 3  # ~3 factors per live keyframe, not per keyframe
    _, _, unbounded = semantic_run
    r = _evaluate(dive, m, out)
    assert m.counters["loop_closures"] > 0
    assert r["lap2_corrected"] < 0.75 * r["lap2_odometry"], r
    assert r["lap2_corrected"] < 1.5 * unbounded["lap2_corrected"] + 0.05, (r, unbounded)
    assert r["smoothed"] < 0.8 * r["odometry"], r  # the frozen poses included
    assert r["landmarks"] == unbounded["landmarks"], (r, unbounded)


def _landmark_and_copy(method: str, offset: np.ndarray, copy_emb: np.ndarray, **assoc):
    """A still vehicle that confirmed a landmark of ``obj`` (3 observations, embedding e), then a tentative copy at
    ``obj + offset`` (3 observations on the same keyframes, embedding ``copy_emb``) that has earned promotion."""
    cfg = _config(method)
    cfg.association = dataclasses.replace(cfg.association, promote_min_baseline_m=0.0, **assoc)
    m = Mapper(cfg)
    odo, pose = _still_odometry(200)
    obj = pose.transformFrom(np.array([5.0, 0.5, 0.5]))
    e = np.zeros(8)
    e[0] = 1.0
    frames = [_object_frame((10 + 10 * i) * 50_000_000, pose, obj, e, truth_id=0) for i in range(3)]
    _run(m, _merge(odo[:100], frames))
    (a,) = m.table.landmarks.values()
    assert not a.tentative
    p = obj + offset
    copy = m.table.create(a.last_ns, p, np.eye(3) * 0.03**2)
    for kf in (1, 2, 3):
        copy.observe(a.last_ns, kf, (copy_emb / np.linalg.norm(copy_emb)).reshape(1, -1), "pa", 1, 0)
        copy.pending.append(PendingObservation(kf, m.keyframes[kf].odom.pose.transformTo(p), np.eye(3) * 0.05**2))
    m._promote_or_merge(copy)
    _run(m, odo[100:])  # the next keyframe's update carries the staged factors
    return m, a


def _factors_on(m: Mapper, lm_id: int) -> int:
    g = m.isam.getFactorsUnsafe()
    return sum(
        1 for i in range(g.size()) if isinstance(g.at(i), gtsam.BearingRangeFactor3D) and L(lm_id) in g.at(i).keys()
    )


def test_a_tentative_copy_of_a_landmark_joins_it_at_promotion():
    """Hand-worked: the copy lies 0.1 m from the landmark (the landmark fused 3 observations of 0.05 m sigma plus
    the 0.2 m object extent: ~0.014 m^2 per axis, the copy's ~0.001: d^2 ~ 0.7 < 7.8) and its mean embedding has cosine 0.89 (> 0.8) with the landmark's: associated as a whole, its 3
    observations become factors of the landmark; one landmark with 6 observations, no duplicate."""
    emb = np.zeros(8)
    emb[0], emb[1] = 1.0, 0.5  # cosine 1 / sqrt(1.25) = 0.894
    m, a = _landmark_and_copy("semantic", np.array([0.1, 0.0, 0.0]), emb)
    assert m.counters["merged_on_promotion"] == 1 and m.counters["promoted"] == 1
    assert m.counters["merged_by_place"] == 0  # the appearance test passed
    assert list(m.table.landmarks) == [a.id] and a.count == 6 and a.truth_counts[0] == 6
    assert _factors_on(m, a.id) == 6


def test_a_neighbour_is_promoted_on_its_own_and_a_copy_that_looks_different_joins_by_place():
    """A tentative 1 m away (d^2 ~ 65 > 7.8) is another object, whatever it looks like. One 0.05 m away that looks
    different (cosine 0.45 < 0.8, the object's other side) fails the appearance test but lies within
    object_min_separation_m (0.5 m) and the gate: two objects cannot share a place, it joins (semantic); with the
    separation off it stays apart; +Uncertainty (no appearance) merges it by its gate; with the merge off it is always
    promoted."""
    same = np.zeros(8)
    same[0] = 1.0
    other = np.zeros(8)
    other[0], other[2] = 0.5, 1.0  # cosine 0.447
    m, a = _landmark_and_copy("semantic", np.array([1.0, 0.0, 0.0]), same)
    assert m.counters["merged_on_promotion"] == 0 and len(m.table.promoted()) == 2
    m, a = _landmark_and_copy("semantic", np.array([0.05, 0.0, 0.0]), other)
    assert (m.counters["merged_on_promotion"], m.counters["merged_by_place"]) == (1, 1)
    assert len(m.table.promoted()) == 1 and a.count == 6
    m, a = _landmark_and_copy("semantic", np.array([0.05, 0.0, 0.0]), other, object_min_separation_m=0.0)
    assert m.counters["merged_on_promotion"] == 0 and len(m.table.promoted()) == 2
    m, a = _landmark_and_copy("uncertainty", np.array([0.05, 0.0, 0.0]), other)
    assert m.counters["merged_on_promotion"] == 1 and m.counters["merged_by_place"] == 0
    m, a = _landmark_and_copy("semantic", np.array([0.05, 0.0, 0.0]), same, merge_on_promotion=False)
    assert m.counters["merged_on_promotion"] == 0 and len(m.table.promoted()) == 2
