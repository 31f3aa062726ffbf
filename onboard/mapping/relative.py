"""Relative motion between two EKF odometry messages, with a conservative covariance, for gtsam odometry factors.

The EKF publishes *absolute* covariances (``nav/odometry``, see :mod:`onboard.nav.ekf`). An odometry factor
between keyframes needs the covariance of the *relative* motion, which neither the difference nor the sum of
the two absolute covariances gives: in dead-reckoning the absolute position covariance grows without bound
(mostly from the heading and velocity errors of the past, common to both keyframes), while the relative error
between two nearby keyframes stays small. The messages do not carry the cross-covariance, so this module
bounds the relative error from what they do carry.

Usage (the mapper)::

    acc = RelativeMotionAccumulator.from_config(cfg)
    for each nav/odometry message:   acc.add(msg)          # every message, not only keyframes
    at a keyframe:                   rel = acc.take()       # relative motion since the previous keyframe
    gtsam.BetweenFactorPose3(X(i-1), X(i), gtsam.Pose3(gtsam.Rot3(rel.rotation), rel.translation),
                             gtsam.noiseModel.Gaussian.Covariance(rel.covariance))

``relative_motion(msg_a, msg_b)`` is the same computed from the two end messages only (more conservative, and
blind to a DVL lock loss that started and ended between them: prefer the accumulator).

Result convention (gtsam ``BetweenFactorPose3``): ``T_ab = T_a^-1 T_b`` (pose of keyframe b in the body frame of
a), and ``covariance`` is 6x6 in the Pose3 tangent order [rotation (rad), translation (m)] of the right
perturbation ``T_ab_true = T_ab * Exp(xi)``, i.e. in the body frame of b.

The bound (errors written first in the body frame of a, ``R_true = exp(dphi) R_ab``, ``t_true = t_ab + dt``):

- dead-reckoning part: rotation ``dphi`` from the gyro, ``sigma_g^2 T I + T * int(R Sigma_bg R^T)`` (white
  noise plus the bias-estimate covariance from the twist, the latter with the Cauchy-Schwarz bound
  Cov(sum X_i) <= T * sum Cov(X_i)/dt_i valid for any correlation); translation from the body-velocity
  covariance (twist), ``T * int(R Sigma_v R^T)``, the same bound; the rotation error acting on the path adds
  ``-[m]x dphi`` with m the time-weighted displacement (dphi grows along the path);
- corrections: whatever the filter's updates took out of the absolute pose covariance between consecutive
  messages (a Kalman update's correction has covariance P_prior - P_post), summed;
- the sum is multiplied by ``inflation`` (default 2: in a measurement-corrected steady state the relative error
  variance is about twice the pure dead-reckoning one);
- an absolute bound ``2 (J_a Sigma_a J_a^T + J_b Sigma_b J_b^T)`` (valid whatever the unknown cross-covariance)
  is computed too, and the smaller of the two (by determinant) is returned. It wins with absolute fixes.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from onboard.bus import types as msgs
from onboard.frames import rot_from_quat, skew

__all__ = ["OdometrySample", "RelativeMotion", "RelativeMotionAccumulator", "relative_motion"]

_FLOOR = 1e-10


@dataclass(frozen=True)
class OdometrySample:
    """The parts of a ``nav/odometry`` message the relative motion needs."""

    stamp_ns: int
    rotation: np.ndarray  # world_R_body
    translation: np.ndarray  # body origin in world NED, m
    pose_cov: np.ndarray  # 6x6, ROS order [x y z rotx roty rotz], world-fixed axes
    twist_cov: np.ndarray  # 6x6, [vx vy vz wx wy wz], body FRD

    @staticmethod
    def from_msg(msg: Any) -> OdometrySample:
        o = msg.pose.pose.orientation
        p = msg.pose.pose.position
        return OdometrySample(
            msgs.stamp_ns(msg),
            rot_from_quat(np.array([o.w, o.x, o.y, o.z], dtype=float)),
            np.array([p.x, p.y, p.z], dtype=float),
            np.asarray(msg.pose.covariance, dtype=float).reshape(6, 6),
            np.asarray(msg.twist.covariance, dtype=float).reshape(6, 6),
        )


def _sample(x: Any) -> OdometrySample:
    return x if isinstance(x, OdometrySample) else OdometrySample.from_msg(x)


@dataclass(frozen=True)
class RelativeMotion:
    """Pose of keyframe b in the body frame of keyframe a, with a gtsam-ordered [rot, trans] covariance."""

    rotation: np.ndarray  # a_R_b
    translation: np.ndarray  # a_t_b, metres
    covariance: np.ndarray  # 6x6 [rot, trans], right perturbation at T_ab (frame b)
    dt_s: float
    path_length_m: float
    bound: str  # "dead-reckoning" or "absolute": which bound was the smaller

    def matrix(self) -> np.ndarray:
        T = np.eye(4)
        T[:3, :3] = self.rotation
        T[:3, 3] = self.translation
        return T

    @property
    def sigmas(self) -> np.ndarray:
        return np.sqrt(np.diag(self.covariance))


def _psd_part(X: np.ndarray) -> np.ndarray:
    w, V = np.linalg.eigh(0.5 * (X + X.T))
    w = np.clip(w, 0.0, None)
    return (V * w) @ V.T


def _in_frame(s: OdometrySample, Ra_T: np.ndarray) -> np.ndarray:
    """Absolute pose covariance of ``s`` as [rot, pos], both blocks rotated into the anchor frame a."""
    C = s.pose_cov
    M = np.zeros((6, 6))
    M[0:3, 3:6] = Ra_T  # rotation (ROS indices 3..5) first
    M[3:6, 0:3] = Ra_T
    return M @ C @ M.T


def _logdet(X: np.ndarray) -> float:
    sign, ld = np.linalg.slogdet(X)
    return ld if sign > 0 else -math.inf


class RelativeMotionAccumulator:
    """Integrates the bound of the module docstring over every odometry message between two keyframes."""

    def __init__(self, gyro_noise_density_rps: float, inflation: float = 2.0) -> None:
        self.gyro_var = float(gyro_noise_density_rps) ** 2
        self.inflation = float(inflation)
        self.anchor: OdometrySample | None = None
        self.last: OdometrySample | None = None
        self._reset()

    @classmethod
    def from_config(cls, cfg: Any, inflation: float = 2.0) -> RelativeMotionAccumulator:
        """From an :class:`onboard.config.OasisConfig` (uses ``ekf.gyro_noise_rps``)."""
        return cls(cfg.ekf.gyro_noise_rps, inflation)

    def _reset(self) -> None:
        self.T = 0.0
        self.L = 0.0
        self.G = np.zeros((3, 3))  # int R Sigma_bg R^T dt   (frame a)
        self.V = np.zeros((3, 3))  # int R Sigma_v R^T dt    (frame a)
        self.M1 = np.zeros(3)  # sum s_k d_k
        self.D = np.zeros((6, 6))  # sum of correction covariances [rot, trans] (frame a)

    def start(self, odom: Any) -> None:
        """Anchor at ``odom`` (a keyframe) and clear the integrals."""
        self.anchor = self.last = _sample(odom)
        self._reset()

    def add(self, odom: Any) -> None:
        """Integrate up to the next odometry message (the first one anchors). Older stamps are ignored."""
        s = _sample(odom)
        if self.anchor is None:
            self.start(s)
            return
        a, i = self.anchor, self.last
        dt = (s.stamp_ns - i.stamp_ns) / 1e9
        if dt <= 0:
            return
        Ra_T = a.rotation.T
        R_ai, R_aj = Ra_T @ i.rotation, Ra_T @ s.rotation
        self.G += 0.5 * dt * (R_ai @ i.twist_cov[3:, 3:] @ R_ai.T + R_aj @ s.twist_cov[3:, 3:] @ R_aj.T)
        self.V += 0.5 * dt * (R_ai @ i.twist_cov[:3, :3] @ R_ai.T + R_aj @ s.twist_cov[:3, :3] @ R_aj.T)
        d = Ra_T @ (s.translation - i.translation)
        self.M1 += (self.T + 0.5 * dt) * d
        self.L += float(np.linalg.norm(d))
        self.T += dt
        self.D += _psd_part(_in_frame(i, Ra_T) - _in_frame(s, Ra_T))
        self.last = s

    def relative(self) -> RelativeMotion | None:
        """Relative motion from the anchor to the last message added (None before two messages)."""
        if self.anchor is None or self.last is None or self.last is self.anchor:
            return None
        return _assemble(
            self.anchor,
            self.last,
            self.T,
            self.L,
            self.gyro_var,
            self.T * self.G,
            self.T * self.V,
            self.M1 / self.T if self.T > 0 else np.zeros(3),
            self.D,
            self.inflation,
        )

    def take(self) -> RelativeMotion | None:
        """:meth:`relative`, then re-anchor at the last message (the new keyframe)."""
        rel = self.relative()
        if self.last is not None:
            self.start(self.last)
        return rel


def relative_motion(a: Any, b: Any, *, gyro_noise_density_rps: float = 0.002, inflation: float = 2.0) -> RelativeMotion:
    """Relative motion from odometry ``a`` to ``b`` (messages or :class:`OdometrySample`), end points only.

    The integrals of the bound are taken as T * (value at a + value at b), which bounds the trapezoid by a
    factor 2, and the correction term as the covariance decrease between a and b.
    """
    sa, sb = _sample(a), _sample(b)
    T = max(0.0, (sb.stamp_ns - sa.stamp_ns) / 1e9)
    Ra_T = sa.rotation.T
    R_ab = Ra_T @ sb.rotation
    G = T * T * (sa.twist_cov[3:, 3:] + R_ab @ sb.twist_cov[3:, 3:] @ R_ab.T)
    V = T * T * (sa.twist_cov[:3, :3] + R_ab @ sb.twist_cov[:3, :3] @ R_ab.T)
    t_ab = Ra_T @ (sb.translation - sa.translation)
    D = _psd_part(_in_frame(sa, Ra_T) - _in_frame(sb, Ra_T))
    return _assemble(sa, sb, T, float(np.linalg.norm(t_ab)), gyro_noise_density_rps**2, G, V, 0.5 * t_ab, D, inflation)


def _assemble(
    a: OdometrySample,
    b: OdometrySample,
    T: float,
    L: float,
    gyro_var: float,
    rot_bias: np.ndarray,
    vel: np.ndarray,
    m: np.ndarray,
    D: np.ndarray,
    inflation: float,
) -> RelativeMotion:
    Ra_T = a.rotation.T
    R_ab = Ra_T @ b.rotation
    delta = b.translation - a.translation
    t_ab = Ra_T @ delta
    # dead-reckoning bound in frame a, [dphi, dt]
    S_phi = gyro_var * T * np.eye(3) + rot_bias
    A = np.eye(6)
    A[3:6, 0:3] = -skew(m)
    src = np.zeros((6, 6))
    src[0:3, 0:3] = S_phi
    src[3:6, 3:6] = vel
    dr = inflation * (A @ src @ A.T + D)
    # absolute bound in frame a from the end-point covariances (ROS order [pos, rot] -> [dphi, dt])
    Ja = np.zeros((6, 6))
    Ja[0:3, 3:6] = -Ra_T
    Ja[3:6, 0:3] = -Ra_T
    Ja[3:6, 3:6] = Ra_T @ skew(delta)
    Jb = np.zeros((6, 6))
    Jb[0:3, 3:6] = Ra_T
    Jb[3:6, 0:3] = Ra_T
    ab = 2.0 * (Ja @ a.pose_cov @ Ja.T + Jb @ b.pose_cov @ Jb.T)
    floor = np.eye(6) * _FLOOR
    dr, ab = 0.5 * (dr + dr.T) + floor, 0.5 * (ab + ab.T) + floor
    use_ab = _logdet(ab) < _logdet(dr)
    C = ab if use_ab else dr
    # to the gtsam right perturbation at T_ab: xi = blockdiag(R_ab^T, R_ab^T) [dphi, dt]
    M = np.zeros((6, 6))
    M[0:3, 0:3] = R_ab.T
    M[3:6, 3:6] = R_ab.T
    C = M @ C @ M.T
    return RelativeMotion(R_ab, t_ab, 0.5 * (C + C.T), T, L, "absolute" if use_ab else "dead-reckoning")
