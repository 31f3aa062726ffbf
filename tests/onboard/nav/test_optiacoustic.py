"""Opti-acoustic geometry against hand-worked cases, the parallax case, and the Jacobian numerically."""

from __future__ import annotations

import math

import numpy as np
import pytest

from onboard.config import CameraConfig, Transform
from onboard.frames import RigidTransform
from onboard.nav.optiacoustic import (
    CameraModel,
    camera_angles,
    camera_ray,
    measurement_covariance,
    pick_return,
    point_and_jacobian,
    point_body,
    ray_at_ranges,
    rho_of_range,
)
from onboard.nav.sonar_image import SonarImage
from onboard.harness.synthetic.nav import synthetic_ping

# camera optical frame looking forward from the nose: body_R_camera = Rz(90) Rx(90)
BODY_T_CAMERA = RigidTransform.from_config(Transform(x=0.2, roll_deg=90.0, yaw_deg=90.0))


def sonar_T_camera(body_T_sonar: RigidTransform) -> RigidTransform:
    return body_T_sonar.inverse() @ BODY_T_CAMERA


def test_camera_mount_axes():
    # camera z (optical axis) = body x (forward), camera x (image right) = body y (starboard), camera y = body z
    np.testing.assert_allclose(BODY_T_CAMERA.R @ [0, 0, 1], [1, 0, 0], atol=1e-12)
    np.testing.assert_allclose(BODY_T_CAMERA.R @ [1, 0, 0], [0, 1, 0], atol=1e-12)
    np.testing.assert_allclose(BODY_T_CAMERA.R @ [0, 1, 0], [0, 0, 1], atol=1e-12)


def test_undistorted_bearing_uses_the_pinhole_not_the_linear_fov_map():
    """u = cx + fx tan(20 deg) = 320 + 381.4 * 0.36397 = 458.82 px on an undistorted camera gives 20 deg.
    The authors' linear map would give (458.82 / 640) * 80 - 40 = 17.35 deg."""
    cam = CameraModel.from_config(CameraConfig(distortion=[0.0] * 5))
    u = 320.0 + 381.4 * math.tan(math.radians(20.0))
    ((x_n, y_n),) = cam.undistort(np.array([u]), np.array([240.0]))
    theta, phi = camera_angles(x_n, y_n)
    assert math.degrees(theta) == pytest.approx(20.0, abs=1e-9)
    assert phi == pytest.approx(0.0, abs=1e-12)
    assert (u / 640.0) * 80.0 - 40.0 == pytest.approx(17.35, abs=0.01)


def test_distortion_is_removed():
    """Project a known ray with the configured distortion (cv2.projectPoints), undistort it back."""
    import cv2

    cfg = CameraConfig()
    cam = CameraModel.from_config(cfg)
    ray = np.array([[math.tan(0.5), math.tan(-0.3), 1.0]])
    uv, _ = cv2.projectPoints(ray, np.zeros(3), np.zeros(3), cam.K, cam.distortion)
    ((x_n, y_n),) = cam.undistort(uv[:, 0, 0], uv[:, 0, 1])
    assert camera_angles(x_n, y_n) == pytest.approx((0.5, -0.3), abs=1e-9)
    naive = math.atan((uv[0, 0, 0] - cfg.cx) / cfg.fx)
    assert abs(naive - 0.5) > 0.005  # ignoring the (mild) configured distortion would be off by ~0.4 deg


def test_scaled_intrinsics():
    cam = CameraModel.from_config(CameraConfig()).scaled_to(320, 240)
    assert cam.K[0, 0] == pytest.approx(381.4 / 2) and cam.K[1, 2] == pytest.approx(120.0)


