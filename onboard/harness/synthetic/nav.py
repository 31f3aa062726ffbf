"""Synthetic navigation sensor streams from an analytic dive with known truth (tests and benchmarks).

The vehicle follows commanded body-FRD velocity and body rates (a lawnmower: straight legs joined by smooth
180-degree turns, with heave, sway and small roll/pitch oscillations). Truth is integrated at 1 kHz; the IMU
(gyro + specific force, body FRD, with constant biases and white noise of the configured densities), DVL
(velocity of the transducer point in body FRD, lever arm included), pressure, autopilot attitude and absolute
fixes are sampled from it and built as the bus messages the EKF consumes. Not a simulator of the vehicle's
physics (that is onboard/harness/sim); a generator of consistent measurements for checking the filter's math.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from onboard.bus import types as msgs
from onboard.frames import quat_from_rot, quat_from_rpy, rpy_from_rot, so3_exp

NS = 1_000_000_000
G = 9.80665
RHO = 997.0
P_ATM = 101325.0


@dataclass(frozen=True)
class SensorNoise:
    """Noise of the synthetic sensors (densities like the EKF config; biases are constant)."""

    gyro_density: float = 0.002  # rad/s/sqrt(Hz)
    accel_density: float = 0.02  # m/s^2/sqrt(Hz)
    gyro_bias: tuple[float, float, float] = (0.002, -0.0015, 0.001)  # rad/s
    accel_bias: tuple[float, float, float] = (0.03, -0.02, 0.04)  # m/s^2
    dvl_sigma: float = 0.01  # m/s
    depth_sigma: float = 0.02  # m
    attitude_sigma: float = math.radians(1.0)
    heading_sigma: float = math.radians(3.0)
    heading_bias_sigma: float = math.radians(2.0)  # a constant compass error drawn once per dive
    fix_sigma: float = 0.3  # m


def smoothstep(x: float) -> float:
    x = min(1.0, max(0.0, x))
    return x * x * (3.0 - 2.0 * x)


@dataclass(frozen=True)
class Lawnmower:
    """Commanded motion: legs of ``leg_s`` at ``speed``, 180-degree turns of ``turn_s`` alternating sides."""

    speed: float = 0.5
    leg_s: float = 30.0
    turn_s: float = 10.0
    ramp_s: float = 5.0
    heave_amp: float = 0.05
    sway_amp: float = 0.03
    tilt_rate_amp: float = 0.02

    def yaw_rate(self, t: float) -> float:
        period = self.leg_s + self.turn_s
        k, tau = divmod(t, period)
        tau -= self.leg_s
        if tau < 0:
            return 0.0
        sign = 1.0 if int(k) % 2 == 0 else -1.0
        return sign * (math.pi / self.turn_s) * (1.0 - math.cos(2.0 * math.pi * tau / self.turn_s))

    def body_velocity(self, t: float) -> np.ndarray:
        u = self.speed * smoothstep(t / self.ramp_s) if self.ramp_s > 0 else self.speed
        return np.array(
            [u, self.sway_amp * math.sin(2 * math.pi * t / 13.0), self.heave_amp * math.sin(2 * math.pi * t / 40.0)]
        )

    def body_rate(self, t: float) -> np.ndarray:
        a = self.tilt_rate_amp
        return np.array([a * math.sin(2 * math.pi * t / 7.0), a * math.cos(2 * math.pi * t / 9.0), self.yaw_rate(t)])


@dataclass
class SyntheticDive:
    """Messages in stamp order plus the truth at every IMU stamp."""

    messages: list[tuple[str, int, object]]
    truth_t_ns: np.ndarray
    truth_p: np.ndarray  # (N, 3) world NED
    truth_v: np.ndarray  # (N, 3) world NED
    truth_R: np.ndarray  # (N, 3, 3) world_R_body
    distance_m: float
    heading_bias_rad: float = 0.0

    def truth_at(self, stamp_ns: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(p, v, R) of the truth sample at (or just before) ``stamp_ns``."""
        i = int(np.searchsorted(self.truth_t_ns, stamp_ns, side="right")) - 1
        i = max(0, i)
        return self.truth_p[i], self.truth_v[i], self.truth_R[i]


def _inside(t: float, windows: list[tuple[float, float]]) -> bool:
    return any(a <= t < b for a, b in windows)


