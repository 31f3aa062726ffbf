"""Navigation sensor models: IMU, autopilot attitude, Bar30 pressure, Water Linked A50 DVL, absolute fixes.

Each model is stateful (bias random walks, lock-loss episodes) and is sampled with increasing
times in batches: ``model.sample(times)``. Offline writers call it once per stream over the whole
run; live emulators call it in small batches. Randomness comes from a generator seeded by
(scenario seed, sensor name), so output is reproducible.

Frames and units: body FRD, world NED, SI units. Specific force is ``R^T (a - g)`` with
``g = (0, 0, +9.80665)`` in NED, so a level vehicle at rest reads ``(0, 0, -9.81)``.
"""

from __future__ import annotations

import math
import zlib
from dataclasses import dataclass

import numpy as np

from onboard.harness.sim.scenario import Scenario, sensor_mount_transform
from onboard.harness.sim.trajectory import Trajectory
from onboard.harness.sim.world import World
from onboard.frames import RigidTransform, rot_from_rpy_batch

GRAVITY = 9.80665
# A50 beam geometry: four beams 22.5 deg off vertical, at 45, 135, 225, 315 deg around z
A50_BEAM_TILT = math.radians(22.5)
A50_BEAM_AZ = np.radians([45.0, 135.0, 225.0, 315.0])


def sensor_rng(seed: int, name: str) -> np.random.Generator:
    return np.random.default_rng([seed, zlib.crc32(name.encode())])


@dataclass
class ImuSample:
    t: np.ndarray
    gyro: np.ndarray  # (N, 3) rad/s body FRD
    accel: np.ndarray  # (N, 3) specific force m/s^2 body FRD
    gyro_bias: np.ndarray
    accel_bias: np.ndarray


class ImuModel:
    """Gyro and accelerometer with white noise and bias random walk (densities as in the EKF config)."""

    def __init__(self, scenario: Scenario, traj: Trajectory, name: str = "imu") -> None:
        self.spec = scenario.imu
        self.traj = traj
        self.rng = sensor_rng(scenario.seed, name)
        self.bg = self.rng.normal(0.0, self.spec.gyro_bias_init_rps, 3)
        self.ba = self.rng.normal(0.0, self.spec.accel_bias_init_mps2, 3)
        self.t_last: float | None = None

    def sample(self, t: np.ndarray) -> ImuSample:
        t = np.asarray(t, dtype=np.float64)
        st = self.traj.state(t)
        g = np.array([0.0, 0.0, GRAVITY])
        f_true = np.einsum("nji,nj->ni", st.R, st.accel_world - g)
        dt = np.diff(np.concatenate(([t[0] - 1.0 / self.spec.rate_hz if self.t_last is None else self.t_last], t)))
        dt = np.maximum(dt, 1e-6)
        sq = np.sqrt(dt)[:, None]
        n = t.size
        bg = self.bg + np.cumsum(self.spec.gyro_bias_walk * sq * self.rng.standard_normal((n, 3)), axis=0)
        ba = self.ba + np.cumsum(self.spec.accel_bias_walk * sq * self.rng.standard_normal((n, 3)), axis=0)
        rate = 1.0 / dt[:, None]
        gyro = st.omega_body + bg + self.spec.gyro_noise_rps * np.sqrt(rate) * self.rng.standard_normal((n, 3))
        accel = f_true + ba + self.spec.accel_noise_mps2 * np.sqrt(rate) * self.rng.standard_normal((n, 3))
        self.bg, self.ba, self.t_last = bg[-1], ba[-1], float(t[-1])
        return ImuSample(t, gyro, accel, bg, ba)


class MagneticDisturbance:
    """Heading error (rad) of a compass over a pool with rebar and steel: a smooth, seeded field of position.

    The sum of ``components`` plane-wave sinusoids over the horizontal position (world NED x, y in
    metres) with random directions, random phases and wavelengths within +-30 % of ``wavelength_m``,
    scaled so that the field's RMS over the plane is ``rms_deg``. The same vehicle position always
    gives the same error, so repeated laps see the same disturbance and, since it is not constant
    along a lap, dead-reckoned loops do not close.
    """

    def __init__(self, rms_deg: float, wavelength_m: float, components: int, rng: np.random.Generator) -> None:
        self.amplitude = math.radians(rms_deg) * math.sqrt(2.0 / components)
        direction = rng.uniform(0.0, 2 * math.pi, components)
        k = 2 * math.pi / (wavelength_m * rng.uniform(0.7, 1.3, components))
        self.k = np.column_stack([k * np.cos(direction), k * np.sin(direction)])  # (K, 2) rad/m
        self.phase = rng.uniform(0.0, 2 * math.pi, components)

    def __call__(self, xy: np.ndarray) -> np.ndarray:
        """Heading error (rad) at (N, 2) world positions (north, east in metres)."""
        return self.amplitude * np.sin(np.asarray(xy, float)[:, :2] @ self.k.T + self.phase).sum(axis=1)