def test_object_straight_ahead_colocated():
    """Sonar at the camera centre, object on the optical axis at 3 m: body point (0.2 + 3, 0, 0).
    The Jacobian columns are rho * (body y), rho * (body z), body x, so Sigma = diag(sr^2, (3 st)^2, (3 sp)^2)."""
    body_T_sonar = RigidTransform.from_config(Transform(x=0.2))
    p, J = point_and_jacobian(0.0, 0.0, 3.0, BODY_T_CAMERA, sonar_T_camera(body_T_sonar))
    np.testing.assert_allclose(p, [3.2, 0.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(J, [[0, 0, 1], [3, 0, 0], [0, 3, 0]], atol=1e-12)
    C = measurement_covariance(J, 0.01, 0.02, 0.1)
    np.testing.assert_allclose(np.diag(C), [0.01, 0.0009, 0.0036], atol=1e-15)


def test_offset_bearing_colocated():
    """Bearing 20 deg, elevation 0, range 4 m: camera point 4 (sin 20, 0, cos 20) = (1.3681, 0, 3.7588), i.e.
    body (0.2 + 3.7588, 1.3681, 0); the sonar sees it on its 20 deg starboard beam."""
    body_T_sonar = RigidTransform.from_config(Transform(x=0.2))
    th = math.radians(20.0)
    p = point_body(th, 0.0, 4.0, BODY_T_CAMERA, sonar_T_camera(body_T_sonar))
    np.testing.assert_allclose(p, [0.2 + 4 * math.cos(th), 4 * math.sin(th), 0.0], atol=1e-12)
    np.testing.assert_allclose(p, [3.95877, 1.36808, 0.0], atol=1e-5)
    ray = ray_at_ranges(camera_ray(th, 0.0), sonar_T_camera(body_T_sonar), np.array([4.0]))
    assert math.degrees(ray.bearing_rad[0]) == pytest.approx(20.0, abs=1e-9)


def test_elevation_is_the_camera_y_z_projection():
    """phi = atan(y_n): ray (0, tan 10 deg, 1) points 10 deg below the optical axis (body +z is down)."""
    d = camera_ray(0.0, math.radians(10.0))
    body = BODY_T_CAMERA.R @ d
    assert math.degrees(math.atan2(body[2], body[0])) == pytest.approx(10.0, abs=1e-9)


def test_parallax_with_an_offset_sonar():
    """Sonar 0.5 m to port of the camera (body (0.2, -0.5, 0)), object 3 m straight ahead of the camera at
    body (3.2, 0, 0). In the sonar frame it is at (3.0, 0.5, 0): range sqrt(9.25) = 3.0414 m, bearing
    atan2(0.5, 3.0) = 9.46 deg starboard. Ray/sphere: a = (1, 0, 0), b = (0, 0.5, 0), a.b = 0, so
    rho = sqrt(r^2 - 0.25) = 3.0 at r = 3.0414."""
    body_T_sonar = RigidTransform.from_config(Transform(x=0.2, y=-0.5))
    s_T_c = sonar_T_camera(body_T_sonar)
    d = camera_ray(0.0, 0.0)
    assert rho_of_range(d, s_T_c, math.sqrt(9.25)) == pytest.approx(3.0, abs=1e-12)
    ray = ray_at_ranges(d, s_T_c, np.array([1.0, math.sqrt(9.25), 10.0]))
    np.testing.assert_allclose(
        np.degrees(ray.bearing_rad), [np.degrees(np.arctan2(0.5, math.sqrt(0.75))), 9.4623, 2.8660], atol=1e-3
    )

    # the ping: the object's return on the 9.46 deg beam at 3.0414 m (row 304, centre 3.045 m), and a decoy on
    # the 0 deg beam at 3.0 m (what a method ignoring the parallax would read)
    ping = synthetic_ping(
        0,
        n_ranges=1000,
        range_resolution_m=0.01,
        targets=((math.sqrt(9.25), math.radians(9.46), 0.9), (3.005, 0.0, 1.0)),
    )
    img = SonarImage.from_msg(ping)
    rows = np.arange(50, 1000)
    ret, reason = pick_return(
        img,
        ray_at_ranges(d, s_T_c, (rows + 0.5) * 0.01),
        rows,
        threshold=0.35,
        mode="max",
        vertical_aperture_rad=math.radians(20.0),
    )
    assert reason == "" and ret.range_m == pytest.approx(3.045)
    p = point_body(0.0, 0.0, ret.range_m, BODY_T_CAMERA, s_T_c)
    np.testing.assert_allclose(p, [3.2, 0.0, 0.0], atol=0.005)  # 1 cm range bin -> < 5 mm along the ray


def test_first_versus_max_pick_and_range_window():
    body_T_sonar = RigidTransform.from_config(Transform(x=0.2))
    s_T_c = sonar_T_camera(body_T_sonar)
    d = camera_ray(0.0, 0.0)
    ping = synthetic_ping(0, n_ranges=800, targets=((0.305, 0.0, 1.0), (2.005, 0.0, 0.5), (5.005, 0.0, 0.9)))
    img = SonarImage.from_msg(ping)

    def pick(mode, lo, hi):
        rows = np.arange(int(lo / 0.01), int(hi / 0.01) + 1)
        return pick_return(
            img,
            ray_at_ranges(d, s_T_c, (rows + 0.5) * 0.01),
            rows,
            threshold=0.35,
            mode=mode,
            vertical_aperture_rad=None,
        )[0]

    # (bin centres: row i stands for (i + 0.5) cm)
    assert pick("max", 0.5, 7.9).range_m == pytest.approx(5.005)  # the 0.3 m ringdown is outside the window
    assert pick("first", 0.5, 7.9).range_m == pytest.approx(2.005)
    assert pick("max", 0.1, 7.9).range_m == pytest.approx(0.305)
    assert pick("max", 0.5, 4.0).range_m == pytest.approx(2.005)


def test_outside_vertical_aperture_and_no_return():
    body_T_sonar = RigidTransform.from_config(Transform(x=0.25, z=-0.1))
    s_T_c = sonar_T_camera(body_T_sonar)
    img = SonarImage.from_msg(synthetic_ping(0, n_ranges=600, targets=((3.0, 0.0, 1.0),)))
    rows = np.arange(50, 600)
    steep = camera_ray(0.0, math.radians(25.0))  # 25 deg down: outside a 20 deg vertical fan
    ret, reason = pick_return(
        img,
        ray_at_ranges(steep, s_T_c, (rows + 0.5) * 0.01),
        rows,
        threshold=0.35,
        mode="max",
        vertical_aperture_rad=math.radians(20.0),
    )
    assert ret is None and reason == "outside the sonar field of view"
    level = camera_ray(math.radians(30.0), 0.0)  # no target on that beam
    ret, reason = pick_return(
        img,
        ray_at_ranges(level, s_T_c, (rows + 0.5) * 0.01),
        rows,
        threshold=0.35,
        mode="max",
        vertical_aperture_rad=math.radians(20.0),
    )
    assert ret is None and reason == "no return above threshold"


@pytest.mark.parametrize("theta,phi,r", [(0.0, 0.0, 3.0), (0.4, -0.2, 2.5), (-0.6, 0.3, 7.0), (0.1, 0.05, 0.8)])
def test_jacobian_matches_numerical_differentiation(theta, phi, r):
    # a general mount: sonar rotated and offset from the camera
    body_T_sonar = RigidTransform.from_config(
        Transform(x=0.3, y=-0.15, z=-0.12, roll_deg=3.0, pitch_deg=-8.0, yaw_deg=5.0)
    )
    s_T_c = sonar_T_camera(body_T_sonar)
    _, J = point_and_jacobian(theta, phi, r, BODY_T_CAMERA, s_T_c)
    eps = 1e-6
    num = np.zeros((3, 3))
    z = np.array([theta, phi, r])
    for k in range(3):
        dz = np.zeros(3)
        dz[k] = eps
        num[:, k] = (point_body(*(z + dz), BODY_T_CAMERA, s_T_c) - point_body(*(z - dz), BODY_T_CAMERA, s_T_c)) / (
            2 * eps
        )
    np.testing.assert_allclose(J, num, atol=1e-7)


def test_covariance_matches_monte_carlo():
    body_T_sonar = RigidTransform.from_config(Transform(x=0.25, y=-0.3, z=-0.1))
    s_T_c = sonar_T_camera(body_T_sonar)
    z0, sig = np.array([0.3, -0.1, 4.0]), np.array([math.radians(1.0), math.radians(1.0), 0.1])
    _, J = point_and_jacobian(*z0, BODY_T_CAMERA, s_T_c)
    C = measurement_covariance(J, *sig)
    rng = np.random.default_rng(0)
    pts = np.array([point_body(*(z0 + rng.normal(0, sig)), BODY_T_CAMERA, s_T_c) for _ in range(4000)])
    # whitened by the propagated covariance, the sample covariance is the identity (4000 samples: +-0.05)
    L = np.linalg.cholesky(C)
    white = np.linalg.solve(L, (pts - pts.mean(axis=0)).T)
    np.testing.assert_allclose(np.cov(white), np.eye(3), atol=0.08)


def test_contrast_pick_prefers_the_object_over_a_stronger_seabed_row():
    """A seabed row at 2.5 m bright in every beam (0.9) and an object at 4.0 m on the boresight beam (0.6):
    'max' takes the seabed; 'contrast' takes the object (row medians 0.9 and 0: contrasts 0 and 0.6)."""
    body_T_sonar = RigidTransform.from_config(Transform(x=0.2))
    s_T_c = sonar_T_camera(body_T_sonar)
    bearings = np.linspace(math.radians(-65.0), math.radians(65.0), 256)
    floor = tuple((2.505, float(b), 0.9) for b in bearings)
    img = SonarImage.from_msg(synthetic_ping(0, n_ranges=800, targets=floor + ((4.005, 0.0, 0.6),)))
    rows = np.arange(50, 800)
    ray = ray_at_ranges(camera_ray(0.0, 0.0), s_T_c, (rows + 0.5) * 0.01)

    def pick(mode, **kw):
        return pick_return(img, ray, rows, threshold=0.35, mode=mode, vertical_aperture_rad=None, **kw)[0]

    assert pick("max").range_m == pytest.approx(2.505)
    assert pick("contrast").range_m == pytest.approx(4.005)
    assert pick("contrast", min_contrast=0.7) is None  # 0.6 above its row's median is not enough
    near = (rows + 0.5) * 0.01 <= 3.0  # rows allowed (e.g. above the seabed)
    assert pick("max", allowed=near).range_m == pytest.approx(2.505)
    assert pick("contrast", allowed=near, min_contrast=0.05) is None  # the seabed row has no contrast
    ret, reason = pick_return(
        img, ray, rows, threshold=0.35, mode="max", vertical_aperture_rad=None, allowed=np.zeros(rows.size, bool)
    )
    assert ret is None and reason == "outside the sonar field of view"
