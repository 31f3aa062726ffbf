"""ORB visual odometry (onboard/nav/visual_odometry.py) on rendered synthetic scenes with known motion."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from onboard.config import VisualOdometryConfig
from onboard.frames import RigidTransform, rot_from_rpy
from onboard.nav.visual_odometry import (
    LOST,
    STATIC,
    TRACKED,
    CameraIntrinsics,
    OrbVisualOdometry,
    distance_from_positions,
    distance_from_velocities,
)

W, H = 640, 480
K = np.array([[380.0, 0.0, 320.0], [0.0, 380.0, 240.0], [0.0, 0.0, 1.0]])
INTR = CameraIntrinsics(K, np.zeros(5), W, H)
TEX_M = 20.0  # the texture covers TEX_M x TEX_M metres of each surface
FLOOR_Y, BACK_Z = 0.9, 5.0  # metres: the floor below and the back wall ahead of the first camera
STRIP_M, STRIP_Z = 0.4, (2.0, 2.8, 3.6)  # slabs 0.4 m wide at three depths (m) in front of the back wall


def texture(seed: int) -> np.ndarray:
    """Multi-scale random grey texture (blobs of 3-50 cm, like gravel or a weathered floor): distinctive features."""
    rng = np.random.default_rng(seed)
    out = np.zeros((2000, 2000))
    for cells in (40, 120, 400):
        noise = rng.normal(0.0, 1.0, size=(cells, cells))
        out += cv2.resize(noise, (2000, 2000), interpolation=cv2.INTER_CUBIC) * (400 / cells) ** -0.3
    out = (out - out.mean()) / out.std()
    return np.clip(128 + 45 * out, 0, 255).astype(np.uint8)


def render(world_T_cam: RigidTransform, tex: np.ndarray) -> np.ndarray:
    """A non-planar scene (camera-optical world of the first frame): a floor at y = FLOOR_Y, vertical slabs
    STRIP_M wide at the depths STRIP_Z (by their x), a back wall at z = BACK_Z, all textured, seen by the
    pinhole camera at ``world_T_cam``. (One plane alone would leave the essential matrix ambiguous.)"""
    uu, vv = np.meshgrid(np.arange(W, dtype=float), np.arange(H, dtype=float))
    rays = np.stack([(uu - K[0, 2]) / K[0, 0], (vv - K[1, 2]) / K[1, 1], np.ones_like(uu)], axis=-1)
    d = rays @ world_T_cam.R.T
    c = world_T_cam.t
    best = np.full((H, W), np.inf)
    ua = np.zeros((H, W))
    ub = np.zeros((H, W))
    with np.errstate(divide="ignore", invalid="ignore"):
        candidates = [((FLOOR_Y - c[1]) / d[..., 1], 1, None)]
        candidates += [((z - c[2]) / d[..., 2], 2, k) for k, z in enumerate(STRIP_Z)]
        candidates.append(((BACK_Z - c[2]) / d[..., 2], 2, None))
        for k, (s, axis, strip) in enumerate(candidates):
            p = c + np.where(s > 0, s, np.nan)[..., None] * d
            ok = np.isfinite(s) & (s > 1e-6)
            if strip is not None:
                ok &= np.floor(p[..., 0] / STRIP_M) % len(STRIP_Z) == strip
            ok &= s < best
            best = np.where(ok, s, best)
            a, b = p[..., 0], (p[..., 2] if axis == 1 else p[..., 1]) + 3.0 * k  # each surface its own texture part
            ua, ub = np.where(ok, a, ua), np.where(ok, b, ub)
    n = tex.shape[0]
    mx = ((ua / TEX_M + 0.5) * n).astype(np.float32)
    my = ((ub / TEX_M + 0.5) * n).astype(np.float32)
    return cv2.remap(tex, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_WRAP)


def poses(n: int, step: np.ndarray, yaw_deg: float) -> list[RigidTransform]:
    """Camera poses: a constant step (m, camera-optical world) and a yaw about the camera's y axis per frame."""
    out = []
    for k in range(n):
        R = rot_from_rpy(0.0, math.radians(yaw_deg * k), 0.0)  # rotation about y (optical "down")
        out.append(RigidTransform(R, k * step))
    return out


def settings(**kw: object) -> VisualOdometryConfig:
    return VisualOdometryConfig(**kw)  # type: ignore[arg-type]


