"""EKF odometry as the mapper uses it: parsing, covariance conventions, a time buffer, relative motion.

Frames: poses are ``world_T_body`` (world NED, body FRD), as ``gtsam.Pose3``.

Two covariance conventions meet here (docs/conventions.md: "the ordering stated next to them"):

- **ROS** (``nav_msgs/Odometry.pose.covariance``, row-major 6x6): order (x, y, z, rx, ry, rz);
  position error in the world frame, rotation error as a small rotation about the fixed world
  axes (left perturbation ``R' = Exp(dtheta_w) R``). This is what nav/odometry carries and what
  nav/corrected publishes.
- **gtsam** (``Pose3`` tangent, everywhere inside the mapper): order (rx, ry, rz, x, y, z), both
  in the body frame (right perturbation ``T' = T Exp(xi)``).

To first order ``dtheta_w = R omega_b`` and ``dt_w = R v_b``, so the two are related by the
orthogonal matrix ``M = [[0, R], [R, 0]]``: ``cov_ros = M cov_gtsam M^T``.

Relative motion between keyframes (for ``BetweenFactorPose3``) comes from the nav developer's
:mod:`onboard.mapping.relative` (it bounds the relative error from the absolute covariances and the
twist covariance, as the messages carry no cross-covariance); :func:`to_nav_sample` converts.
:func:`with_floor` keeps its result positive definite when an EKF publishes no covariance.
"""

from __future__ import annotations

import bisect
import math
from dataclasses import dataclass
from typing import Any

import gtsam
import numpy as np

from onboard.bus import types as msgs
from onboard.mapping.relative import OdometrySample as NavSample

_ROS_UNKNOWN = -1.0


def _m(R: np.ndarray) -> np.ndarray:
    M = np.zeros((6, 6))
    M[0:3, 3:6] = R
    M[3:6, 0:3] = R
    return M


def gtsam_cov_from_ros(R: np.ndarray, cov_ros: np.ndarray) -> np.ndarray:
    """ROS (x, y, z, rx, ry, rz; world axes) 6x6 -> gtsam Pose3 tangent (rot, trans; body) 6x6."""
    M = _m(np.asarray(R, dtype=float))
    out = M.T @ np.asarray(cov_ros, dtype=float).reshape(6, 6) @ M
    return 0.5 * (out + out.T)


def ros_cov_from_gtsam(R: np.ndarray, cov: np.ndarray) -> np.ndarray:
    """gtsam Pose3 tangent (rot, trans; body) 6x6 -> ROS (x, y, z, rx, ry, rz; world axes) 6x6."""
    M = _m(np.asarray(R, dtype=float))
    out = M @ np.asarray(cov, dtype=float).reshape(6, 6) @ M.T
    return 0.5 * (out + out.T)


def psd(cov: np.ndarray, min_eig: float = 0.0) -> np.ndarray:
    """Nearest symmetric matrix with eigenvalues >= ``min_eig``."""
    c = 0.5 * (np.asarray(cov, dtype=float) + np.asarray(cov, dtype=float).T)
    w, V = np.linalg.eigh(c)
    w = np.maximum(w, min_eig)
    return (V * w) @ V.T


def with_floor(cov: np.ndarray, floor_sigmas: np.ndarray) -> np.ndarray:
    """``cov`` raised to at least ``diag(floor_sigmas**2)`` in the matrix (Loewner) order.

    In the space scaled by the floors, eigenvalues below 1 are raised to 1, so every direction,
    not just every axis, keeps at least the floor variance (and the result is positive definite).
    """
    d = np.asarray(floor_sigmas, dtype=float)
    scaled = np.asarray(cov, dtype=float) / np.outer(d, d)
    return psd(scaled, 1.0) * np.outer(d, d)


def pose_from_msg_pose(pose_msg) -> gtsam.Pose3:
    q = pose_msg.orientation
    p = pose_msg.position
    return gtsam.Pose3(gtsam.Rot3.Quaternion(q.w, q.x, q.y, q.z), np.array([p.x, p.y, p.z]))


