"""Camera: the fast renderer against a brute-force ray cast, ground truth consistent with what is
rendered, deterministic frames, underwater look."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from onboard.harness.sim.camera import fill_holes
from onboard.harness.sim.core import Simulation
from onboard.harness.sim.scenario import load_scenario
from tests.onboard.harness.sim.conftest import SMALL_CAMERA, TINY_CAMERA


@pytest.fixture(scope="module")
def frames(run3_sim):
    sim = run3_sim
    out = []
    for k, t in enumerate(np.linspace(12.0, sim.duration_s - 12, 8)):
        fr = sim.render_frame(float(t), k)
        out.append((float(t), fr, sim.visible_objects(float(t), fr)))
    return sim, out


def test_projected_centres_fall_inside_masks(frames):
    sim, out = frames
    checked = 0
    for t, fr, visible in out:
        h, w = fr.ids.shape
        for v in visible:
            obj = sim.objects[v.id]
            u, vv = v.centre_px
            if not obj.compact or not np.isfinite(u) or v.area < 150:
                continue
            iu, iv = int(round(u)), int(round(vv))
            if not (2 <= iu < w - 2 and 2 <= iv < h - 2):
                continue
            if fr.ids[iv, iu] not in (-1, v.id):  # the centre is hidden behind another object
                continue
            assert v.mask[iv - 1 : iv + 2, iu - 1 : iu + 2].any(), (t, obj.class_name, (u, vv), v.bbox)
            checked += 1
    assert checked >= 8


def test_masks_boxes_and_depth_are_consistent(frames):
    sim, out = frames
    for _t, fr, visible in out:
        assert {v.id for v in visible} <= set(fr.boxes)
        for v in visible:
            assert v.mask.sum() == v.area
            x, y, w, h = v.bbox
            assert v.mask[y : y + h, x : x + w].sum() == v.area
            assert v.mask[y, x : x + w].any() and v.mask[y + h - 1, x : x + w].any()  # the box is tight
            cu, cv = np.nonzero(v.mask)[1].mean(), np.nonzero(v.mask)[0].mean()
            assert (v.centroid_u, v.centroid_v) == pytest.approx((cu, cv))
        assert np.isfinite(fr.depth).all() and (fr.depth > 0).all()


def _reference_pose(sim: Simulation, p: np.ndarray, R: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per-pixel brute force: every pixel's ray against the pool and every primitive (world.cast).

    (object index map with holes filled, range to the first opaque surface, True where that surface is an object)."""
    cam, R_wc = sim.camera.camera_pose(p, R)
    m = sim.camera.model
    rays = m.rays.reshape(-1, 3).T.astype(np.float64)
    dirs = R_wc @ rays
    _t, _n, obj, _refl = sim.world.cast(cam, dirs, include_mesh=True)
    depth, _n, opaque_obj, _r = sim.world.cast(cam, dirs)
    shape = (m.height, m.width)
    return fill_holes(obj.reshape(shape).astype(np.int16)), depth.reshape(shape), (opaque_obj >= 0).reshape(shape)


@pytest.mark.parametrize("name", ["run3", "run5"])
def test_renderer_matches_a_brute_force_ray_cast(name):
    """Culling by projected boxes, half-resolution pool shading and full-resolution objects agree with a
    dense per-pixel cast: same object at (nearly) every pixel, same depth."""
    sim = Simulation(load_scenario(name, TINY_CAMERA))
    T = sim.duration_s
    poses = [sim.traj.at(float(t)) for t in np.linspace(0.1 * T, 0.9 * T, 6)]
    # close up, with objects straddling the camera's near plane: above an object, looking down at it
    for obj in sim.objects[:2]:
        c = np.asarray(obj.position)
        p = np.array([c[0] - 0.6, c[1], c[2] - 0.9])
        poses.append((p, np.eye(3)))
    seen = 0
    for p, R in poses:
        fr = sim.camera.render(p, R, 50.0, 0)
        ref_ids, ref_depth, ref_solid = _reference_pose(sim, p, R)
        agree = (fr.ids == ref_ids).mean()
        assert agree >= 0.995, (name, p, agree)
        assert set(np.unique(ref_ids[ref_ids >= 0])) <= set(np.unique(fr.ids[fr.ids >= 0]))  # nothing culled away
        on_object = ref_solid & (fr.ids == ref_ids)
        rel = np.abs(fr.depth - ref_depth) / ref_depth
        if on_object.any():
            assert np.percentile(rel[on_object], 99) < 1e-4  # objects: cast per pixel, exact
        assert np.percentile(rel, 95) < 0.01  # the pool: interpolated from a 80 x 60 grid at this tiny size
        seen += int((ref_ids >= 0).any())
    assert seen >= 4


