"""Rotations and rigid transforms between the OASIS frames (world NED, body FRD, camera, sonar, dvl): the one
module of SO(3)/SE(3) helpers (Euler angles, quaternions, skew, exp/log, Umeyama alignment).

Conventions (docs/conventions.md): ``a_T_b`` maps points in frame b to frame a, ``p_a = a_R_b @ p_b + a_t_b``.
Euler angles are ZYX (yaw, pitch, roll): ``R = Rz(yaw) @ Ry(pitch) @ Rx(roll)``, radians.
Quaternions are (w, x, y, z), Hamilton, unit norm. Rotation vectors ``phi`` (radians) are angle times unit
axis; perturbations are right (body-frame) ones, ``R_true = R_est @ so3_exp(dtheta)``, as in gtsam's
``Rot3.retract``, unless a docstring says otherwise.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from onboard.config import Transform


def rot_x(a: float) -> np.ndarray:
    """Rotation by ``a`` radians about x (right-handed)."""
    c, s = math.cos(a), math.sin(a)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def rot_y(a: float) -> np.ndarray:
    """Rotation by ``a`` radians about y (right-handed)."""
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def rot_z(a: float) -> np.ndarray:
    """Rotation by ``a`` radians about z (right-handed)."""
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def rot_from_rpy(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """Rotation matrix from ZYX Euler angles (radians)."""
    return rot_z(yaw) @ rot_y(pitch) @ rot_x(roll)


def rpy_from_rot(R: np.ndarray) -> tuple[float, float, float]:
    """ZYX Euler angles (roll, pitch, yaw) in radians from a rotation matrix."""
    pitch = math.asin(max(-1.0, min(1.0, -float(R[2, 0]))))
    roll = math.atan2(float(R[2, 1]), float(R[2, 2]))
    yaw = math.atan2(float(R[1, 0]), float(R[0, 0]))
    return roll, pitch, yaw


def quat_from_rot(R: np.ndarray) -> np.ndarray:
    """Unit quaternion (w, x, y, z) from a rotation matrix, w >= 0."""
    m = np.asarray(R, dtype=float)
    tr = m[0, 0] + m[1, 1] + m[2, 2]
    if tr > 0:
        s = math.sqrt(tr + 1.0) * 2
        q = [0.25 * s, (m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s]
    elif m[0, 0] > m[1, 1] and m[0, 0] > m[2, 2]:
        s = math.sqrt(1.0 + m[0, 0] - m[1, 1] - m[2, 2]) * 2
        q = [(m[2, 1] - m[1, 2]) / s, 0.25 * s, (m[0, 1] + m[1, 0]) / s, (m[0, 2] + m[2, 0]) / s]
    elif m[1, 1] > m[2, 2]:
        s = math.sqrt(1.0 + m[1, 1] - m[0, 0] - m[2, 2]) * 2
        q = [(m[0, 2] - m[2, 0]) / s, (m[0, 1] + m[1, 0]) / s, 0.25 * s, (m[1, 2] + m[2, 1]) / s]
    else:
        s = math.sqrt(1.0 + m[2, 2] - m[0, 0] - m[1, 1]) * 2
        q = [(m[1, 0] - m[0, 1]) / s, (m[0, 2] + m[2, 0]) / s, (m[1, 2] + m[2, 1]) / s, 0.25 * s]
    qa = np.array(q)
    qa /= np.linalg.norm(qa)
    return qa if qa[0] >= 0 else -qa


def rot_from_quat(q: np.ndarray) -> np.ndarray:
    """Rotation matrix from a quaternion (w, x, y, z); normalises first."""
    w, x, y, z = np.asarray(q, dtype=float) / np.linalg.norm(q)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


def quat_from_rpy(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """Unit quaternion (w, x, y, z), w >= 0, of ZYX Euler angles (radians)."""
    return quat_from_rot(rot_from_rpy(roll, pitch, yaw))


def skew(v: np.ndarray) -> np.ndarray:
    """[v]x, the cross-product matrix (``skew(a) @ b == cross(a, b)``): (3,) -> (3, 3), (N, 3) -> (N, 3, 3)."""
    v = np.asarray(v, dtype=float)
    if v.shape == (3,):
        x, y, z = float(v[0]), float(v[1]), float(v[2])
        return np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])
    out = np.zeros(v.shape[:-1] + (3, 3))
    out[..., 0, 1], out[..., 0, 2] = -v[..., 2], v[..., 1]
    out[..., 1, 0], out[..., 1, 2] = v[..., 2], -v[..., 0]
    out[..., 2, 0], out[..., 2, 1] = -v[..., 1], v[..., 0]
    return out


def so3_exp(phi: np.ndarray) -> np.ndarray:
    """Rotation matrix of the rotation vector ``phi`` (radians): angle ``|phi|`` about ``phi / |phi|`` (Rodrigues)."""
    x, y, z = float(phi[0]), float(phi[1]), float(phi[2])
    a2 = x * x + y * y + z * z
    if a2 < 1e-16:
        # second order: I + [phi]x + 0.5 [phi]x^2
        K = np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])
        return np.eye(3) + K + 0.5 * (K @ K)
    a = math.sqrt(a2)
    s, c = math.sin(a) / a, (1.0 - math.cos(a)) / a2
    xx, yy, zz, xy, xz, yz = x * x, y * y, z * z, x * y, x * z, y * z
    return np.array(
        [
            [1.0 - c * (yy + zz), c * xy - s * z, c * xz + s * y],
            [c * xy + s * z, 1.0 - c * (xx + zz), c * yz - s * x],
            [c * xz - s * y, c * yz + s * x, 1.0 - c * (xx + yy)],
        ]
    )


def so3_log(R: np.ndarray) -> np.ndarray:
    """Rotation vector (radians, angle in [0, pi]) of a rotation matrix; the inverse of :func:`so3_exp`."""
    cos_a = max(-1.0, min(1.0, 0.5 * (float(R[0, 0] + R[1, 1] + R[2, 2]) - 1.0)))
    w = np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]], dtype=float)
    if cos_a > 1.0 - 1e-10:
        return 0.5 * w
    a = math.acos(cos_a)
    if cos_a < -1.0 + 1e-6:
        # near pi: axis from the symmetric part (R + I) / 2 = n n^T
        B = 0.5 * (np.asarray(R, dtype=float) + np.eye(3))
        i = int(np.argmax(np.diag(B)))
        n = B[:, i] / math.sqrt(max(B[i, i], 1e-300))
        if float(n @ w) < 0:
            n = -n
        return a * n / np.linalg.norm(n)
    return (a / (2.0 * math.sin(a))) * w


def so3_log_batch(R: np.ndarray) -> np.ndarray:
    """Rotation vectors (radians) of (N, 3, 3) rotations; small-angle safe, for angles below pi."""
    tr = np.clip((np.trace(R, axis1=1, axis2=2) - 1.0) / 2.0, -1.0, 1.0)
    ang = np.arccos(tr)
    w = np.stack([R[:, 2, 1] - R[:, 1, 2], R[:, 0, 2] - R[:, 2, 0], R[:, 1, 0] - R[:, 0, 1]], axis=1)
    s = np.sin(ang)
    k = np.where(s > 1e-9, ang / (2 * np.maximum(s, 1e-12)), 0.5)
    return w * k[:, None]


def wrap_angle(a: float | np.ndarray) -> float | np.ndarray:
    """An angle (radians, or an array of them) wrapped to [-pi, pi)."""
    return (
        (np.asarray(a) + math.pi) % (2.0 * math.pi) - math.pi
        if isinstance(a, np.ndarray)
        else (a + math.pi) % (2.0 * math.pi) - math.pi
    )


def rot_from_rpy_batch(roll: np.ndarray, pitch: np.ndarray, yaw: np.ndarray) -> np.ndarray:
    """(..., 3, 3) rotations ``Rz(yaw) Ry(pitch) Rx(roll)`` of arrays of ZYX Euler angles (radians)."""
    roll, pitch, yaw = np.asarray(roll), np.asarray(pitch), np.asarray(yaw)
    cr, sr = np.cos(roll), np.sin(roll)
    cp, sp = np.cos(pitch), np.sin(pitch)
    cy, sy = np.cos(yaw), np.sin(yaw)
    R = np.empty(roll.shape + (3, 3))
    R[..., 0, 0] = cy * cp
    R[..., 0, 1] = cy * sp * sr - sy * cr
    R[..., 0, 2] = cy * sp * cr + sy * sr
    R[..., 1, 0] = sy * cp
    R[..., 1, 1] = sy * sp * sr + cy * cr
    R[..., 1, 2] = sy * sp * cr - cy * sr
    R[..., 2, 0] = -sp
    R[..., 2, 1] = cp * sr
    R[..., 2, 2] = cp * cr
    return R


def rot_from_quats(q: np.ndarray) -> np.ndarray:
    """(N, 3, 3) rotation matrices from (N, 4) quaternions (w, x, y, z); normalises first."""
    q = np.asarray(q, dtype=float).reshape(-1, 4)
    q = q / np.linalg.norm(q, axis=1, keepdims=True)
    w, x, y, z = q.T
    return np.stack(
        [
            np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], axis=-1),
            np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], axis=-1),
            np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], axis=-1),
        ],
        axis=1,
    )


def quats_from_rot(R: np.ndarray) -> np.ndarray:
    """(N, 4) quaternions (w, x, y, z), w >= 0, from (N, 3, 3) rotation matrices."""
    R = np.asarray(R, dtype=float).reshape(-1, 3, 3)
    return np.array([quat_from_rot(r) for r in R]).reshape(-1, 4)


def umeyama_se3(src: np.ndarray, dst: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(R, t)`` of the least-squares rigid motion (no scale) with ``dst_i ~= R src_i + t`` (Umeyama 1991, c = 1).

    src, dst: (N, 3) corresponding points (m). Needs N >= 3 points that are not all on one line (a planar set is
    fine: the reflection case is handled by the sign correction). Raises ValueError otherwise.
    """
    X = np.asarray(src, dtype=float).reshape(-1, 3)
    Y = np.asarray(dst, dtype=float).reshape(-1, 3)
    if X.shape != Y.shape:
        raise ValueError(f"point sets differ in shape: {X.shape} vs {Y.shape}")
    if X.shape[0] < 3:
        raise ValueError(f"Umeyama alignment needs at least 3 points, got {X.shape[0]}")
    mx, my = X.mean(axis=0), Y.mean(axis=0)
    cov = (Y - my).T @ (X - mx) / X.shape[0]
    U, d, Vt = np.linalg.svd(cov)
    if d[1] <= 1e-12 * max(d[0], 1e-300):
        raise ValueError("Umeyama alignment is degenerate: the points lie on a line")
    S = np.eye(3)
    if np.linalg.det(U) * np.linalg.det(Vt) < 0:
        S[2, 2] = -1.0
    R = U @ S @ Vt
    return R, my - R @ mx