def _integrate(
    motion: Lawnmower, p: np.ndarray, R: np.ndarray, t: float, t_end: float, h: float, distance: float
) -> tuple[np.ndarray, np.ndarray, float, float]:
    """Midpoint-rule truth integration from t to t_end (position with the mid-step attitude)."""
    while t < t_end - 1e-12:
        step = min(h, t_end - t)
        tm = t + 0.5 * step
        half = so3_exp(motion.body_rate(tm) * (0.5 * step))
        Rm = R @ half
        dp = Rm @ motion.body_velocity(tm) * step
        distance += math.sqrt(float(dp @ dp))
        p = p + dp
        R = Rm @ half
        t += step
    return p, R, t, distance


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return np.array([a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]])


def simulate(
    duration_s: float = 60.0,
    *,
    seed: int = 0,
    noise: SensorNoise = SensorNoise(),
    motion: Lawnmower = Lawnmower(),
    imu_hz: float = 100.0,
    dvl_hz: float = 10.0,
    depth_hz: float = 10.0,
    attitude_hz: float = 20.0,
    fix_hz: float = 0.0,
    start_depth_m: float = 5.0,
    start_yaw_rad: float = 0.5,
    dvl_lever_m: tuple[float, float, float] = (-0.05, 0.0, 0.15),
    dvl_lost: list[tuple[float, float]] | None = None,
    dvl_bad_fom: list[float] | None = None,
    imu_gaps: list[tuple[float, float]] | None = None,
    fix_outliers: dict[int, float] | None = None,
    attitude: bool = True,
    truth_stream: bool = False,
    extra: Callable[[float, np.ndarray, np.ndarray, np.ndarray], list[tuple[str, int, object]]] | None = None,
) -> SyntheticDive:
    """Generate a dive. Times in seconds; windows are [start, end). ``fix_outliers`` maps a fix index to an
    offset in metres added to that fix (north)."""
    rng = np.random.default_rng(seed)
    dvl_lost = dvl_lost or []
    dvl_bad_fom = dvl_bad_fom or []
    imu_gaps = imu_gaps or []
    fix_outliers = fix_outliers or {}
    lever = np.array(dvl_lever_m)
    heading_bias = float(rng.normal(0.0, noise.heading_bias_sigma)) if noise.heading_bias_sigma > 0 else 0.0
    bg, ba = np.array(noise.gyro_bias), np.array(noise.accel_bias)
    g = np.array([0.0, 0.0, G])
    h = 5e-3  # truth step (midpoint rule; a few times finer than the EKF's own integration)
    sub = max(1, int(math.ceil(1.0 / (imu_hz * h))))
    dt_imu = 1.0 / imu_hz
    h = dt_imu / sub
    n_imu = int(duration_s * imu_hz) + 1

    p = np.array([0.0, 0.0, start_depth_m])
    R = so3_exp(np.array([0.0, 0.0, start_yaw_rad]))
    out: list[tuple[str, int, object]] = []
    tt, tp, tv, tR = [], [], [], []
    distance = 0.0

    def vdot(t: float) -> np.ndarray:
        e = 1e-5
        return (motion.body_velocity(t + e) - motion.body_velocity(t - e)) / (2 * e)

    # sensor schedules (stamps with small offsets so measurements fall inside IMU intervals)
    def schedule(rate: float, offset: float) -> list[float]:
        return [] if rate <= 0 else list(np.arange(offset, duration_s, 1.0 / rate))

    dvl_t, depth_t, att_t, fix_t = (
        schedule(dvl_hz, 0.0037),
        schedule(depth_hz, 0.0061),
        schedule(attitude_hz, 0.0023) if attitude else [],
        schedule(fix_hz, 0.5),
    )
    queues = {"dvl": dvl_t, "depth": depth_t, "att": att_t, "fix": fix_t}
    idx = {k: 0 for k in queues}
    fix_count = 0
    t = 0.0
    for k in range(n_imu):
        t_k = k * dt_imu
        # emit the slower sensors whose stamps fall in (t - dt, t_k], sampled at the previous truth (exact enough
        # at these offsets: we integrate truth to their stamps below)
        while True:
            nxt = min(((queues[q][idx[q]], q) for q in queues if idx[q] < len(queues[q])), default=None)
            if nxt is None or nxt[0] > t_k:
                break
            ts, q = nxt
            # integrate truth to ts
            p, R, t, distance = _integrate(motion, p, R, t, ts, h, distance)
            idx[q] += 1
            stamp = int(round(ts * NS))
            vb, wb = motion.body_velocity(ts), motion.body_rate(ts)
            if q == "dvl":
                lost = _inside(ts, dvl_lost)
                bad = any(abs(ts - b) < 0.5 / dvl_hz for b in dvl_bad_fom)
                v_meas = vb + _cross(wb, lever) + rng.normal(0.0, noise.dvl_sigma, 3)
                if bad:
                    v_meas = v_meas + np.array([1.5, -1.0, 0.5])
                cov = np.eye(3) * (noise.dvl_sigma**2 if not lost else 100.0)
                out.append(
                    (
                        "dvl/velocity",
                        stamp,
                        msgs.DvlVelocity(
                            header=msgs.header(stamp, "body"),
                            velocity=msgs.vector3(np.zeros(3) if lost else v_meas),
                            covariance=msgs.f64(cov, 9),
                            valid=not lost,
                            figure_of_merit_mps=0.5 if bad else 0.002,
                            altitude_m=3.0,
                            source="sim",
                        ),
                    )
                )
            elif q == "depth":
                pressure = P_ATM + RHO * G * (p[2] + rng.normal(0.0, noise.depth_sigma))
                out.append(
                    (
                        "autopilot/pressure",
                        stamp,
                        msgs.FluidPressure(
                            header=msgs.header(stamp, "body"), fluid_pressure=float(pressure), variance=0.0
                        ),
                    )
                )
            elif q == "att":
                r, pi, y = rpy_from_rot(R)
                qm = quat_from_rpy(
                    r + rng.normal(0, noise.attitude_sigma),
                    pi + rng.normal(0, noise.attitude_sigma),
                    y + heading_bias + rng.normal(0, noise.heading_sigma),
                )
                out.append(
                    (
                        "autopilot/attitude",
                        stamp,
                        msgs.QuaternionStamped(header=msgs.header(stamp, "world"), quaternion=msgs.quaternion(qm)),
                    )
                )
            elif q == "fix":
                pf = p + rng.normal(0.0, noise.fix_sigma, 3)
                if fix_count in fix_outliers:
                    pf = pf + np.array([fix_outliers[fix_count], 0.0, 0.0])
                fix_count += 1
                cov = np.full(36, 0.0)
                cov[0] = cov[7] = cov[14] = noise.fix_sigma**2
                cov[21] = cov[28] = cov[35] = -1.0
                out.append(
                    (
                        "nav/fix",
                        stamp,
                        msgs.PoseWithCovarianceStamped(
                            header=msgs.header(stamp, "world"),
                            pose=msgs.PoseWithCovariance(
                                pose=msgs.Pose(position=msgs.point(pf), orientation=msgs.quaternion((1, 0, 0, 0))),
                                covariance=msgs.f64(cov, 36),
                            ),
                        ),
                    )
                )
        p, R, t, distance = _integrate(motion, p, R, t, t_k, h, distance)
        stamp = int(round(t_k * NS))
        vb, wb = motion.body_velocity(t_k), motion.body_rate(t_k)
        tt.append(stamp), tp.append(p.copy()), tv.append(R @ vb), tR.append(R.copy())
        if truth_stream and k % 2 == 0:
            out.append(
                (
                    "sim/truth_pose",
                    stamp,
                    msgs.Odometry(
                        header=msgs.header(stamp, "world"),
                        child_frame_id="body",
                        pose=msgs.PoseWithCovariance(
                            pose=msgs.Pose(position=msgs.point(p), orientation=msgs.quaternion(quat_from_rot(R))),
                            covariance=msgs.f64(np.zeros(36)),
                        ),
                        twist=msgs.TwistWithCovariance(
                            twist=msgs.Twist(linear=msgs.vector3(vb), angular=msgs.vector3(wb)),
                            covariance=msgs.f64(np.zeros(36)),
                        ),
                    ),
                )
            )
        if _inside(t_k, imu_gaps):
            continue
        f_b = _cross(wb, vb) + vdot(t_k) - R.T @ g
        gyro = wb + bg + rng.normal(0.0, noise.gyro_density * math.sqrt(imu_hz), 3)
        accel = f_b + ba + rng.normal(0.0, noise.accel_density * math.sqrt(imu_hz), 3)
        out.append(
            (
                "autopilot/imu",
                stamp,
                msgs.Imu(
                    header=msgs.header(stamp, "body"),
                    orientation=msgs.quaternion((1, 0, 0, 0)),
                    orientation_covariance=msgs.f64([-1.0] + [0.0] * 8, 9),
                    angular_velocity=msgs.vector3(gyro),
                    angular_velocity_covariance=msgs.f64(np.eye(3).ravel() * (noise.gyro_density**2 * imu_hz), 9),
                    linear_acceleration=msgs.vector3(accel),
                    linear_acceleration_covariance=msgs.f64(np.eye(3).ravel() * (noise.accel_density**2 * imu_hz), 9),
                ),
            )
        )
        if extra is not None:
            out.extend(extra(t_k, p, R, vb))
    out.sort(key=lambda m: m[1])
    return SyntheticDive(
        out, np.array(tt, dtype=np.int64), np.array(tp), np.array(tv), np.array(tR), distance, heading_bias
    )