def test_recovers_direction_and_scale_of_known_motion() -> None:
    step = np.array([0.12, 0.0, 0.06])
    cams = poses(6, step, 1.5)
    tex = texture(1)
    vo = OrbVisualOdometry(INTR, settings())
    steps = []
    for k, cam in enumerate(cams):
        travelled = None if k == 0 else float(np.linalg.norm(cams[k].t - cams[k - 1].t))
        steps.append(vo.process(10**9 * k // 2, render(cam, tex), travelled))
    assert [s.status for s in steps[1:]] == [TRACKED] * 5
    assert min(s.inliers for s in steps[1:]) >= 100
    est = np.array([s.world_T_body.t for s in steps])
    true = np.array([c.t for c in cams])
    for k in range(1, len(cams)):
        d_est, d_true = est[k] - est[k - 1], true[k] - true[k - 1]
        angle = math.degrees(math.acos(np.clip(d_est @ d_true / np.linalg.norm(d_est) / np.linalg.norm(d_true), -1, 1)))
        assert angle < 5.0, f"step {k}: translation direction off by {angle:.1f} deg"
    path = float(np.linalg.norm(np.diff(true, axis=0), axis=1).sum())
    assert np.linalg.norm(est[-1] - true[-1]) < 0.05 * path
    # the heading change too: 5 x 1.5 deg about the camera's y axis
    yaw = math.degrees(math.atan2(steps[-1].world_T_body.R[0, 2], steps[-1].world_T_body.R[2, 2]))
    assert yaw == pytest.approx(7.5, abs=0.5)


def test_body_pose_through_the_camera_mount() -> None:
    """With a mounted camera the VO reports the body pose: a forward step of the body is a forward step."""
    # camera optical z forward = body x; optical x right = body y; optical y down = body z
    body_R_cam = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
    body_T_cam = RigidTransform(body_R_cam, np.array([0.2, 0.0, 0.0]))
    step = np.array([0.0, 0.0, 0.15])  # forward along the optical axis
    cams = poses(3, step, 0.0)
    tex = texture(2)
    vo = OrbVisualOdometry(INTR, settings(), body_T_cam)
    out = [vo.process(k * 500_000_000, render(c, tex), None if k == 0 else 0.15) for k, c in enumerate(cams)]
    assert all(s.status == TRACKED for s in out[1:])
    p = out[-1].world_T_body.t
    assert p[0] == pytest.approx(0.30, abs=0.02) and abs(p[1]) < 0.02 and abs(p[2]) < 0.02


def test_textureless_sequence_is_declared_lost() -> None:
    rng = np.random.default_rng(3)
    vo = OrbVisualOdometry(INTR, settings())
    out = []
    for k in range(5):
        img = np.clip(100 + rng.normal(0, 2.0, size=(H, W)), 0, 255).astype(np.uint8)  # flat water, sensor noise
        out.append(vo.process(k * 500_000_000, img, None if k == 0 else 0.15))
    assert all(s.status == LOST for s in out[1:])
    assert vo.counters.reinitialisations == 4 and out[-1].segment == 4
    assert np.allclose(out[-1].world_T_body.t, 0.0)  # the pose is held, never moved by a wrong fit


def test_flickering_texture_is_declared_lost() -> None:
    """Illumination patterns that change completely between frames (caustics) leave no consistent features."""
    cams = poses(5, np.array([0.12, 0.0, 0.0]), 0.0)
    vo = OrbVisualOdometry(INTR, settings())
    out = [
        vo.process(k * 500_000_000, render(c, texture(100 + k)), None if k == 0 else 0.12) for k, c in enumerate(cams)
    ]
    assert all(s.status == LOST for s in out[1:])
    assert all(s.cause in ("matches", "inliers", "fit", "rotation") for s in out[1:])


def test_no_baseline_holds_the_pose_and_no_scale_is_lost() -> None:
    tex = texture(4)
    cam = RigidTransform.identity()
    vo = OrbVisualOdometry(INTR, settings())
    vo.process(0, render(cam, tex), None)
    still = vo.process(500_000_000, render(cam, tex), 0.0)
    assert still.status == STATIC and still.tracked and np.allclose(still.world_T_body.t, 0.0)
    assert vo.reference_stamp_ns == 0  # the reference is kept while the vehicle does not move
    unscaled = vo.process(10**9, render(RigidTransform(np.eye(3), np.array([0.1, 0, 0])), tex), None)
    assert unscaled.status == LOST and unscaled.cause == "scale"


def test_distance_from_velocities() -> None:
    t = np.arange(0, 11) * 100_000_000  # 10 Hz
    v = np.tile([0.3, 0.4, 0.0], (11, 1))  # 0.5 m/s
    assert distance_from_velocities(t, v, 150_000_000, 650_000_000, 1.0) == pytest.approx(0.25)
    assert distance_from_velocities(t, v, 0, 2_000_000_000, 1.0) is None  # beyond the samples
    gap = np.delete(t, [4, 5, 6, 7])
    assert distance_from_velocities(gap, v[:7], 200_000_000, 900_000_000, 0.2) is None


def test_distance_from_noisy_fixes() -> None:
    rng = np.random.default_rng(5)
    t = np.arange(0, 30) * 1_000_000_000  # 1 Hz fixes, 0.25 m/s north, 0.15 m noise
    p = np.stack([0.25 * np.arange(30), np.zeros(30), np.zeros(30)], axis=1) + rng.normal(0, 0.15, (30, 3))
    d = distance_from_positions(t, p, 10_000_000_000, 14_000_000_000, 8.0, 2.0)
    assert d == pytest.approx(1.0, abs=0.25)
    assert distance_from_positions(t, p, 40_000_000_000, 41_000_000_000, 8.0, 2.0) is None
