"""Monocular ORB visual odometry with metric scale from the distance travelled (the feature-based baseline).

Per frame pair (the previous reference frame and the new frame):

1. ORB keypoints and descriptors (``cv2.ORB.create``) on the grey image as captured (distorted);
2. Hamming matching with Lowe's ratio test and, optionally, a mutual (cross-check) test;
3. the matched pixels undistorted to normalised image coordinates with the camera's intrinsics and
   plumb-bob distortion (``cv2.undistortPoints``);
4. the essential matrix by RANSAC with local optimisation (``cv2.findEssentialMat``, ``USAC_ACCURATE``) and the relative pose by the cheirality
   test (``cv2.recoverPose``), which gives the rotation and the *direction* of the translation;
5. the translation scaled by the metres the vehicle travelled between the two frames (the caller
   gives it: DVL speed integrated over the interval, or smoothed absolute fixes; see
   :func:`distance_from_velocities` and :func:`distance_from_positions`), and the pose chained.

Tracking is declared lost for a pair with fewer matches than ``min_matches``, no scale, fewer pose
inliers than ``min_inliers`` or a rotation faster than ``max_rotation_rate_dps``; the pose is then held
and the next frame re-initialises from the new frame (a new segment starts at the held pose). When
the vehicle moved less than ``min_baseline_m`` the epipolar geometry is degenerate: nothing is fitted,
the pose is held, the reference frame kept, and the frame counts as tracked if it still matches.

Frames: camera optical (x right, y down, z forward); body FRD; the VO's world is the body frame of the
first frame (``world_T_body`` = identity there), so its trajectory is compared after an SE(3)
alignment. Units: metres, radians inside (degrees only in the configuration), nanoseconds for stamps.
The lever arm between the scale sensor and the camera is ignored (the travelled distance of the
vehicle reference point scales the camera's translation).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import cv2
import numpy as np

from onboard.config import CameraConfig, VisualOdometryConfig
from onboard.frames import RigidTransform

TRACKED, STATIC, LOST, FIRST = "tracked", "static", "lost", "first"
ROBUST_FIT = {
    "usac_accurate": cv2.USAC_ACCURATE,
    "ransac": cv2.RANSAC,
    "usac_magsac": cv2.USAC_MAGSAC,
    "lmeds": cv2.LMEDS,
}  # [vo] robust_fit -> cv2.findEssentialMat method


@dataclass(frozen=True)
class CameraIntrinsics:
    """Pinhole intrinsics of the distorted image: K (3x3, pixels) and plumb-bob distortion (k1, k2, p1, p2, k3)."""

    K: np.ndarray
    D: np.ndarray
    width: int
    height: int

    @staticmethod
    def from_config(cam: CameraConfig) -> CameraIntrinsics:
        K = np.array([[cam.fx, 0.0, cam.cx], [0.0, cam.fy, cam.cy], [0.0, 0.0, 1.0]])
        return CameraIntrinsics(K, np.asarray(cam.distortion, dtype=float), int(cam.width), int(cam.height))

    @staticmethod
    def from_camera_info(msg: Any) -> CameraIntrinsics:
        """From a ``sensor_msgs/CameraInfo`` (``k`` row-major 3x3, ``d`` plumb-bob), as the camera publishes it."""
        K = np.asarray(msg.k, dtype=float).reshape(3, 3)
        D = np.zeros(5)
        d = np.asarray(msg.d, dtype=float).reshape(-1)[:5]
        D[: d.size] = d
        if K[0, 0] <= 0 or K[1, 1] <= 0:
            raise ValueError(f"camera info without a focal length: K = {K.tolist()}")
        return CameraIntrinsics(K, D, int(msg.width), int(msg.height))

    @property
    def focal_px(self) -> float:
        return float(0.5 * (self.K[0, 0] + self.K[1, 1]))


@dataclass(frozen=True)
class VoStep:
    """What one frame did: its status, counts and the body pose after it (world_T_body, VO world)."""

    stamp_ns: int
    status: str  # first, tracked, static (moved < min_baseline_m), lost
    cause: str  # why lost: matches, scale, fit, inliers or rotation ("" when not lost)
    detail: str  # the same with its numbers ("12 inliers < 40")
    keypoints: int
    matches: int  # after the ratio / cross-check tests
    inliers: int  # essential-matrix RANSAC inliers passing the cheirality test
    travelled_m: float | None
    rotation_deg: float  # frame-to-frame rotation of the fitted pose (0 when not fitted)
    world_T_body: RigidTransform
    segment: int  # tracking segment: increases at every re-initialisation

    @property
    def tracked(self) -> bool:
        return self.status in (TRACKED, STATIC)


@dataclass
class _Reference:
    stamp_ns: int
    keypoints: Sequence[cv2.KeyPoint]
    descriptors: np.ndarray | None


@dataclass
class VoCounters:
    frames: int = 0
    tracked: int = 0
    static: int = 0
    lost: int = 0
    reinitialisations: int = 0
    lost_reasons: dict[str, int] = field(default_factory=dict)


class OrbVisualOdometry:
    """Frame-to-frame ORB visual odometry (see the module docstring). Feed frames in stamp order."""

    def __init__(
        self, intrinsics: CameraIntrinsics, settings: VisualOdometryConfig, body_T_camera: RigidTransform | None = None
    ) -> None:
        self.intrinsics = intrinsics
        self.settings = settings
        self.body_T_camera = body_T_camera or RigidTransform.identity()
        self.camera_T_body = self.body_T_camera.inverse()
        self.orb = cv2.ORB.create(
            nfeatures=settings.features,
            scaleFactor=settings.scale_factor,
            nlevels=settings.levels,
            fastThreshold=settings.fast_threshold,
        )
        self.matcher = cv2.BFMatcher(cv2.NORM_HAMMING, crossCheck=False)
        self.clahe = (
            cv2.createCLAHE(clipLimit=settings.clahe_clip, tileGridSize=(8, 8)) if settings.clahe_clip > 0 else None
        )
        self.world_T_camera = self.body_T_camera  # world = the first frame's body frame
        self.reference: _Reference | None = None
        self.segment = 0
        self.counters = VoCounters()

    @property
    def world_T_body(self) -> RigidTransform:
        return self.world_T_camera @ self.camera_T_body

    @property
    def reference_stamp_ns(self) -> int | None:
        """Stamp of the frame the next one is matched against (the ``travelled_m`` of :meth:`process` is
        measured from it); None before the first frame."""
        return None if self.reference is None else self.reference.stamp_ns

    def _grey(self, image: np.ndarray) -> np.ndarray:
        img = np.asarray(image)
        if img.ndim == 3:
            img = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)
        if img.dtype != np.uint8:
            raise ValueError(f"expected an 8-bit image, got {img.dtype}")
        return self.clahe.apply(img) if self.clahe is not None else img

    def match(self, d1: np.ndarray | None, d2: np.ndarray | None) -> list[tuple[int, int]]:
        """(index in frame 1, index in frame 2) of the matches passing the ratio and cross-check tests."""
        if d1 is None or d2 is None or len(d1) < 2 or len(d2) < 2:
            return []
        s = self.settings
        forward = self.matcher.knnMatch(d1, d2, k=2)
        pairs = [
            (m.queryIdx, m.trainIdx)
            for m, n in (p for p in forward if len(p) == 2)
            if m.distance < s.ratio * n.distance
        ]
        if not s.cross_check or not pairs:
            return pairs
        backward = self.matcher.match(d2, d1)
        best_back = {m.queryIdx: m.trainIdx for m in backward}
        return [(i, j) for i, j in pairs if best_back.get(j) == i]

    def _normalised(self, points_px: np.ndarray) -> np.ndarray:
        pts = points_px.reshape(-1, 1, 2).astype(np.float64)
        return cv2.undistortPoints(pts, self.intrinsics.K, self.intrinsics.D).reshape(-1, 2)

    def process(self, stamp_ns: int, image: np.ndarray, travelled_m: float | None) -> VoStep:
        """One frame: ``image`` BGR or grey uint8 as captured (distorted); ``travelled_m`` metres the vehicle
        moved since the reference frame's stamp (None = unknown: the pair cannot be scaled)."""
        s = self.settings
        grey = self._grey(image)
        kps, desc = self.orb.detectAndCompute(grey, None)
        kps = list(kps or ())
        current = _Reference(int(stamp_ns), kps, desc)
        self.counters.frames += 1
        ref = self.reference
        if ref is None:
            self.reference = current
            return self._step(stamp_ns, FIRST, "", "", len(kps), 0, 0, travelled_m, 0.0)
        pairs = self.match(ref.descriptors, desc)
        if len(pairs) < s.min_matches:
            return self._lost(
                current, f"{len(pairs)} matches < {s.min_matches}", "matches", len(kps), len(pairs), 0, travelled_m
            )
        if travelled_m is None or not math.isfinite(travelled_m):
            return self._lost(current, "no scale for the interval", "scale", len(kps), len(pairs), 0, travelled_m)
        if travelled_m < s.min_baseline_m:
            # no baseline: the epipolar geometry is degenerate. Hold the pose and keep the reference (its baseline
            # grows with the next frames); the frame is tracked, as it still matches
            self.counters.static += 1
            self.counters.tracked += 1
            return self._step(stamp_ns, STATIC, "", "", len(kps), len(pairs), 0, travelled_m, 0.0)
        p1 = self._normalised(np.array([ref.keypoints[i].pt for i, _ in pairs]))
        p2 = self._normalised(np.array([kps[j].pt for _, j in pairs]))
        thr = s.ransac_threshold_px / self.intrinsics.focal_px
        try:
            E, mask = cv2.findEssentialMat(
                p1, p2, np.eye(3), method=ROBUST_FIT[s.robust_fit], prob=s.ransac_confidence, threshold=thr
            )
        except cv2.error:  # degenerate samples (the five-point solver's polynomial vanishes)
            E, mask = None, None
        if E is None or E.shape != (3, 3):  # several solutions come stacked (3k x 3): take the first
            E = E[:3] if E is not None and E.shape[0] >= 3 and E.shape[1] == 3 else None
        if E is None:
            return self._lost(current, "no essential matrix", "fit", len(kps), len(pairs), 0, travelled_m)
        inliers, R, t, _ = cv2.recoverPose(E, p1, p2, np.eye(3), mask=mask)
        inliers = int(inliers)
        rot_deg = math.degrees(float(np.linalg.norm(cv2.Rodrigues(R)[0])))
        if inliers < s.min_inliers:
            return self._lost(
                current,
                f"{inliers} inliers < {s.min_inliers}",
                "inliers",
                len(kps),
                len(pairs),
                inliers,
                travelled_m,
                rot_deg,
            )
        dt_s = max((stamp_ns - ref.stamp_ns) * 1e-9, 1e-3)
        if rot_deg > s.max_rotation_rate_dps * dt_s:
            return self._lost(
                current,
                f"rotation {rot_deg:.1f} deg in {dt_s:.2f} s",
                "rotation",
                len(kps),
                len(pairs),
                inliers,
                travelled_m,
                rot_deg,
            )
        # x2 = R x1 + t (cv2 convention): camera2_T_camera1 = (R, travelled * t/|t|)
        t_unit = t.reshape(3) / max(float(np.linalg.norm(t)), 1e-12)
        c2_T_c1 = RigidTransform(R, travelled_m * t_unit)
        self.world_T_camera = self.world_T_camera @ c2_T_c1.inverse()
        self.reference = current
        self.counters.tracked += 1
        return self._step(stamp_ns, TRACKED, "", "", len(kps), len(pairs), inliers, travelled_m, rot_deg)

    def _lost(
        self,
        current: _Reference,
        detail: str,
        cause: str,
        keypoints: int,
        matches: int,
        inliers: int,
        travelled_m: float | None,
        rot_deg: float = 0.0,
    ) -> VoStep:
        """Tracking lost: hold the pose, re-initialise from this frame (a new segment)."""
        self.counters.lost += 1
        self.counters.lost_reasons[cause] = self.counters.lost_reasons.get(cause, 0) + 1
        self.reference = current
        self.segment += 1
        self.counters.reinitialisations += 1
        return self._step(current.stamp_ns, LOST, cause, detail, keypoints, matches, inliers, travelled_m, rot_deg)

    def _step(
        self,
        stamp_ns: int,
        status: str,
        cause: str,
        detail: str,
        keypoints: int,
        matches: int,
        inliers: int,
        travelled_m: float | None,
        rot_deg: float,
    ) -> VoStep:
        return VoStep(
            int(stamp_ns),
            status,
            cause,
            detail,
            keypoints,
            matches,
            inliers,
            travelled_m,
            rot_deg,
            self.world_T_body,
            self.segment,
        )


