"""Checkpoint and resume of the odometry EKF (:class:`onboard.nav.ekf.EkfComponent`), see onboard/state.py.

Saved: the 16-state filter vector and covariance, the nominal attitude (world_R_body), the rate
estimates, the filter time (run-clock ns of the last prediction), the statistics and the last good
position. A resumed filter continues from its saved time: the IMU samples it missed while the
worker was down make the next interval a gap, which the EKF coasts (constant velocity and attitude,
inflated noise, see :mod:`onboard.nav.ekf`), so the position carries on from where it was with an
honestly grown covariance instead of restarting at the dive origin.
"""

from __future__ import annotations

import logging
from typing import Any

import numpy as np

log = logging.getLogger("oasis.nav.checkpoint")


def ekf_state(ekf: Any) -> dict | None:
    """The resumable state of an initialised EKF component, None before initialisation."""
    if ekf.t_ns is None:
        return None
    f = ekf.filter
    return {
        "x": np.array(f.x, dtype=float),
        "P": np.array(f.P, dtype=float),
        "rot": np.array(f.rot, dtype=float),
        "omega": np.array(f.omega, dtype=float),
        "omega_lp": np.array(f.omega_lp, dtype=float),
        "last_dt": float(f._last_dt),
        "t_ns": int(ekf.t_ns),
        "initialised_at_ns": int(ekf.initialised_at_ns or ekf.t_ns),
        "latest_ns": int(ekf._latest_ns),
        "stats": ekf.stats.as_dict(),
        "steps": int(ekf._steps),
        "dvl_state": str(ekf._dvl_state),
        "last_used": {k: -1 if v is None else int(v) for k, v in ekf._last_used.items()},
        "last_good_p": None if ekf._last_good is None else np.array(ekf._last_good[0], dtype=float),
        "last_good_sigma": None if ekf._last_good is None else float(ekf._last_good[1]),
    }


def restore_ekf(ekf: Any, state: dict) -> bool:
    """Put a saved state back into a fresh EKF component; False (nothing changed) when it does not fit."""
    x, P, rot = (np.asarray(state.get(k), dtype=float) for k in ("x", "P", "rot"))
    if x.shape != ekf.filter.x.shape or P.shape != ekf.filter.P.shape or rot.shape != (3, 3):
        log.warning("EKF checkpoint of another shape (x %s, P %s): not resumed", x.shape, P.shape)
        return False
    if not (np.isfinite(x).all() and np.isfinite(P).all() and np.isfinite(rot).all()):
        log.warning("EKF checkpoint not finite: not resumed")
        return False
    f = ekf.filter
    f.x, f.P, f.rot = x.copy(), P.copy(), rot.copy()
    f.omega = np.asarray(state.get("omega", np.zeros(3)), dtype=float)
    f.omega_lp = np.asarray(state.get("omega_lp", np.zeros(3)), dtype=float)
    f._last_dt = float(state.get("last_dt", 0.01))
    ekf.t_ns = int(state["t_ns"])
    ekf.initialised_at_ns = int(state.get("initialised_at_ns", ekf.t_ns))
    ekf._latest_ns = int(state.get("latest_ns", ekf.t_ns))
    ekf._steps = int(state.get("steps", 0))
    ekf._last_imu = None  # the next IMU sample opens a gap: coasted, not integrated from a stale sample
    ekf._last_imu_ns = ekf.t_ns
    for name, value in dict(state.get("stats", {})).items():
        if hasattr(ekf.stats, name):
            setattr(ekf.stats, name, type(getattr(ekf.stats, name))(value))
    ekf._dvl_state = str(state.get("dvl_state", ekf._dvl_state))
    for name, value in dict(state.get("last_used", {})).items():
        if name in ekf._last_used:
            ekf._last_used[name] = None if int(value) < 0 else int(value)
    if state.get("last_good_p") is not None:
        ekf._last_good = (np.asarray(state["last_good_p"], dtype=float), float(state["last_good_sigma"]))
    return True
