"""Opti-acoustic geometry: camera bearing/elevation + sonar range -> a 3-D point in the body frame, with covariance.

Angles (camera optical frame: x right, y down, z forward), from the *undistorted* normalised image point
(x_n, y_n) = ((u' - cx)/fx, (v' - cy)/fy) of the centroid:

    bearing   theta = atan(x_n)   angle from the optical axis to the ray's projection on the camera x-z plane,
                                  + toward image right (+x)
    elevation phi   = atan(y_n)   angle from the optical axis to the ray's projection on the camera y-z plane,
                                  + toward image down (+y)

so the ray direction is d = normalize([tan theta, tan phi, 1]). (These are the paper's angles done right:
a pinhole relation, not the linear field-of-view map of the authors' code.)

Parallax. The camera and the sonar are not co-located, so the sonar beam that sees the object depends on
its unknown distance. The point is P_c = rho d on the camera ray; in the sonar frame
P_s(rho) = rho a + b with a = sonar_R_camera d and b = sonar_t_camera (camera centre in the sonar frame).
For every range bin r of the ping we intersect the ray with the sonar's range sphere |P_s| = r:

    rho(r) = -a.b + sqrt((a.b)^2 - |b|^2 + r^2)      (the root in front of the camera)

which gives the sonar bearing atan2(P_s.y, P_s.x) and elevation of the ray point at that range. The ping is
then read along that curve: at each bin, the beam within half its local angular resolution of the
parallax-corrected bearing (Algorithm 1's test, applied where the object would be), and only where the point
lies inside the sonar's vertical aperture. The return (first above tau, the strongest above tau, or the one
standing out most above its range row's median across beams -- the seabed and other extended surfaces fill
whole rows, an object a few beams --, inside [range_min_m, range_max_m]) gives r, hence rho(r) and
P_body = body_T_camera (rho d).

Covariance. z = (theta, phi, r) with independent sigmas (sigma_r also carries the bin quantisation
res^2/12). The Jacobian dP_body/dz is hand-derived:

    u = [tan theta, tan phi, 1], d = u/|u|,  dd/dtheta = (I - d d^T)/|u| [sec^2 theta, 0, 0]^T  (same for phi)
    implicit differentiation of |rho a + b|^2 = r^2:  drho/dr = r / (P_s.a),
                                                      drho/dd = -rho (P_s^T sonar_R_camera) / (P_s.a)
    dP_c/dtheta = d (drho/dd dd/dtheta) + rho dd/dtheta,   dP_c/dr = d drho/dr,   J = body_R_camera [..]

and Sigma_body = J diag(sigma_theta^2, sigma_phi^2, sigma_r^2) J^T. With co-located sensors it reduces to
the spherical case (drho/dr = 1, drho/dd = 0 along the tangent).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from onboard.config import CameraConfig
from onboard.frames import RigidTransform
from onboard.nav.sonar_image import SonarImage

_UNDISTORT_CRITERIA = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 50, 1e-12)


@dataclass(frozen=True)
class CameraModel:
    """Pinhole + plumb-bob (OpenCV k1 k2 p1 p2 k3) camera of a given image size."""

    K: np.ndarray  # 3x3, pixels
    distortion: np.ndarray  # (5,)
    width: int
    height: int

    @staticmethod
    def from_config(cfg: CameraConfig) -> CameraModel:
        K = np.array([[cfg.fx, 0.0, cfg.cx], [0.0, cfg.fy, cfg.cy], [0.0, 0.0, 1.0]])
        return CameraModel(K, np.asarray(cfg.distortion, dtype=float), cfg.width, cfg.height)

    def scaled_to(self, width: int, height: int) -> CameraModel:
        """The same camera for an image resized to ``width x height`` (intrinsics scale, distortion does not)."""
        if (width, height) == (self.width, self.height) or width <= 0 or height <= 0:
            return self
        sx, sy = width / self.width, height / self.height
        K = self.K.copy()
        K[0, :] *= sx
        K[1, :] *= sy
        return CameraModel(K, self.distortion, width, height)

    def undistort(self, u: np.ndarray, v: np.ndarray) -> np.ndarray:
        """Undistorted normalised coordinates (N, 2) of distorted pixels (u right, v down)."""
        pts = np.stack([np.atleast_1d(u), np.atleast_1d(v)], axis=-1).astype(np.float64).reshape(-1, 1, 2)
        out = cv2.undistortPoints(pts, self.K, self.distortion, None, None, None, _UNDISTORT_CRITERIA)
        return out.reshape(-1, 2)


def camera_angles(x_n: float, y_n: float) -> tuple[float, float]:
    """(bearing, elevation) in radians of an undistorted normalised point (see the module docstring)."""
    return math.atan(x_n), math.atan(y_n)


def camera_ray(theta: float, phi: float) -> np.ndarray:
    """Unit ray direction in the camera optical frame for (bearing, elevation)."""
    u = np.array([math.tan(theta), math.tan(phi), 1.0])
    return u / np.linalg.norm(u)


@dataclass(frozen=True)
class RayAtRanges:
    """The camera ray sampled at sonar ranges: where it crosses each range sphere."""

    ranges_m: np.ndarray  # sonar ranges r
    rho_m: np.ndarray  # distance along the camera ray
    bearing_rad: np.ndarray  # sonar-frame azimuth of the point, + starboard
    elevation_rad: np.ndarray  # sonar-frame elevation, + down
    valid: np.ndarray  # the sphere meets the ray in front of the camera


def ray_at_ranges(d_cam: np.ndarray, sonar_T_camera: RigidTransform, ranges_m: np.ndarray) -> RayAtRanges:
    """Intersect the camera ray ``d_cam`` (unit, camera frame) with the sonar range spheres ``ranges_m``."""
    a = sonar_T_camera.R @ d_cam
    b = sonar_T_camera.t
    ab = float(a @ b)
    r = np.asarray(ranges_m, dtype=np.float64)
    disc = ab * ab - float(b @ b) + r * r
    ok = disc > 0
    rho = -ab + np.sqrt(np.where(ok, disc, 0.0))
    ok &= rho > 0
    P = rho[:, None] * a[None, :] + b[None, :]
    bearing = np.arctan2(P[:, 1], P[:, 0])
    elevation = np.arctan2(P[:, 2], np.hypot(P[:, 0], P[:, 1]))
    return RayAtRanges(r, rho, bearing, elevation, ok)


def rho_of_range(d_cam: np.ndarray, sonar_T_camera: RigidTransform, r: float) -> float:
    """Distance along the camera ray to the point at sonar range ``r`` (nan when the sphere misses the ray)."""
    a = sonar_T_camera.R @ d_cam
    b = sonar_T_camera.t
    ab = float(a @ b)
    disc = ab * ab - float(b @ b) + r * r
    if disc <= 0:
        return math.nan
    rho = -ab + math.sqrt(disc)
    return rho if rho > 0 else math.nan


@dataclass(frozen=True)
class SonarReturn:
    row: int
    beam: int
    range_m: float
    intensity: float


def row_background(image: SonarImage, rows: np.ndarray) -> np.ndarray:
    """Median intensity in [0, 1] across all beams of each of ``rows``: the part of a return that every beam
    has at that range. A flat seabed seen by a level sonar returns at one range per elevation whatever the
    bearing, so it fills whole rows; an object returns in a few beams only."""
    return np.median(image.samples[rows].astype(np.float64), axis=1) / image.full_scale


def pick_return(
    image: SonarImage,
    ray: RayAtRanges,
    rows: np.ndarray,
    *,
    threshold: float,
    mode: str,
    vertical_aperture_rad: float | None,
    allowed: np.ndarray | None = None,
    background: np.ndarray | None = None,
    min_contrast: float = 0.0,
) -> tuple[SonarReturn | None, str]:
    """Read the ping along the parallax-corrected ray; returns (return, "") or (None, reason).

    ``rows`` are the image rows (inside the range window) matching ``ray``; ``vertical_aperture_rad`` None
    disables the aperture test; ``allowed`` (bool per row, optional) excludes rows (e.g. ranges that would put the
    point below the seabed). Modes: ``first`` / ``max`` = the first / the strongest return of at least
    ``threshold``; ``contrast`` = among those, the one standing out most above its row's ``background``
    (per row, :func:`row_background`), by at least ``min_contrast``. Reasons: "outside the sonar field of view",
    "no return above threshold".
    """
    beams = image.beams_of_bearings(ray.bearing_rad)
    ok = ray.valid & (beams >= 0)
    if vertical_aperture_rad is not None:
        ok &= np.abs(ray.elevation_rad) <= 0.5 * vertical_aperture_rad
    if allowed is not None:
        ok &= allowed
    if not ok.any():
        return None, "outside the sonar field of view"
    rr, bb = rows[ok], beams[ok]
    values = image.values(rr, bb)
    strong = values >= threshold
    if mode == "contrast":
        if background is None:
            background = row_background(image, rows)
        contrast = values - np.asarray(background, dtype=np.float64)[ok]
        strong &= contrast >= min_contrast
    if not strong.any():
        return None, "no return above threshold"
    idx = np.flatnonzero(strong)
    if mode == "first":
        k = int(idx[0])
    elif mode == "contrast":
        k = int(idx[np.argmax(contrast[idx])])
    else:
        k = int(idx[np.argmax(values[idx])])
    return SonarReturn(int(rr[k]), int(bb[k]), float(ray.ranges_m[ok][k]), float(values[k])), ""


def point_and_jacobian(
    theta: float, phi: float, r: float, body_T_camera: RigidTransform, sonar_T_camera: RigidTransform
) -> tuple[np.ndarray, np.ndarray]:
    """Body-frame point (m) of (bearing, elevation, sonar range) and its Jacobian d p_body / d(theta, phi, r).

    Raises ValueError when the range sphere does not meet the ray in front of the camera.
    """
    st, sp = 1.0 / math.cos(theta) ** 2, 1.0 / math.cos(phi) ** 2
    u = np.array([math.tan(theta), math.tan(phi), 1.0])
    n = float(np.linalg.norm(u))
    d = u / n
    rho = rho_of_range(d, sonar_T_camera, r)
    if not math.isfinite(rho):
        raise ValueError(f"the sonar range sphere r={r:.3f} m does not meet the camera ray")
    Rsc = sonar_T_camera.R
    a = Rsc @ d
    Ps = rho * a + sonar_T_camera.t
    s = float(Ps @ a)
    if s <= 1e-9:
        raise ValueError("camera ray tangent to the sonar range sphere")
    proj = (np.eye(3) - np.outer(d, d)) / n
    dd_dtheta = proj[:, 0] * st
    dd_dphi = proj[:, 1] * sp
    drho_dd = -rho * (Ps @ Rsc) / s
    drho_dr = r / s
    J_c = np.column_stack(
        [
            d * float(drho_dd @ dd_dtheta) + rho * dd_dtheta,
            d * float(drho_dd @ dd_dphi) + rho * dd_dphi,
            d * drho_dr,
        ]
    )
    p_body = body_T_camera.apply(rho * d)
    return p_body, body_T_camera.R @ J_c


def point_body(
    theta: float, phi: float, r: float, body_T_camera: RigidTransform, sonar_T_camera: RigidTransform
) -> np.ndarray:
    """Body-frame point of (bearing, elevation, sonar range), no Jacobian (for numerical checks)."""
    d = camera_ray(theta, phi)
    rho = rho_of_range(d, sonar_T_camera, r)
    return body_T_camera.apply(rho * d)


def measurement_covariance(J: np.ndarray, sigma_theta: float, sigma_phi: float, sigma_r: float) -> np.ndarray:
    """Sigma_body = J diag(sigma^2) J^T, m^2, body frame."""
    C = (J * np.array([sigma_theta, sigma_phi, sigma_r]) ** 2) @ J.T
    return 0.5 * (C + C.T)