def distance_from_velocities(
    stamps_ns: np.ndarray, velocities: np.ndarray, t0_ns: int, t1_ns: int, max_gap_s: float
) -> float | None:
    """Metres travelled in [t0, t1]: the speed |v| (velocities (N, 3), m/s, any frame) integrated by the
    trapezoid rule, linearly interpolated at the ends. None when a gap between the samples covering the
    interval (or between the interval's ends and the nearest samples) exceeds ``max_gap_s``."""
    t = np.asarray(stamps_ns, dtype=np.int64)
    if t.size < 2 or t1_ns <= t0_ns or t0_ns < t[0] or t1_ns > t[-1]:
        return None
    speed = np.linalg.norm(np.asarray(velocities, dtype=float).reshape(-1, 3), axis=1)
    i0 = int(np.searchsorted(t, t0_ns, side="right")) - 1
    i1 = int(np.searchsorted(t, t1_ns, side="left"))
    knots = np.concatenate([[t0_ns], t[i0 + 1 : i1], [t1_ns]]).astype(np.float64)
    span = t[i0 : i1 + 1]
    if span.size >= 2 and np.max(np.diff(span)) * 1e-9 > max_gap_s:
        return None
    v = np.interp(knots, t.astype(np.float64), speed)
    return float(np.sum(0.5 * (v[1:] + v[:-1]) * np.diff(knots)) * 1e-9)


