"""The fusion component: pairing by stamp, ranging along the camera ray, counting what could not be ranged."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from onboard.bus import types as msgs
from onboard.bus.masks import rle_encode
from onboard.config import OasisConfig, from_dict
from onboard.frames import RigidTransform
from onboard.nav.fusion import FusionComponent
from onboard.harness.synthetic.nav import synthetic_ping
from onboard.runtime import HEALTH_DEGRADED, HEALTH_OK, LockstepPipeline

S = 1_000_000_000


def observation(
    u: float,
    v: float,
    index: int = 0,
    truth_id: int = 7,
    class_id: int = 2,
    bbox: tuple[int, int, int, int] | None = None,
) -> object:
    """An observation at pixel (u, v); without ``bbox`` a point target (zero-width box: nothing between its near face
    and its centre, as the synthetic ping's point targets)."""
    emb = np.linspace(-1, 1, 8).astype(np.float32)
    emb /= np.linalg.norm(emb)
    x, y, w, h = bbox if bbox is not None else (int(u), int(v), 0, 0)
    return msgs.ObjectObservation(
        index=index,
        truth_id=truth_id,
        class_id=class_id,
        class_name="tyre",
        centroid_u=u,
        centroid_v=v,
        bbox_x=x,
        bbox_y=y,
        bbox_width=w,
        bbox_height=h,
        area_px=400,
        score=0.9,
        mask_width=0,
        mask_height=0,
        mask_rle=msgs.u32([]),
        embedding_kind="pa",
        embedding_rows=1,
        embedding=emb,
    )


def frame(stamp_ns: int, *objects, width: int = 640, height: int = 480) -> object:
    return msgs.ObjectObservations(
        header=msgs.header(stamp_ns, "camera"), image_width=width, image_height=height, objects=list(objects)
    )


def project(cfg: OasisConfig, p_body: np.ndarray, scale: float = 1.0) -> tuple[float, float]:
    """Distorted pixel of a body-frame point (what the camera driver would capture)."""
    b_T_c = RigidTransform.from_config(cfg.frames.body_T_camera)
    p_c = b_T_c.inverse().apply(p_body)
    c = cfg.camera
    K = np.array([[c.fx, 0, c.cx], [0, c.fy, c.cy], [0, 0, 1.0]]) * np.array([[scale], [scale], [1.0]])
    uv, _ = cv2.projectPoints(p_c.reshape(1, 3), np.zeros(3), np.zeros(3), K, np.asarray(c.distortion))
    return float(uv[0, 0, 0]), float(uv[0, 0, 1])


def sonar_polar(cfg: OasisConfig, p_body: np.ndarray) -> tuple[float, float]:
    """(range, bearing) of a body-frame point as the sonar sees it."""
    p_s = RigidTransform.from_config(cfg.frames.body_T_sonar).inverse().apply(p_body)
    return float(np.linalg.norm(p_s)), math.atan2(p_s[1], p_s[0])


def ping_with(cfg: OasisConfig, stamp_ns: int, *points: np.ndarray, value: float = 0.9) -> object:
    return synthetic_ping(
        stamp_ns, n_ranges=1500, range_resolution_m=0.01, targets=tuple((*sonar_polar(cfg, p), value) for p in points)
    )


def test_object_is_localised_in_the_body_frame():
    """Default mounts (camera 0.2 m forward; sonar 0.25 m forward, 0.1 m up) and the default distortion: an
    object at body (4.0, 0.8, 0.3) is found within the range-bin quantisation, with its ids carried through."""
    cfg = OasisConfig()
    fusion = FusionComponent(cfg)
    truth = np.array([4.0, 0.8, 0.3])
    u, v = project(cfg, truth)
    assert fusion.handle("sonar/ping", ping_with(cfg, 10 * S + 20_000_000, truth)) == []
    out = fusion.handle("perception/objects", frame(10 * S, observation(u, v)))
    ((name, m),) = out
    assert name == "perception/measurements"
    assert m.header.frame_id == "body" and msgs.stamp_ns(m) == 10 * S
    assert m.sonar_stamp_ns == 10 * S + 20_000_000 and m.unranged_count == 0
    (meas,) = m.measurements
    p = np.array([meas.point_body.x, meas.point_body.y, meas.point_body.z])
    np.testing.assert_allclose(p, truth, atol=0.01)
    assert meas.range_m == pytest.approx(sonar_polar(cfg, truth)[0], abs=0.006)
    # bearing/elevation are the camera angles of the undistorted ray: atan(x/z), atan(y/z) in the camera frame
    p_c = RigidTransform.from_config(cfg.frames.body_T_camera).inverse().apply(truth)
    assert meas.bearing_rad == pytest.approx(math.atan(p_c[0] / p_c[2]), abs=1e-6)
    assert meas.elevation_rad == pytest.approx(math.atan(p_c[1] / p_c[2]), abs=1e-6)
    C = np.asarray(meas.covariance_body).reshape(3, 3)
    assert np.linalg.eigvalsh(C).min() > 0
    assert (meas.truth_id, meas.class_id, meas.observation_index, meas.embedding_kind) == (7, 2, 0, "pa")
    assert np.asarray(meas.embedding).shape == (8,)
    assert fusion.stats.measured == 1 and fusion.health_status()[0] == HEALTH_OK


def test_nearest_ping_in_time_waits_for_a_later_one():
    cfg = OasisConfig()
    fusion = FusionComponent(cfg)
    truth = np.array([3.0, -0.5, 0.0])
    u, v = project(cfg, truth)
    fusion.handle("sonar/ping", ping_with(cfg, 10 * S - 100_000_000, truth))
    # every buffered ping is older than the image: a nearer one may still come
    assert fusion.handle("perception/objects", frame(10 * S, observation(u, v))) == []
    out = fusion.handle("sonar/ping", ping_with(cfg, 10 * S + 40_000_000, truth))
    ((_, m),) = out
    assert m.sonar_stamp_ns == 10 * S + 40_000_000 and len(m.measurements) == 1


def test_frame_without_ping_within_skew_is_unpaired():
    cfg = OasisConfig()  # max_skew_s 0.15
    fusion = FusionComponent(cfg)
    u, v = project(cfg, np.array([3.0, 0.0, 0.0]))
    fusion.handle("sonar/ping", ping_with(cfg, 10 * S - 300_000_000, np.array([3.0, 0.0, 0.0])))
    assert fusion.handle("perception/objects", frame(10 * S, observation(u, v), observation(u + 5, v, index=1))) == []
    ((_, m),) = fusion.tick(10 * S + 200_000_000)  # stream time past image + skew
    assert m.sonar_stamp_ns == 0 and m.unranged_count == 2 and m.measurements == []
    assert fusion.stats.unpaired_frames == 1 and fusion.stats.unranged == 2


def test_no_return_and_outside_aperture_are_counted():
    cfg = OasisConfig()
    fusion = FusionComponent(cfg)
    far_side = np.array([3.0, -1.5, 0.0])
    u1, v1 = project(cfg, far_side)  # no target on its beam
    high = np.array([2.0, 0.0, -1.2])  # 31 deg up: outside the 20 deg vertical aperture
    u2, v2 = project(cfg, high)
    fusion.handle("sonar/ping", ping_with(cfg, 10 * S, np.array([3.0, 1.0, 0.0]), high))
    ((_, m),) = fusion.handle("perception/objects", frame(10 * S, observation(u1, v1), observation(u2, v2, index=1)))
    assert m.unranged_count == 2 and m.measurements == []
    assert fusion.stats.no_return == 1 and fusion.stats.outside_fov == 1


def test_max_versus_first_return():
    truth = np.array([5.0, 0.0, 0.0])
    near = np.array([2.5, 0.0, 0.0])  # a weaker return nearer on the same ray (e.g. a fish)
    results = {}
    for pick in ("max", "first"):
        cfg = from_dict({"fusion": {"range_pick": pick}})
        fusion = FusionComponent(cfg)
        u, v = project(cfg, truth)
        r1, b1 = sonar_polar(cfg, truth)
        r2, b2 = sonar_polar(cfg, near)
        fusion.handle("sonar/ping", synthetic_ping(10 * S, n_ranges=1500, targets=((r1, b1, 1.0), (r2, b2, 0.5))))
        ((_, m),) = fusion.handle("perception/objects", frame(10 * S, observation(u, v)))
        results[pick] = m.measurements[0].range_m
    assert results["max"] == pytest.approx(sonar_polar(OasisConfig(), truth)[0], abs=0.006)
    assert results["first"] == pytest.approx(sonar_polar(OasisConfig(), near)[0], abs=0.006)


def test_bad_ping_is_counted_and_objects_unranged():
    cfg = OasisConfig()
    fusion = FusionComponent(cfg)
    ping = synthetic_ping(10 * S, n_ranges=100)
    ping.n_ranges = 99  # sizes no longer add up
    fusion.handle("sonar/ping", ping)
    ((_, m),) = fusion.handle("perception/objects", frame(10 * S, observation(320.0, 240.0)))
    assert m.unranged_count == 1 and fusion.stats.bad_pings == 1


def test_observations_on_a_resized_image_scale_the_intrinsics():
    cfg = OasisConfig()
    fusion = FusionComponent(cfg)
    truth = np.array([4.0, 0.8, 0.3])
    u, v = project(cfg, truth, scale=0.5)  # perception ran on a 320x240 copy
    fusion.handle("sonar/ping", ping_with(cfg, 10 * S, truth))
    ((_, m),) = fusion.handle("perception/objects", frame(10 * S, observation(u, v), width=320, height=240))
    p = m.measurements[0].point_body
    np.testing.assert_allclose([p.x, p.y, p.z], truth, atol=0.01)


def test_health_degrades_without_pings():
    fusion = FusionComponent(OasisConfig())
    for k in range(6):
        fusion.handle("perception/objects", frame(k * S, observation(320.0, 240.0)))
    fusion.tick(10 * S)
    state, text = fusion.health_status()
    assert state == HEALTH_DEGRADED and "pings" in text
    assert fusion.stats.unpaired_frames == 6


def test_pending_frames_are_bounded():
    cfg = from_dict({"fusion": {"max_pending_frames": 2}})
    fusion = FusionComponent(cfg)
    outs = []
    for k in range(5):  # no pings, stream time never passes the skew: frames would wait forever
        outs += fusion.handle("perception/objects", frame(10 * S + k * 10_000_000, observation(320.0, 240.0)))
    assert len(outs) == 3 and fusion.stats.resolved_early == 3


def test_runs_in_the_lockstep_pipeline():
    """Perception output stamped at image time arrives before the next pings; the pipeline still pairs it."""
    cfg = OasisConfig()
    truth = np.array([3.5, 0.4, 0.2])
    u, v = project(cfg, truth)
    messages = []
    for k in range(20):  # pings at 15 Hz
        t = 10 * S + k * 66_666_667
        messages.append(("sonar/ping", t, ping_with(cfg, t, truth)))
    for k in range(3):  # frames at 2 Hz
        t = 10 * S + 100_000_000 + k * 500_000_000
        messages.append(("perception/objects", t, frame(t, observation(u, v))))
    messages.sort(key=lambda m: m[1])
    got = []
    pipe = LockstepPipeline([FusionComponent(cfg)])
    pipe.taps.append(lambda stream, stamp, msg: got.append(msg) if stream == "perception/measurements" else None)
    pipe.run(messages)
    assert len(got) == 3
    for m in got:
        assert abs(m.sonar_stamp_ns - msgs.stamp_ns(m)) <= 33_333_334  # the nearest of 15 Hz pings
        p = m.measurements[0].point_body
        np.testing.assert_allclose([p.x, p.y, p.z], truth, atol=0.01)


def dvl(stamp_ns: int, altitude_m: float, valid: bool = True) -> object:
    return msgs.DvlVelocity(
        header=msgs.header(stamp_ns, "body"),
        velocity=msgs.vector3((0.3, 0.0, 0.0)),
        covariance=msgs.f64(np.eye(3) * 1e-4, 9),
        valid=valid,
        figure_of_merit_mps=0.001,
        altitude_m=float(altitude_m),
        source="test",
    )


def test_returns_that_would_put_the_object_below_the_seabed_are_ignored():
    """Object at body (4, 0, 0.5) on a seabed 0.6 m below the body origin (DVL at z 0.15, altitude 0.45). A stronger
    ghost lies on the same camera ray twice as far (body (7.8, 0, 1.0): z 1.0 > 0.6 + 0.3 margin). Without an altitude the ghost
    wins; with a fresh one it is excluded and the object is ranged; an altitude older than altitude_max_age_s
    (2 s) is not used."""
    cfg = OasisConfig()
    camera = np.array([cfg.frames.body_T_camera.x, cfg.frames.body_T_camera.y, cfg.frames.body_T_camera.z])
    obj = np.array([4.0, 0.0, 0.5])
    ghost = camera + 2.0 * (obj - camera)
    u, v = project(cfg, obj)

    def measured(altitude_stamp_ns: int | None) -> np.ndarray:
        fusion = FusionComponent(cfg)
        if altitude_stamp_ns is not None:
            fusion.handle("dvl/velocity", dvl(altitude_stamp_ns, 0.6 - cfg.frames.body_T_dvl.z))
        fusion.handle(
            "sonar/ping",
            synthetic_ping(
                10 * S,
                n_ranges=1500,
                range_resolution_m=0.01,
                targets=((*sonar_polar(cfg, obj), 0.5), (*sonar_polar(cfg, ghost), 0.9)),
            ),
        )
        ((_, m),) = fusion.handle("perception/objects", frame(10 * S, observation(u, v)))
        p = m.measurements[0].point_body
        return np.array([p.x, p.y, p.z])

    np.testing.assert_allclose(measured(None), ghost, atol=0.02)
    np.testing.assert_allclose(measured(10 * S - 100_000_000), obj, atol=0.02)
    np.testing.assert_allclose(measured(10 * S - 3 * S), ghost, atol=0.02)  # stale altitude: no seabed check


def sphere_view(cfg: OasisConfig, centre: np.ndarray, radius: float) -> tuple[object, list[np.ndarray]]:
    """The camera's view of a sphere at body ``centre``: an observation whose mask is every pixel whose ray meets the
    sphere (centroid = the mask's), and the body-frame points where those rays first meet it (what the sonar sees)."""
    c = cfg.camera
    b_T_c = RigidTransform.from_config(cfg.frames.body_T_camera)
    o = b_T_c.inverse().apply(centre)
    us, vs = np.meshgrid(np.arange(c.width) + 0.5, np.arange(c.height) + 0.5)
    pts = np.stack([us.ravel(), vs.ravel()], axis=-1).reshape(-1, 1, 2)
    K = np.array([[c.fx, 0, c.cx], [0, c.fy, c.cy], [0, 0, 1.0]])
    xy = cv2.undistortPoints(pts, K, np.asarray(c.distortion)).reshape(-1, 2)
    d = np.column_stack([xy, np.ones(len(xy))])
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    b = d @ o
    disc = b * b - o @ o + radius**2
    hit = disc > 0
    mask = hit.reshape(c.height, c.width)
    t = b[hit] - np.sqrt(disc[hit])
    surface = [b_T_c.apply(p) for p in (d[hit] * t[:, None])[:: max(1, int(hit.sum()) // 400)]]
    ys, xs = np.nonzero(mask)
    obs = observation(float(xs.mean() + 0.5), float(ys.mean() + 0.5))
    obs = msgs.ObjectObservation(
        **{
            **{f: getattr(obs, f) for f in obs.__dataclass_fields__},
            "mask_width": c.width,
            "mask_height": c.height,
            "mask_rle": msgs.u32(rle_encode(mask)),
            "bbox_x": int(xs.min()),
            "bbox_y": int(ys.min()),
            "area_px": int(mask.sum()),
            "bbox_width": int(xs.max() - xs.min() + 1),
            "bbox_height": int(ys.max() - ys.min() + 1),
        }
    )
    return obs, surface


def test_the_median_range_over_the_mask_ignores_a_stronger_echo_behind_the_object():
    """A sphere of radius 0.3 m centred 4 m ahead; on the centroid's beam a wall 2.5 m behind it echoes stronger than
    the sphere. The centroid ray alone ranges the wall (the old pick: 2.5 m long); the median over the rays through
    the mask ranges the sphere's surface, whose points lie between d - R and d from the sensors: the fused point is
    within R of the centre."""
    centre, radius = np.array([4.0, 0.3, 0.15]), 0.3
    s0 = RigidTransform.from_config(OasisConfig().frames.body_T_sonar).t
    wall = s0 + (centre - s0) * (1.0 + 2.5 / np.linalg.norm(centre - s0))  # on the centre's beam, 2.5 m behind
    results = {}
    for samples in (0, 24):
        cfg = from_dict({"fusion": {"consensus_samples": samples}})
        obs, surface = sphere_view(cfg, centre, radius)
        targets = [(*sonar_polar(cfg, p), 0.7) for p in surface] + [(*sonar_polar(cfg, wall), 1.0)]
        fusion = FusionComponent(cfg)
        fusion.handle(
            "sonar/ping", synthetic_ping(10 * S, n_ranges=1500, range_resolution_m=0.01, targets=tuple(targets))
        )
        ((_, m),) = fusion.handle("perception/objects", frame(10 * S, obs))
        (meas,) = m.measurements
        p = np.array([meas.point_body.x, meas.point_body.y, meas.point_body.z])
        results[samples] = (float(np.linalg.norm(p - centre)),)
    assert results[0][0] > 2.0  # the wall behind, put on the centroid ray
    assert results[24][0] < radius


def test_rays_that_disagree_on_the_range_give_no_measurement():
    """Returns scattered over 2-8 m across the object's beams (clutter, not one object): no measurement, counted."""
    cfg = from_dict({"fusion": {"consensus_samples": 24}})
    obs, surface = sphere_view(cfg, np.array([4.0, 0.0, 0.15]), 0.6)
    rng = np.random.default_rng(3)
    targets = tuple(
        (float(rng.uniform(2.0, 8.0)), sonar_polar(cfg, p)[1], float(rng.uniform(0.5, 1.0))) for p in surface
    )
    fusion = FusionComponent(cfg)
    fusion.handle("sonar/ping", synthetic_ping(10 * S, n_ranges=1500, range_resolution_m=0.01, targets=targets))
    ((_, m),) = fusion.handle("perception/objects", frame(10 * S, obs))
    assert m.measurements == [] and m.unranged_count == 1
    assert fusion.stats.inconsistent_range == 1


def sonar_elevation_deg(cfg: OasisConfig, p_body: np.ndarray) -> float:
    """Elevation (deg, + down) of a body-frame point in the sonar frame (x forward, z down)."""
    p_s = RigidTransform.from_config(cfg.frames.body_T_sonar).inverse().apply(p_body)
    return math.degrees(math.atan2(p_s[2], math.hypot(p_s[0], p_s[1])))


def test_vertical_aperture_factor_reads_returns_beyond_the_nominal_edge():
    """The stated aperture (20 deg here) is the -3 dB width: an object 12-13 deg off the fan's plane is outside it
    (factor 1: outside the fan, no range) but inside 1.5 x its half width (15 deg), where the ping has its echo: the
    range is read there, on the camera's elevation, and the outcome is counted per truth id either way."""
    target = np.array([3.0, 0.3, 0.5])
    elevation = abs(sonar_elevation_deg(OasisConfig(), target))
    assert 10.0 < elevation < 15.0  # the hand-worked premise: between the nominal and the widened half aperture
    results = {}
    for factor in (1.0, 1.5):
        cfg = from_dict({"fusion": {"vertical_aperture_factor": factor}})
        fusion = FusionComponent(cfg)
        u, v = project(cfg, target)
        fusion.handle("sonar/ping", ping_with(cfg, 10 * S, target))
        ((_, m),) = fusion.handle("perception/objects", frame(10 * S, observation(u, v, truth_id=4)))
        results[factor] = (m, fusion)
    m1, f1 = results[1.0]
    assert m1.measurements == [] and f1.stats.outside_fov == 1
    assert f1.truth_outcomes == {(4, "outside_fov"): 1}
    m15, f15 = results[1.5]
    (meas,) = m15.measurements
    np.testing.assert_allclose([meas.point_body.x, meas.point_body.y, meas.point_body.z], target, atol=0.01)
    assert f15.truth_outcomes == {(4, "ranged"): 1}


def test_unpaired_observations_are_counted_per_truth_id():
    cfg = OasisConfig()
    fusion = FusionComponent(cfg)
    u, v = project(cfg, np.array([3.0, 0.0, 0.0]))
    fusion.handle("perception/objects", frame(10 * S, observation(u, v, truth_id=2), observation(u, v, 1, -1)))
    fusion.tick(10 * S + 200_000_000)  # no ping at all within the skew
    assert fusion.truth_outcomes == {(2, "unpaired"): 1, (-1, "unpaired"): 1}