@dataclass(frozen=True)
class RigidTransform:
    """``a_T_b``: rotation ``R`` (3x3) and translation ``t`` (3,) mapping frame-b points into frame a."""

    R: np.ndarray
    t: np.ndarray

    @staticmethod
    def identity() -> RigidTransform:
        return RigidTransform(np.eye(3), np.zeros(3))

    @staticmethod
    def from_config(tf: Transform) -> RigidTransform:
        """From a config ``parent_T_child`` section (degrees there, radians here)."""
        return RigidTransform(rot_from_rpy(*tf.rpy_rad), np.array(tf.translation, dtype=float))

    @staticmethod
    def from_matrix(T: np.ndarray) -> RigidTransform:
        return RigidTransform(np.array(T[:3, :3], dtype=float), np.array(T[:3, 3], dtype=float))

    def matrix(self) -> np.ndarray:
        T = np.eye(4)
        T[:3, :3] = self.R
        T[:3, 3] = self.t
        return T

    def apply(self, p: np.ndarray) -> np.ndarray:
        """Map point(s) from frame b to frame a; ``p`` is (3,) or (N, 3)."""
        p = np.asarray(p, dtype=float)
        return p @ self.R.T + self.t

    def inverse(self) -> RigidTransform:
        return RigidTransform(self.R.T, -self.R.T @ self.t)

    def __matmul__(self, other: RigidTransform) -> RigidTransform:
        return RigidTransform(self.R @ other.R, self.R @ other.t + self.t)