def test_pool_depth_at_full_size_matches_the_exact_cast(frames):
    """The pool is shaded on a half-resolution grid: at 640 x 480 its interpolated range is within 0.5 %."""
    sim, out = frames
    m = sim.camera.model
    rays = m.rays.reshape(-1, 3).T.astype(np.float64)
    for t, fr, _visible in out[::3]:
        p, R = sim.traj.at(t)
        cam, R_wc = sim.camera.camera_pose(p, R)
        exact = sim.world.pool_hit(cam, R_wc @ rays).t.reshape(m.height, m.width)
        bg = fr.ids < 0
        rel = np.abs(fr.depth - exact)[bg] / exact[bg]
        assert np.percentile(rel, 99) < 0.005 and np.median(rel) < 5e-4


def test_frames_are_deterministic_and_noise_varies_by_frame(run3):
    sim_a, sim_b = Simulation(run3), Simulation(run3)
    a, b = sim_a.render_frame(30.0, 7), sim_b.render_frame(30.0, 7)
    assert np.array_equal(a.bgr, b.bgr) and np.array_equal(a.ids, b.ids)
    c = sim_a.render_frame(30.0, 8)
    assert not np.array_equal(a.bgr, c.bgr) and np.array_equal(a.ids, c.ids)


@pytest.mark.parametrize("name", ["run3", "run5"])
def test_underwater_colour_balance(name):
    sim = Simulation(load_scenario(name))
    fr = sim.render_frame(0.4 * sim.duration_s, 0)
    b, g, r = (fr.bgr[..., c].astype(float).mean() for c in range(3))
    assert g > r and b > r  # red is absorbed first
    # the distance washes out into the veil: less spatial contrast in every channel far up the image
    far = fr.bgr[:40].reshape(-1, 3).astype(float).std(axis=0)
    near = fr.bgr[-200:].reshape(-1, 3).astype(float).std(axis=0)
    assert far.mean() < near.mean()


def _laplacian_energy(bgr: np.ndarray, where: np.ndarray) -> float:
    lap = cv2.Laplacian(cv2.cvtColor(bgr, cv2.COLOR_BGR2GRAY).astype(np.float32), cv2.CV_32F)
    return float(np.mean(lap[where] ** 2))


def test_forward_scatter_blurs_far_more_than_near():
    plain = ["camera.noise_sigma=0", *SMALL_CAMERA]
    a = Simulation(load_scenario("run3", [*plain, "water.forward_scatter_per_m=0"]))
    b = Simulation(load_scenario("run3", [*plain, "water.forward_scatter_per_m=0.4"]))
    t = 0.3 * a.duration_s
    fa, fb = a.render_frame(t, 0), b.render_frame(t, 0)
    near, far = fa.depth < 3.0, (fa.depth > 6.0) & (fa.depth < 100.0)
    assert near.sum() > 500 and far.sum() > 500
    kept_near = _laplacian_energy(fb.bgr, near) / _laplacian_energy(fa.bgr, near)
    kept_far = _laplacian_energy(fb.bgr, far) / _laplacian_energy(fa.bgr, far)
    assert kept_far < 0.8 * kept_near < 0.8


def test_vignetting_darkens_the_corners_only_as_set():
    flat = ["camera.noise_sigma=0", "water.forward_scatter_per_m=0", *SMALL_CAMERA]
    a = Simulation(load_scenario("run3", [*flat, "camera.vignetting=0"]))
    b = Simulation(load_scenario("run3", [*flat, "camera.vignetting=0.5"]))
    t = 0.3 * a.duration_s
    fa, fb = a.render_frame(t, 0).bgr.astype(float), b.render_frame(t, 0).bgr.astype(float)
    h, w = fa.shape[:2]
    centre = (slice(h // 2 - 10, h // 2 + 10), slice(w // 2 - 10, w // 2 + 10))
    corner = (slice(0, 20), slice(0, 20))
    assert np.abs(fa[centre] - fb[centre]).mean() < 1.0
    assert fb[corner].mean() < 0.9 * fa[corner].mean()
