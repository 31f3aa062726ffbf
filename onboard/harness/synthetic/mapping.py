"""Synthetic dives with known truth for the mapper's tests and ``oasis bench mapper``.

A vehicle flies laps of a rounded rectangle at constant depth (world NED, heading along the
path) over a field of objects; it produces what the EKF and the opti-acoustic fusion would
publish, with known errors:

- ``nav/odometry``: dead reckoning integrated from the true body velocity with a Gauss-Markov
  (time-correlated, as an EKF's) velocity error, a small scale error and a random-walk plus
  drifting heading error; depth and roll/pitch absolute with slowly varying errors. Its pose
  covariance (ROS order, world axes) grows as the integrated error does, and its twist
  covariance states the velocity and gyro-bias uncertainty (which :mod:`onboard.mapping.relative`
  uses for the between-keyframe covariance).
- ``perception/measurements``: every ``camera_rate_hz`` the objects inside the camera field of
  view and sonar range, as body-FRD points with spherical (bearing, elevation, range) noise and
  the matching 3x3 covariance; embeddings are a per-look direction plus a per-object and a
  per-observation perturbation, so objects of one look are similar but not identical; a
  fraction of ranges can be replaced by a random (wrong) return.

Also a tiny APE helper (Umeyama SE(3) alignment without scale, then the RMSE of the position
residuals) so the tests and the benchmark need nothing from the evaluation package.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import gtsam
import numpy as np

from onboard.bus import types as msgs
from onboard.frames import rot_from_rpy, umeyama_se3


@dataclass
class DiveSpec:
    laps: float = 2.0
    length_m: float = 24.0  # rectangle extent along north
    width_m: float = 12.0  # along east
    corner_radius_m: float = 3.0
    speed_mps: float = 0.5
    depth_m: float = 4.0
    odom_rate_hz: float = 20.0
    camera_rate_hz: float = 2.0
    n_objects: int = 12
    n_looks: int = 4
    embedding_dim: int = 32
    look_spread: float = 0.35  # per-object deviation from its look direction (same-look cosine ~0.9)
    embedding_noise: float = 0.08  # per-observation perturbation
    object_offset_m: tuple[float, float] = (2.5, 4.5)  # lateral distance from the path
    object_below_m: tuple[float, float] = (0.5, 2.0)  # objects sit below the vehicle
    fov_h_deg: float = 80.0
    fov_v_deg: float = 64.0
    range_min_m: float = 1.0
    range_max_m: float = 8.0
    sigma_bearing_deg: float = 1.0
    sigma_elevation_deg: float = 1.0
    sigma_range_m: float = 0.10
    outlier_rate: float = 0.0  # fraction of measurements whose range is a random wrong return
    max_objects_per_frame: int = 3
    velocity_error_mps: float = 0.06  # 1-sigma of the Gauss-Markov velocity error
    velocity_error_tau_s: float = 1.0  # its correlation time (a DVL-aided EKF re-estimates velocity every ping)
    velocity_scale_error: float = 0.003
    heading_walk_deg_per_sqrt_s: float = 0.11  # the EKF's gyro noise density (ekf.gyro_noise_rps 0.002)
    heading_drift_deg_per_min: float = 0.2  # gyro-bias-like heading drift (systematic, unmodelled)
    depth_noise_m: float = 0.02  # Gauss-Markov, tau 2 s
    attitude_noise_deg: float = 0.3  # roll/pitch error, Gauss-Markov, tau 30 s
    covariance_inflation: float = 1.3  # reported sigma / modelled sigma (unmodelled scale error)
    embedding_kind: str = "pa"
    seed: int = 0


@dataclass
class SyntheticDive:
    spec: DiveSpec
    truth: list[tuple[int, gtsam.Pose3]]  # (stamp_ns, world_T_body), at the odometry rate
    odometry: list[tuple[int, object]]  # nav/odometry messages
    measurements: list[tuple[int, object]]  # perception/measurements messages
    objects: np.ndarray  # (K, 3) world NED
    looks: np.ndarray  # (K,) look (class) id
    embeddings: np.ndarray  # (K, D) per-object mean embedding
    stats: dict = field(default_factory=dict)

    def messages(self) -> list[tuple[str, int, object]]:
        """(stream, stamp_ns, msg) in stamp order, for LockstepPipeline.run or direct feeding."""
        out = [("nav/odometry", t, m) for t, m in self.odometry] + [
            ("perception/measurements", t, m) for t, m in self.measurements
        ]
        out.sort(key=lambda x: (x[1], x[0] != "nav/odometry"))
        return out

    def truth_at(self, stamp_ns: int) -> gtsam.Pose3:
        i = int(np.searchsorted([t for t, _ in self.truth], stamp_ns))
        i = min(max(i, 0), len(self.truth) - 1)
        return self.truth[i][1]


def _path(spec: DiveSpec):
    """Arc-length parameterised rounded rectangle starting at the origin heading north; returns f(s) -> (n, e, yaw)."""
    a, b, r = spec.length_m, spec.width_m, spec.corner_radius_m
    straight_n, straight_e = a - 2 * r, b - 2 * r
    quarter = 0.5 * math.pi * r
    segs = [
        ("line", straight_n, 0.0),
        ("arc", quarter, 0.0),
        ("line", straight_e, 0.5 * math.pi),
        ("arc", quarter, 0.5 * math.pi),
        ("line", straight_n, math.pi),
        ("arc", quarter, math.pi),
        ("line", straight_e, 1.5 * math.pi),
        ("arc", quarter, 1.5 * math.pi),
    ]
    perimeter = sum(s[1] for s in segs)
    starts, pos = [], np.array([0.0, 0.0])
    for kind, length, yaw0 in segs:
        starts.append(pos.copy())
        if kind == "line":
            pos = pos + length * np.array([math.cos(yaw0), math.sin(yaw0)])
        else:  # a quarter right turn (NED: the heading increases)
            pos = _arc_end(pos, yaw0, r)

    def f(s: float) -> tuple[float, float, float]:
        s = s % perimeter
        for (kind, length, yaw0), p0 in zip(segs, starts):
            if s <= length:
                if kind == "line":
                    p = p0 + s * np.array([math.cos(yaw0), math.sin(yaw0)])
                    return float(p[0]), float(p[1]), yaw0
                th = s / r
                centre = p0 + r * np.array([math.cos(yaw0 + 0.5 * math.pi), math.sin(yaw0 + 0.5 * math.pi)])
                ang = yaw0 - 0.5 * math.pi + th
                p = centre + r * np.array([math.cos(ang), math.sin(ang)])
                return float(p[0]), float(p[1]), yaw0 + th
            s -= length
        return 0.0, 0.0, 0.0

    return f, perimeter


def _arc_end(p0: np.ndarray, yaw0: float, r: float) -> np.ndarray:
    """End point of a quarter right turn (NED: heading increases) of radius r from p0 at heading yaw0."""
    centre = p0 + r * np.array([math.cos(yaw0 + 0.5 * math.pi), math.sin(yaw0 + 0.5 * math.pi)])
    ang = yaw0 - 0.5 * math.pi + 0.5 * math.pi
    return centre + r * np.array([math.cos(ang), math.sin(ang)])


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def _spherical_cov(p: np.ndarray, s_az: float, s_el: float, s_r: float) -> np.ndarray:
    x, y, z = p
    r = float(np.linalg.norm(p))
    az, el = math.atan2(y, x), math.asin(z / r)
    ca, sa, ce, se = math.cos(az), math.sin(az), math.cos(el), math.sin(el)
    J = np.array([[-r * ce * sa, -r * se * ca, ce * ca], [r * ce * ca, -r * se * sa, ce * sa], [0.0, r * ce, se]])
    return J @ np.diag([s_az**2, s_el**2, s_r**2]) @ J.T


def make_dive(spec: DiveSpec | None = None) -> SyntheticDive:
    spec = spec or DiveSpec()
    rng = np.random.default_rng(spec.seed)
    path, perimeter = _path(spec)
    duration = spec.laps * perimeter / spec.speed_mps
    dt = 1.0 / spec.odom_rate_hz
    n = int(duration / dt) + 1
    # objects beside the path, on both sides, spread along the perimeter
    objs, looks = [], []
    for k in range(spec.n_objects):
        s = (k + rng.uniform(0.1, 0.9)) * perimeter / spec.n_objects
        pn, pe, yaw = path(s)
        side = 1.0 if k % 2 == 0 else -1.0
        off = rng.uniform(*spec.object_offset_m) * side
        objs.append(
            [pn - off * math.sin(yaw), pe + off * math.cos(yaw), spec.depth_m + rng.uniform(*spec.object_below_m)]
        )
        looks.append(k % spec.n_looks)
    objects, looks = np.array(objs), np.array(looks)
    look_dirs = _unit(rng.normal(size=(spec.n_looks, spec.embedding_dim)))
    emb = _unit(look_dirs[looks] + spec.look_spread * _unit(rng.normal(size=(spec.n_objects, spec.embedding_dim))))

    truth, odometry, measurements = [], [], []
    p_est = np.zeros(3)
    yaw_err = 0.0
    var_xy = 1e-4
    var_yaw = math.radians(0.5) ** 2
    s_az, s_el = math.radians(spec.sigma_bearing_deg), math.radians(spec.sigma_elevation_deg)
    cam_period = 1.0 / spec.camera_rate_hz
    next_cam = 0.5 * cam_period
    half_h, half_v = math.radians(spec.fov_h_deg) / 2, math.radians(spec.fov_v_deg) / 2
    q_walk = math.radians(spec.heading_walk_deg_per_sqrt_s) ** 2
    drift_rate = math.radians(spec.heading_drift_deg_per_min) / 60.0
    prev_true = None
    v_err, att_err, depth_err = np.zeros(3), np.zeros(2), np.zeros(1)

    def gm(x: np.ndarray, sigma: float, tau: float, n: int) -> np.ndarray:
        a = math.exp(-dt / tau)
        return a * x + sigma * math.sqrt(1 - a * a) * rng.normal(size=n)

    twist_cov = np.diag(
        [spec.covariance_inflation**2 * spec.velocity_error_mps**2] * 3 + [1e-8, 1e-8, (drift_rate + 1e-5) ** 2]
    )
    inflate = spec.covariance_inflation**2
    outliers = 0
    for i in range(n):
        t = i * dt
        stamp = int(round(t * 1e9))
        pn, pe, yaw = path(spec.speed_mps * t)
        roll = math.radians(2.0) * math.sin(0.21 * t)
        pitch = math.radians(1.5) * math.sin(0.13 * t + 1.0)
        depth = spec.depth_m + 0.2 * math.sin(0.05 * t)
        R_true = rot_from_rpy(roll, pitch, yaw)
        p_true = np.array([pn, pe, depth])
        T_true = gtsam.Pose3(gtsam.Rot3(R_true), p_true)
        truth.append((stamp, T_true))
        if prev_true is not None:
            v_world = (p_true - prev_true) / dt
            v_body = R_true.T @ v_world
            v_err = gm(v_err, spec.velocity_error_mps, spec.velocity_error_tau_s, 3)
            v_meas = (1 + spec.velocity_scale_error) * v_body + v_err
            yaw_err += rng.normal(0, math.sqrt(q_walk * dt)) + drift_rate * dt
            R_est_now = rot_from_rpy(roll, pitch, yaw + yaw_err)
            p_est = p_est + R_est_now @ v_meas * dt
            var_xy += (
                2 * spec.velocity_error_mps**2 * spec.velocity_error_tau_s * dt + (spec.speed_mps * dt) ** 2 * var_yaw
            )
            var_yaw += q_walk * dt + 2 * drift_rate**2 * t * dt  # d/dt (rate t)^2
        prev_true = p_true
        att = np.radians(spec.attitude_noise_deg)
        att_err = gm(att_err, att, 30.0, 2)
        depth_err = gm(depth_err, spec.depth_noise_m, 2.0, 1)
        r_e, p_e = roll + att_err[0], pitch + att_err[1]
        R_est = rot_from_rpy(r_e, p_e, yaw + yaw_err)
        z_est = depth + float(depth_err[0])
        pos_est = np.array([p_est[0], p_est[1], z_est])
        cov = np.diag([inflate * var_xy, inflate * var_xy, spec.depth_noise_m**2, att**2, att**2, inflate * var_yaw])
        q = gtsam.Rot3(R_est).toQuaternion()
        v_body_true = R_true.T @ (np.array(path(spec.speed_mps * (t + dt))[:2] + (depth,)) - p_true) / dt
        odometry.append(
            (
                stamp,
                msgs.Odometry(
                    header=msgs.header(stamp, "world"),
                    child_frame_id="body",
                    pose=msgs.PoseWithCovariance(
                        pose=msgs.Pose(
                            position=msgs.point(pos_est), orientation=msgs.quaternion((q.w(), q.x(), q.y(), q.z()))
                        ),
                        covariance=msgs.f64(cov, 36),
                    ),
                    twist=msgs.TwistWithCovariance(
                        twist=msgs.Twist(linear=msgs.vector3(v_body_true), angular=msgs.vector3((0, 0, 0))),
                        covariance=msgs.f64(twist_cov, 36),
                    ),
                ),
            )
        )
        if t + 1e-9 >= next_cam:
            next_cam += cam_period
            body = (objects - p_true) @ R_true  # (K, 3) body FRD
            rng_ = np.linalg.norm(body, axis=1)
            az = np.arctan2(body[:, 1], body[:, 0])
            el = np.arcsin(body[:, 2] / rng_)
            vis = (
                (body[:, 0] > 0)
                & (np.abs(az) < half_h)
                & (np.abs(el) < half_v)
                & (rng_ > spec.range_min_m)
                & (rng_ < spec.range_max_m)
            )
            idx = np.flatnonzero(vis)
            if idx.size > spec.max_objects_per_frame:
                idx = idx[np.argsort(rng_[idx])[: spec.max_objects_per_frame]]
            items = []
            for k in idx:
                a = az[k] + rng.normal(0, s_az)
                e = el[k] + rng.normal(0, s_el)
                r = rng_[k] + rng.normal(0, spec.sigma_range_m)
                if spec.outlier_rate and rng.uniform() < spec.outlier_rate:
                    r = rng.uniform(spec.range_min_m, spec.range_max_m)
                    outliers += 1
                p = r * np.array([math.cos(e) * math.cos(a), math.cos(e) * math.sin(a), math.sin(e)])
                c = _spherical_cov(p, s_az, s_el, spec.sigma_range_m)
                ev = _unit(emb[k] + spec.embedding_noise * _unit(rng.normal(size=spec.embedding_dim)))
                items.append(
                    msgs.ObjectMeasurement(
                        observation_index=len(items),
                        truth_id=int(k),
                        class_id=int(looks[k]),
                        bearing_rad=float(a),
                        elevation_rad=float(e),
                        range_m=float(r),
                        point_body=msgs.point(p),
                        covariance_body=msgs.f64(c, 9),
                        embedding_kind=spec.embedding_kind,
                        embedding_rows=1,
                        embedding=msgs.f32(ev),
                    )
                )
            if items:
                measurements.append(
                    (
                        stamp,
                        msgs.ObjectMeasurements(
                            header=msgs.header(stamp, "body"),
                            sonar_stamp_ns=stamp,
                            unranged_count=0,
                            measurements=items,
                        ),
                    )
                )
    stats = {
        "duration_s": duration,
        "perimeter_m": perimeter,
        "outliers": outliers,
        "observations": sum(len(m.measurements) for _, m in measurements),
    }
    return SyntheticDive(spec, truth, odometry, measurements, objects, looks, emb, stats)


# --- APE (tiny, internal) ---------------------------------------------------------------------


def ape_rmse(est: np.ndarray, ref: np.ndarray, align: bool = True) -> float:
    """Absolute position error RMSE (m) of (N, 3) estimated vs reference positions (after an SE(3) Umeyama
    alignment, :func:`onboard.frames.umeyama_se3`, unless ``align`` is False)."""
    est, ref = np.asarray(est, float), np.asarray(ref, float)
    if align:
        R, t = umeyama_se3(est, ref)
        est = est @ R.T + t
    return float(np.sqrt(np.mean(np.sum((est - ref) ** 2, axis=1))))