def smoothed_position(stamps_ns: np.ndarray, positions: np.ndarray, at_ns: int, window_s: float) -> np.ndarray | None:
    """Position (3,) at ``at_ns`` from a straight-line least-squares fit of the positions (N, 3) stamped within
    +- window_s / 2; None with fewer than 2 samples there."""
    t = (np.asarray(stamps_ns, dtype=np.int64) - int(at_ns)) * 1e-9
    keep = np.abs(t) <= 0.5 * window_s
    if int(keep.sum()) < 2:
        return None
    tk, pk = t[keep], np.asarray(positions, dtype=float).reshape(-1, 3)[keep]
    A = np.stack([np.ones_like(tk), tk], axis=1)
    coef, *_ = np.linalg.lstsq(A, pk, rcond=None)
    return np.asarray(coef[0], dtype=float)


def distance_from_positions(
    stamps_ns: np.ndarray, positions: np.ndarray, t0_ns: int, t1_ns: int, window_s: float, max_gap_s: float
) -> float | None:
    """Metres between the smoothed positions (absolute fixes, world frame) at t0 and t1; None when the fixes
    around either time are too sparse (no fix within ``max_gap_s`` of it, or fewer than 2 in the window)."""
    t = np.asarray(stamps_ns, dtype=np.int64)
    if t.size < 2:
        return None
    for at in (t0_ns, t1_ns):
        if float(np.min(np.abs(t - at))) * 1e-9 > max_gap_s:
            return None
    a = smoothed_position(t, positions, t0_ns, window_s)
    b = smoothed_position(t, positions, t1_ns, window_s)
    if a is None or b is None:
        return None
    return float(np.linalg.norm(b - a))