@dataclass(frozen=True)
class OdometrySample:
    """One EKF output: ``pose`` = world_T_body, ``cov`` 6x6 gtsam tangent order (rot, trans; body frame).

    ``twist`` is the body FRD velocity (m/s) and angular rate (rad/s) as published (ROS order
    linear then angular) with its 6x6 covariance; the mapper passes it through unchanged.
    ``cov_known`` is False when the message carried no usable covariance (all zeros or -1).
    ``cov_ros`` is the pose covariance as published (ROS order, world axes).
    """

    stamp_ns: int
    pose: gtsam.Pose3
    cov: np.ndarray
    linear: np.ndarray
    angular: np.ndarray
    twist_cov: np.ndarray
    cov_known: bool = True
    cov_ros: np.ndarray | None = None

    def to_nav(self):
        """The :class:`onboard.mapping.relative.OdometrySample` of this sample."""
        cov_ros = (
            self.cov_ros if self.cov_ros is not None else ros_cov_from_gtsam(self.pose.rotation().matrix(), self.cov)
        )
        return NavSample(
            self.stamp_ns,
            self.pose.rotation().matrix(),
            np.asarray(self.pose.translation(), dtype=float),
            cov_ros,
            self.twist_cov,
        )


def sample_from_msg(msg) -> OdometrySample:
    """Parse nav/odometry; raises ValueError on non-finite or malformed content."""
    p, q = msg.pose.pose.position, msg.pose.pose.orientation
    vals = [p.x, p.y, p.z, q.w, q.x, q.y, q.z]
    if not all(math.isfinite(v) for v in vals):
        raise ValueError("non-finite pose")
    qn = math.sqrt(q.w * q.w + q.x * q.x + q.y * q.y + q.z * q.z)
    if not 0.5 < qn < 1.5:
        raise ValueError(f"orientation quaternion norm {qn:.3f}")
    pose = pose_from_msg_pose(msg.pose.pose)
    cov_ros = np.asarray(msg.pose.covariance, dtype=float).reshape(6, 6)
    known = bool(np.isfinite(cov_ros).all() and cov_ros[0, 0] != _ROS_UNKNOWN and np.any(np.diag(cov_ros) > 0))
    cov = gtsam_cov_from_ros(pose.rotation().matrix(), cov_ros) if known else np.zeros((6, 6))
    tw = msg.twist.twist
    lin = np.array([tw.linear.x, tw.linear.y, tw.linear.z], dtype=float)
    ang = np.array([tw.angular.x, tw.angular.y, tw.angular.z], dtype=float)
    tcov = np.asarray(msg.twist.covariance, dtype=float).reshape(6, 6)
    if not (np.isfinite(lin).all() and np.isfinite(ang).all()):
        lin, ang = np.zeros(3), np.zeros(3)
    if not np.isfinite(tcov).all():
        tcov = np.zeros((6, 6))
    return OdometrySample(msgs.stamp_ns(msg), pose, cov, lin, ang, tcov, known, cov_ros if known else np.zeros((6, 6)))


def odometry_msg(
    stamp_ns: int,
    pose: gtsam.Pose3,
    cov: np.ndarray,
    *,
    linear: np.ndarray | None = None,
    angular: np.ndarray | None = None,
    twist_cov: np.ndarray | None = None,
) -> object:
    """nav_msgs/Odometry of body in world NED from a Pose3 and a gtsam-order covariance."""
    R = pose.rotation().matrix()
    q: Any = pose.rotation().toQuaternion()  # gtsam's stubs leave Quaternion untyped
    cov_ros = ros_cov_from_gtsam(R, cov)
    lin = np.zeros(3) if linear is None else linear
    ang = np.zeros(3) if angular is None else angular
    tcov = np.zeros((6, 6)) if twist_cov is None else twist_cov
    return msgs.Odometry(
        header=msgs.header(stamp_ns, "world"),
        child_frame_id="body",
        pose=msgs.PoseWithCovariance(
            pose=msgs.Pose(
                position=msgs.point(pose.translation()), orientation=msgs.quaternion((q.w(), q.x(), q.y(), q.z()))
            ),
            covariance=msgs.f64(cov_ros, 36),
        ),
        twist=msgs.TwistWithCovariance(
            twist=msgs.Twist(linear=msgs.vector3(lin), angular=msgs.vector3(ang)), covariance=msgs.f64(tcov, 36)
        ),
    )