@dataclass
class EkfRun:
    """The odometry an EKF produced over a dive, with the matching truth."""

    stamps: list[int] = field(default_factory=list)
    odometry: list[object] = field(default_factory=list)


def run_ekf(component, dive: SyntheticDive, *, on_output: Callable[[object], None] | None = None) -> EkfRun:
    """Feed a dive's messages (in order) to an EKF component and collect its nav/odometry output."""
    run = EkfRun()
    for stream, _stamp, msg in dive.messages:
        for name, out in component.handle(stream, msg):
            if name == "nav/odometry":
                run.stamps.append(msgs.stamp_ns(out))
                run.odometry.append(out)
                if on_output is not None:
                    on_output(out)
    return run


def synthetic_ping(
    stamp_ns: int,
    *,
    n_ranges: int = 600,
    range_resolution_m: float = 0.01,
    bearings_rad: np.ndarray | None = None,
    targets: tuple[tuple[float, float, float], ...] = (),
    bits: int = 8,
    vertical_aperture_rad: float = math.radians(20.0),
    background: float = 0.0,
    ping_id: int = 0,
    spread: int = 0,
) -> object:
    """A ``SonarPing`` with point returns: ``targets`` = (range m, bearing rad, intensity in [0, 1]) each, put in
    the row containing the range (row i covers [i, i + 1) * resolution) and the nearest beam, and at half
    intensity on the ``spread`` rows/beams around it. Default: 256 beams over +-65 deg (M750d low frequency)."""
    b = np.linspace(math.radians(-65.0), math.radians(65.0), 256) if bearings_rad is None else np.asarray(bearings_rad)
    full = 255 if bits == 8 else 65535
    img = np.full((n_ranges, b.size), background * full, dtype=np.float64)
    for r, bearing, value in targets:
        i = int(math.floor(r / range_resolution_m))
        j = int(np.argmin(np.abs(b - bearing)))
        for di in range(-spread, spread + 1):
            for dj in range(-spread, spread + 1):
                ii, jj = i + di, j + dj
                if 0 <= ii < n_ranges and 0 <= jj < b.size:
                    img[ii, jj] = max(img[ii, jj], value * full * (1.0 if di == dj == 0 else 0.5))
    dtype = np.uint8 if bits == 8 else np.dtype("<u2")
    raw = np.round(img).astype(dtype).tobytes()
    return msgs.SonarPing(
        header=msgs.header(stamp_ns, "sonar"),
        device_model="M750d",
        device_id=1,
        ping_id=ping_id,
        master_mode=1,
        frequency_hz=750e3,
        speed_of_sound_mps=1500.0,
        range_m=n_ranges * range_resolution_m,
        range_resolution_m=range_resolution_m,
        gain_percent=50.0,
        horizontal_aperture_rad=float(b[-1] - b[0]),
        vertical_aperture_rad=vertical_aperture_rad,
        n_ranges=n_ranges,
        n_beams=int(b.size),
        bearings_rad=msgs.f32(b),
        bytes_per_sample=1 if bits == 8 else 2,
        image=msgs.u8(raw),
        row_gains=msgs.f32([]),
    )