class AttitudeModel:
    """The autopilot's attitude estimate: truth plus noise and heading errors.

    Heading error = white noise (``heading_sigma_deg``) + a constant compass error
    (``heading_bias_deg``) + the pool's magnetic disturbance at the vehicle's position
    (:class:`MagneticDisturbance`, ``magnetic_disturbance_deg`` RMS) + a slow drift
    (``heading_walk_deg_per_sqrt_min``: the autopilot's gyro-bias-like drift that the disturbed
    compass does not pin down at once; a random walk at short times, bounded by the compass over
    ``heading_walk_correlation_min``). The disturbance and the walk draw from their own seeded generators,
    so with both at zero the output is exactly the white-noise-and-bias model.
    """

    def __init__(self, scenario: Scenario, traj: Trajectory, name: str = "attitude") -> None:
        self.spec = scenario.attitude
        self.traj = traj
        self.rng = sensor_rng(scenario.seed, name)
        s = self.spec
        # the field belongs to the pool (its own seed), not to the run or one sensor instance
        self.field = (
            MagneticDisturbance(
                s.magnetic_disturbance_deg,
                s.magnetic_wavelength_m,
                s.magnetic_components,
                sensor_rng(s.magnetic_seed, "magnetic_field"),
            )
            if s.magnetic_disturbance_deg > 0
            else None
        )
        self.walk_rng = sensor_rng(scenario.seed, name + ".heading_walk")
        self.walk_rad = 0.0
        self.t_last: float | None = None

    def heading_error(self, t: np.ndarray, position: np.ndarray) -> np.ndarray:
        """Systematic heading error (rad) at times ``t`` (increasing, after the last call) and positions (N, 3).

        Magnetic disturbance plus random walk; advances the walk's state (white noise and the
        constant bias are added in :meth:`sample`).
        """
        t = np.asarray(t, dtype=np.float64)
        err = self.field(position) if self.field is not None else np.zeros(t.size)
        q = math.radians(self.spec.heading_walk_deg_per_sqrt_min) / math.sqrt(60.0)  # rad/sqrt(s)
        if q > 0 and t.size:
            t_prev = t[0] if self.t_last is None else self.t_last
            dt = np.maximum(np.diff(np.concatenate(([t_prev], t))), 0.0)
            steps = self.walk_rng.standard_normal(t.size)
            tau = 60.0 * self.spec.heading_walk_correlation_min
            if tau <= 0:  # pure random walk
                walk = self.walk_rad + np.cumsum(q * np.sqrt(dt) * steps)
            else:  # exact first-order Gauss-Markov steps: x' = a x + q sqrt(tau/2 (1 - a^2)) n, a = exp(-dt/tau)
                a = np.exp(-dt / tau)
                kick = q * np.sqrt(0.5 * tau * (1.0 - a * a)) * steps
                walk = np.empty(t.size)
                x = self.walk_rad
                for i in range(t.size):
                    x = a[i] * x + kick[i]
                    walk[i] = x
            self.walk_rad = float(walk[-1])
            err = err + walk
        if t.size:
            self.t_last = float(t[-1])
        return err

    def sample(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(rpy (N, 3) rad, world_R_body (N, 3, 3)) as the autopilot reports them."""
        p, rpy = self.traj.pose(t)
        s = self.spec
        n = rpy.shape[0]
        noise = np.column_stack(
            [
                self.rng.normal(0, math.radians(s.roll_pitch_sigma_deg), n),
                self.rng.normal(0, math.radians(s.roll_pitch_sigma_deg), n),
                self.rng.normal(0, math.radians(s.heading_sigma_deg), n) + math.radians(s.heading_bias_deg),
            ]
        )
        noise[:, 2] += self.heading_error(t, p)
        out = rpy + noise
        out[:, 2] = (out[:, 2] + math.pi) % (2 * math.pi) - math.pi
        return out, rot_from_rpy_batch(out[:, 0], out[:, 1], out[:, 2])


class PressureModel:
    """Bar30 absolute pressure at the body origin: atmosphere + rho g depth + noise, Pa."""

    def __init__(self, scenario: Scenario, traj: Trajectory, name: str = "pressure") -> None:
        self.spec = scenario.pressure
        self.water = scenario.water
        self.traj = traj
        self.rng = sensor_rng(scenario.seed, name)

    def sample(self, t: np.ndarray) -> np.ndarray:
        p, _rpy = self.traj.pose(t)
        depth = p[:, 2]
        pa = self.water.atmospheric_pressure_pa + self.water.density_kgm3 * GRAVITY * depth
        return pa + self.rng.normal(0, self.spec.sigma_pa, depth.shape)


@dataclass
class DvlSample:
    t: np.ndarray
    velocity_body: np.ndarray  # (N, 3) m/s, velocity of the transducer over the floor, body FRD (via the nominal mount)
    velocity_dvl: np.ndarray  # (N, 3) as the device reports it, in its own (truly mounted) frame
    valid: np.ndarray  # (N,) bool
    fom: np.ndarray  # (N,) m/s
    altitude: np.ndarray  # (N,) m, -1 when invalid
    beam_distance: np.ndarray  # (N, 4) m along each beam, -1 when no return
    beam_velocity: np.ndarray  # (N, 4) m/s along each beam
    sigma: np.ndarray  # (N,) velocity 1-sigma per axis


class DvlModel:
    """A50 bottom track: the transducer's velocity (lever arm included) with errors, noise, FOM and lock losses.

    Systematic errors: the reported velocity is ``(1 + scale_error_percent / 100)`` times the true one
    (sound-speed and beam-angle error; the A50's long-term accuracy is about +-1 %), and the transducer
    is really mounted ``mount_yaw_error_deg`` further round body z than ``dvl.mount`` (the mount OASIS
    is configured with), so ``velocity_dvl`` is in the true device frame and ``velocity_body`` is that
    vector rotated into the body by the *nominal* mount, as a driver does it. ``body_T_dvl`` is the
    nominal mount, ``body_T_dvl_true`` the real one (beams are cast from it).

    Altitude and the four beam distances come from casting the beams into the world (floor and
    objects). Lock is lost above ``max_altitude_m``, below ``min_altitude_m``, when a beam
    has no return, and during random dropout episodes (Poisson starts, exponential lengths).
    """

    def __init__(self, scenario: Scenario, traj: Trajectory, world: World, name: str = "dvl") -> None:
        self.spec = scenario.dvl
        self.traj = traj
        self.world = world
        self.rng = sensor_rng(scenario.seed, name)
        self.body_T_dvl = RigidTransform.from_config(sensor_mount_transform(self.spec.mount))
        err = math.radians(self.spec.mount_yaw_error_deg)
        c, s_ = math.cos(err), math.sin(err)
        self.body_T_dvl_true = RigidTransform(
            self.body_T_dvl.R @ np.array([[c, -s_, 0.0], [s_, c, 0.0], [0.0, 0.0, 1.0]]), self.body_T_dvl.t.copy()
        )
        self.scale = 1.0 + self.spec.scale_error_percent / 100.0
        b = np.column_stack(
            [
                np.sin(A50_BEAM_TILT) * np.cos(A50_BEAM_AZ),
                np.sin(A50_BEAM_TILT) * np.sin(A50_BEAM_AZ),
                np.full(4, np.cos(A50_BEAM_TILT)),
            ]
        )
        self.beams_dvl = b  # unit vectors in the DVL frame
        self._drop_end = -1.0
        self._next_drop = self._draw_gap(0.0)

    def _draw_gap(self, t0: float) -> float:
        rate = self.spec.dropout_rate_per_min / 60.0
        return math.inf if rate <= 0 else t0 + self.rng.exponential(1.0 / rate)

    def sample(self, t: np.ndarray) -> DvlSample:
        t = np.asarray(t, dtype=np.float64)
        st = self.traj.state(t)
        n = t.size
        r = self.body_T_dvl.t
        v_point_body = st.velocity_body + np.cross(st.omega_body, r)
        # beams into the world
        R_wd = np.einsum("nij,jk->nik", st.R, self.body_T_dvl_true.R)
        origins = st.position + np.einsum("nij,j->ni", st.R, r)
        dirs = np.einsum("nij,bj->nbi", R_wd, self.beams_dvl).reshape(-1, 3).T  # (3, 4N)
        o_rep = np.repeat(origins, 4, axis=0).T
        dist, _nrm, _obj, _refl = self.world.cast(o_rep, np.ascontiguousarray(dirs))
        dist = dist.reshape(n, 4)
        ok_beam = np.isfinite(dist) & (dist < self.spec.max_altitude_m / math.cos(A50_BEAM_TILT))
        altitude = np.where(ok_beam, dist * math.cos(A50_BEAM_TILT), np.nan).mean(axis=1)
        # dropout episodes
        dropped = np.zeros(n, dtype=bool)
        for i, ti in enumerate(t):
            while ti >= self._next_drop:
                self._drop_end = self._next_drop + self.rng.exponential(self.spec.dropout_mean_s)
                self._next_drop = self._draw_gap(self._drop_end)
            dropped[i] = ti < self._drop_end
        valid = (
            ok_beam.all(axis=1)
            & ~dropped
            & (altitude > self.spec.min_altitude_m)
            & (altitude < self.spec.max_altitude_m)
        )
        sigma = self.spec.sigma_mps * (1.0 + 0.05 * np.nan_to_num(altitude, nan=0.0))
        noise = self.rng.standard_normal((n, 3)) * sigma[:, None]
        # what the device measures (its true frame, scale error), rotated into the body by the nominal mount
        R_err = self.body_T_dvl.R @ self.body_T_dvl_true.R.T
        v_body = self.scale * v_point_body @ R_err.T + noise
        fom = np.abs(sigma * math.sqrt(3) * (1.0 + 0.2 * self.rng.standard_normal(n)))
        v_body = np.where(valid[:, None], v_body, 0.0)
        fom = np.where(valid, fom, 2.0 * 0.4)
        v_dvl = v_body @ self.body_T_dvl.R  # body -> DVL frame
        beam_v = v_dvl @ self.beams_dvl.T
        return DvlSample(
            t, v_body, v_dvl, valid, fom, np.where(valid, altitude, -1.0), np.where(ok_beam, dist, -1.0), beam_v, sigma
        )


class FixModel:
    """Absolute position fixes (iLBL / USBL) of the body origin in world NED, with dropouts."""

    def __init__(self, scenario: Scenario, traj: Trajectory, name: str = "fix") -> None:
        self.spec = scenario.fix
        self.traj = traj
        self.rng = sensor_rng(scenario.seed, name)

    def sample(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(positions (N, 3), present (N,) bool)."""
        p, _ = self.traj.pose(t)
        n = p.shape[0]
        s = self.spec
        noise = self.rng.standard_normal((n, 3)) * np.array([s.sigma_m, s.sigma_m, s.sigma_z_m])
        present = self.rng.random(n) >= s.dropout_probability
        return p + noise, present


class DeadReckoning:
    """The A50's own dead reckoning (``position_local``): integrates its velocity in the frame at reset."""

    def __init__(self) -> None:
        self.reset_pending = True
        self.pos = np.zeros(3)
        self.R0: np.ndarray | None = None
        self.t_last: float | None = None
        self.yaw_drift = 0.0

    def reset(self) -> None:
        self.reset_pending = True

    def update(self, t: float, v_dvl: np.ndarray, valid: bool, R_wd: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Advance with one velocity report; returns (position m, (roll, pitch, yaw) rad) in the reset frame."""
        if self.reset_pending or self.R0 is None:
            self.R0 = R_wd.copy()
            self.pos = np.zeros(3)
            self.reset_pending = False
            self.t_last = t
            self.yaw_drift = 0.0
        dt = max(0.0, t - (self.t_last if self.t_last is not None else t))
        self.t_last = t
        R_rel = self.R0.T @ R_wd
        self.yaw_drift += math.radians(0.2 / 60.0) * dt  # 0.2 deg/min gyro drift
        c, s = math.cos(self.yaw_drift), math.sin(self.yaw_drift)
        Rz = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])
        R_rel = Rz @ R_rel
        if valid:
            self.pos = self.pos + R_rel @ v_dvl * dt
        roll = math.atan2(R_rel[2, 1], R_rel[2, 2])
        pitch = math.asin(max(-1.0, min(1.0, -R_rel[2, 0])))
        yaw = math.atan2(R_rel[1, 0], R_rel[0, 0])
        return self.pos.copy(), np.array([roll, pitch, yaw])
