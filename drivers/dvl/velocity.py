"""DVL solutions -> bus messages, rotated into the body frame (FRD).

``v_body = body_R_dvl @ v_dvl`` and ``C_body = body_R_dvl @ C_dvl @ body_R_dvlᵀ`` with
``body_R_dvl`` from ``frames.body_T_dvl``. The lever arm (ω × r) is not removed here (the
message says so). Lock loss is data: ``valid = false``, zero velocity, covariance
``dvl.lost_sigma_mps²·I``, figure of merit and altitude -1 (unknown).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from onboard.bus import types as msgs
from onboard.frames import quat_from_rpy


@dataclass(frozen=True)
class Solution:
    """One velocity solution in the ``dvl`` frame (FRD of the device), SI units.

    ``covariance`` is 3x3 (m/s)^2 or None when the device gives none; ``fom_mps`` and
    ``altitude_m`` are NaN when unknown.
    """

    velocity: np.ndarray
    valid: bool
    covariance: np.ndarray | None = None
    fom_mps: float = math.nan
    altitude_m: float = math.nan


def _usable_covariance(c: np.ndarray | None) -> np.ndarray | None:
    if c is None:
        return None
    c = np.asarray(c, dtype=float).reshape(3, 3)
    if not np.all(np.isfinite(c)):
        return None
    c = 0.5 * (c + c.T)
    if np.any(np.diag(c) <= 0.0):
        return None
    return c


def body_velocity(
    sol: Solution, body_R_dvl: np.ndarray, *, default_sigma_mps: float, lost_sigma_mps: float
) -> tuple[np.ndarray, np.ndarray, bool]:
    """(velocity (3,), covariance (3, 3), valid) in the body frame."""
    v = np.asarray(sol.velocity, dtype=float).reshape(3)
    if not sol.valid or not np.all(np.isfinite(v)):
        return np.zeros(3), np.eye(3) * lost_sigma_mps**2, False
    c = _usable_covariance(sol.covariance)
    if c is None:
        c = np.eye(3) * default_sigma_mps**2
    R = np.asarray(body_R_dvl, dtype=float)
    return R @ v, R @ c @ R.T, True


def dvl_velocity_msg(
    sol: Solution,
    stamp_ns: int,
    source: str,
    body_R_dvl: np.ndarray,
    *,
    default_sigma_mps: float,
    lost_sigma_mps: float,
) -> Any:
    """The bus ``DvlVelocity`` (frame_id "body")."""
    v, c, valid = body_velocity(sol, body_R_dvl, default_sigma_mps=default_sigma_mps, lost_sigma_mps=lost_sigma_mps)
    fom = sol.fom_mps if valid and math.isfinite(sol.fom_mps) and sol.fom_mps >= 0 else -1.0
    alt = sol.altitude_m if valid and math.isfinite(sol.altitude_m) and sol.altitude_m >= 0 else -1.0
    return msgs.DvlVelocity(
        header=msgs.header(stamp_ns, "body"),
        velocity=msgs.vector3(v),
        covariance=msgs.f64(c, 9),
        valid=valid,
        figure_of_merit_mps=float(fom),
        altitude_m=float(alt),
        source=source,
    )


def dead_reckoning_msg(
    x: float,
    y: float,
    z: float,
    roll_deg: float,
    pitch_deg: float,
    yaw_deg: float,
    std_m: float,
    stamp_ns: int,
    frame_id: str = "dvl_odom",
) -> Any:
    """``PoseWithCovarianceStamped`` of the DVL's own dead reckoning.

    Position (m, z down) in the frame fixed at the last reset; orientation from ZYX roll,
    pitch, yaw. Covariance (x, y, z, rx, ry, rz): std² on the position diagonal (the A50
    gives one figure for all axes), -1 on the rotation diagonal (unknown: the device states
    none).
    """
    q = quat_from_rpy(math.radians(roll_deg), math.radians(pitch_deg), math.radians(yaw_deg))
    var = std_m**2 if math.isfinite(std_m) and std_m >= 0 else -1.0
    cov = np.zeros(36)
    cov[[0, 7, 14]] = var
    cov[[21, 28, 35]] = -1.0
    pose = msgs.Pose(position=msgs.point((x, y, z)), orientation=msgs.quaternion(q))
    return msgs.PoseWithCovarianceStamped(
        header=msgs.header(stamp_ns, frame_id), pose=msgs.PoseWithCovariance(pose=pose, covariance=msgs.f64(cov, 36))
    )