def interpolate(a: OdometrySample, b: OdometrySample, stamp_ns: int) -> OdometrySample:
    """Sample at ``stamp_ns`` between ``a`` and ``b``: geodesic on SE(3) (body-frame increment), covariances linear."""
    span = b.stamp_ns - a.stamp_ns
    if span <= 0:
        return b
    alpha = min(1.0, max(0.0, (stamp_ns - a.stamp_ns) / span))
    if alpha == 0.0:
        return a
    if alpha == 1.0:
        return b
    d = gtsam.Pose3.Logmap(a.pose.between(b.pose))
    pose = a.pose.compose(gtsam.Pose3.Expmap(alpha * d))

    def lerp(x: np.ndarray, y: np.ndarray) -> np.ndarray:
        return (1 - alpha) * x + alpha * y

    cov_ros = None if a.cov_ros is None or b.cov_ros is None else lerp(a.cov_ros, b.cov_ros)
    return OdometrySample(
        int(stamp_ns),
        pose,
        lerp(a.cov, b.cov),
        lerp(a.linear, b.linear),
        lerp(a.angular, b.angular),
        lerp(a.twist_cov, b.twist_cov),
        a.cov_known and b.cov_known,
        cov_ros,
    )


class OdometryBuffer:
    """Time-ordered EKF samples over a bounded horizon, queried by interpolation."""

    def __init__(self, horizon_s: float) -> None:
        self.horizon_ns = int(horizon_s * 1e9)
        self._stamps: list[int] = []
        self._samples: list[OdometrySample] = []

    def __len__(self) -> int:
        return len(self._samples)

    @property
    def latest(self) -> OdometrySample | None:
        return self._samples[-1] if self._samples else None

    @property
    def oldest_ns(self) -> int | None:
        return self._stamps[0] if self._stamps else None

    def push(self, s: OdometrySample) -> bool:
        """Append a sample; False (ignored) when it is not newer than the latest."""
        if self._stamps and s.stamp_ns <= self._stamps[-1]:
            return False
        self._stamps.append(s.stamp_ns)
        self._samples.append(s)
        cut = s.stamp_ns - self.horizon_ns
        if self._stamps[0] < cut and len(self._stamps) > 64:
            i = bisect.bisect_left(self._stamps, cut)
            if i > len(self._stamps) // 4:  # amortised trimming
                del self._stamps[:i]
                del self._samples[:i]
        return True

    def after(self, stamp_ns: int) -> list[OdometrySample]:
        """The samples stamped strictly after ``stamp_ns``, oldest first."""
        return self._samples[bisect.bisect_right(self._stamps, stamp_ns) :]

    def at(self, stamp_ns: int, max_extrapolation_ns: int = 0) -> OdometrySample | None:
        """The sample at ``stamp_ns`` (interpolated), or None outside [oldest, latest + max_extrapolation]."""
        if not self._stamps or stamp_ns < self._stamps[0]:
            return None
        if stamp_ns >= self._stamps[-1]:
            if stamp_ns - self._stamps[-1] > max_extrapolation_ns:
                return None
            last = self._samples[-1]
            return last if stamp_ns == last.stamp_ns else _hold(last, stamp_ns)
        i = bisect.bisect_left(self._stamps, stamp_ns)
        if self._stamps[i] == stamp_ns:
            return self._samples[i]
        return interpolate(self._samples[i - 1], self._samples[i], stamp_ns)


def _hold(s: OdometrySample, stamp_ns: int) -> OdometrySample:
    """Constant-velocity extrapolation over a short gap (the body twist integrated once)."""
    dt = (stamp_ns - s.stamp_ns) * 1e-9
    step = gtsam.Pose3.Expmap(np.concatenate([s.angular * dt, s.linear * dt]))
    return OdometrySample(
        stamp_ns, s.pose.compose(step), s.cov, s.linear, s.angular, s.twist_cov, s.cov_known, s.cov_ros
    )


def compose_covariance(delta: gtsam.Pose3, cov_a: np.ndarray, cov_delta: np.ndarray) -> np.ndarray:
    """Covariance of ``T_b = T_a * delta`` (gtsam tangent at b) from independent errors of T_a and delta."""
    A = delta.inverse().AdjointMap()
    out = A @ cov_a @ A.T + cov_delta
    return 0.5 * (out + out.T)
