"""The inertial navigation filter: a 16-state error-state EKF on filterpy's ``ExtendedKalmanFilter``.

State (nominal, what is reported):
    p      position of the body reference point in world NED, metres (z = depth, origin at the surface)
    v      velocity of the body reference point in world NED, m/s
    R      attitude world_R_body (FRD body to NED world), kept as a rotation matrix
    b_g    gyro bias, body FRD, rad/s
    b_a    accelerometer bias, body FRD, m/s^2
    b_h    heading error of the autopilot attitude (compass), rad: constant, or first-order Gauss-Markov

Filter vector ``x`` (16) = [p, v, dtheta, b_g, b_a, b_h] and covariance ``P`` (16x16) in that order. The attitude
slot holds the *error* ``dtheta`` with ``R_true = R @ so3_exp(dtheta)`` (a body-frame, right perturbation, the
convention of gtsam's Rot3). After every update the error is folded into ``R`` and reset to zero
(multiplicative EKF). Why not Euler angles in the state: their kinematics divide by cos(pitch), so the filter
breaks down near pitch +-90 deg and the error of a wrapped yaw is awkward; the error-state is small, additive and
regular everywhere. Euler angles appear only in the autopilot *measurement*, which is skipped near the singular
pitch (``max_euler_pitch_deg``).

Models (all continuous-time noise densities, integrated over each interval):
    p' = v,  v' = R (f_m - b_a - n_a) + g,  R' = R [w_m - b_g - n_g]x,  b_g' = n_bg,  b_a' = n_ba,
    b_h' = -b_h / tau_h + n_h   (tau_h = inf: a constant)
with g = (0, 0, +9.81) in NED and f_m the specific force (an IMU at rest and level reads (0, 0, -g)).
The autopilot heading is modelled as yaw + b_h + white noise. A compass near steel and rebar is off by an
error that is constant over seconds and changes over tens of metres; treated as white noise it would be
averaged down by every heading sample (20-50 Hz) into a heading the filter believes to a tenth of a degree.
``b_h`` carries that error: a first-order Gauss-Markov process of stationary 1-sigma ``heading_bias_sigma``
and correlation time ``tau_h`` (its discrete step: ``b_h <- exp(-dt/tau_h) b_h``, variance
``sigma^2 (1 - exp(-2 dt/tau_h))`` added), so averaging helps only across correlation times. With the DVL
only, b_h is unobservable; the EKF component then masks its gain (a Schmidt "consider" state) so its
variance follows the model exactly and the heading (and hence position) covariance stays honest; with
absolute fixes b_h becomes observable and is estimated.

filterpy: ``predict(u)`` calls the overridden :meth:`predict_x` (nominal integration, sets ``F`` and ``Q``) and
then ``P = F P F^T + Q``; updates go through filterpy's ``update`` (Joseph form), or through the masked
Joseph update here when some states must not be corrected (e.g. DVL updates that leave the position alone).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from filterpy.kalman import ExtendedKalmanFilter

from onboard.frames import rpy_from_rot, skew, so3_exp

P_, V_, TH, BG, BA = slice(0, 3), slice(3, 6), slice(6, 9), slice(9, 12), slice(12, 15)
HB = 15
DIM = 16
I3 = np.eye(3)
_DIAG = np.arange(DIM)
_PV = (np.arange(0, 3), np.arange(3, 6))
_VP = (np.arange(3, 6), np.arange(0, 3))


@dataclass(frozen=True)
class InsNoise:
    """Process noise densities."""

    gyro: float  # rad/s/sqrt(Hz)
    accel: float  # m/s^2/sqrt(Hz)
    gyro_bias_walk: float  # rad/s^2/sqrt(Hz)
    accel_bias_walk: float  # m/s^3/sqrt(Hz)
    coast_accel: float  # m/s^2/sqrt(Hz), velocity random walk when coasting without IMU
    coast_rate: float  # rad/s/sqrt(Hz), attitude random walk when coasting without IMU
    heading_bias_sigma: float = 0.0  # rad, stationary 1-sigma of the heading error b_h (Gauss-Markov)
    heading_bias_tau: float = 0.0  # s, its correlation time; 0 = a constant error (no process noise)


@dataclass(frozen=True)
class ImuStep:
    """One IMU interval: duration and the body-FRD rates/specific force to integrate over it."""

    dt: float
    gyro: np.ndarray  # rad/s
    accel: np.ndarray  # m/s^2 (specific force)


@dataclass(frozen=True)
class UpdateResult:
    accepted: bool
    d2: float  # Mahalanobis distance squared of the innovation
    dof: int


def _euler_jacobian(R: np.ndarray) -> np.ndarray:
    """d(roll, pitch, yaw)/d(dtheta) for ``R @ exp(dtheta)`` at dtheta = 0 (ZYX Euler, radians)."""
    out = np.empty((3, 3))
    r20, r21, r22, r10, r00 = R[2, 0], R[2, 1], R[2, 2], R[1, 0], R[0, 0]
    n_roll = r21 * r21 + r22 * r22
    n_yaw = r00 * r00 + r10 * r10
    c_pitch = math.sqrt(max(1e-12, 1.0 - r20 * r20))
    for k in range(3):
        dR = R @ skew(I3[k])  # dR/d(dtheta_k)
        out[0, k] = (r22 * dR[2, 1] - r21 * dR[2, 2]) / n_roll
        out[1, k] = -dR[2, 0] / c_pitch
        out[2, k] = (r00 * dR[1, 0] - r10 * dR[0, 0]) / n_yaw
    return out


def euler_from_rot(R: np.ndarray) -> np.ndarray:
    """(roll, pitch, yaw) radians, ZYX, of world_R_body, as an array (:func:`onboard.frames.rpy_from_rot`)."""
    return np.array(rpy_from_rot(R))


def _angle_residual(z: np.ndarray | float, hx: np.ndarray | float) -> np.ndarray:
    return (np.asarray(z) - np.asarray(hx) + math.pi) % (2.0 * math.pi) - math.pi


class InsEkf(ExtendedKalmanFilter):
    """Error-state inertial EKF (see the module docstring for state, frames and models)."""

    def __init__(self, noise: InsNoise, gravity_mps2: float = 9.80665, rate_smoothing_s: float = 0.05) -> None:
        super().__init__(dim_x=DIM, dim_z=3)
        self.noise = noise
        self.rate_tau = float(rate_smoothing_s)
        self.omega_lp = np.zeros(3)  # low-passed bias-corrected body rate (lever-arm terms), rad/s
        self._last_dt = 0.01
        self.g = np.array([0.0, 0.0, gravity_mps2])
        self.x = np.zeros(DIM)
        self.rot = np.eye(3)  # world_R_body (nominal)
        self.omega = np.zeros(3)  # last bias-corrected body rate, rad/s
        self.Q = np.zeros((DIM, DIM))
        self._F = np.eye(DIM)
        self._coast = False

    # --- state access ----------------------------------------------------------------------
    def initialise(
        self, p: np.ndarray, v: np.ndarray, rot: np.ndarray, b_g: np.ndarray, b_a: np.ndarray, sigmas: np.ndarray
    ) -> None:
        """Set the nominal state (heading bias 0) and a diagonal covariance from 16 one-sigma values (state order)."""
        self.x = np.concatenate([p, v, np.zeros(3), b_g, b_a, [0.0]]).astype(float)
        self.rot = np.array(rot, dtype=float)
        self.P = np.diag(np.asarray(sigmas, dtype=float) ** 2)

    @property
    def position(self) -> np.ndarray:
        return self.x[P_].copy()

    @property
    def velocity(self) -> np.ndarray:
        return self.x[V_].copy()

    @property
    def gyro_bias(self) -> np.ndarray:
        return self.x[BG].copy()

    @property
    def accel_bias(self) -> np.ndarray:
        return self.x[BA].copy()

    @property
    def heading_bias(self) -> float:
        return float(self.x[HB])

    # --- prediction ------------------------------------------------------------------------
    def predict_x(self, u: ImuStep = None) -> None:  # type: ignore[override]
        """Integrate the nominal state over ``u.dt`` and set ``F`` and ``Q`` for filterpy's covariance step."""
        dt = u.dt
        R = self.rot
        F = self._F
        # reset the blocks a previous step may have set
        F[V_, TH] = 0.0
        F[V_, BA] = 0.0
        F[TH, TH] = I3
        F[TH, BG] = 0.0
        F[P_, V_] = I3 * dt
        n = self.noise
        if self._coast:
            # no IMU: constant velocity, constant attitude, random walks on both
            self.x[P_] += self.x[V_] * dt
            qa, qr = n.coast_accel**2, n.coast_rate**2
        else:
            w = u.gyro - self.x[BG]
            f = u.accel - self.x[BA]
            self.omega = w
            alpha = dt / (self.rate_tau + dt)
            self.omega_lp = self.omega_lp + alpha * (w - self.omega_lp)
            self._last_dt = dt
            half = so3_exp(w * (0.5 * dt))
            R_mid = R @ half
            dR = half @ half
            a = R_mid @ f + self.g
            self.x[P_] += self.x[V_] * dt + 0.5 * dt * dt * a
            self.x[V_] += a * dt
            self.rot = R_mid @ half
            F[V_, TH] = -(R_mid @ skew(f)) * dt
            F[V_, BA] = -R_mid * dt
            F[TH, TH] = dR.T
            F[TH, BG] = -I3 * dt
            qa, qr = n.accel**2, n.gyro**2
        # white accel (or coasting) noise on p, v with its p-v cross term; gyro noise on attitude; bias walks
        Q = self.Q
        if n.heading_bias_tau > 0.0:
            decay = math.exp(-dt / n.heading_bias_tau)
            F[HB, HB] = decay
            q_h = n.heading_bias_sigma**2 * (1.0 - decay * decay)
            self.x[HB] *= decay
        else:
            q_h = 0.0
        Q[_DIAG, _DIAG] = np.repeat(
            [qa * dt**3 / 3.0, qa * dt, qr * dt, n.gyro_bias_walk**2 * dt, n.accel_bias_walk**2 * dt, q_h],
            [3, 3, 3, 3, 3, 1],
        )
        Q[_PV] = Q[_VP] = qa * dt**2 / 2.0
        self.F = F

    def propagate(self, step: ImuStep) -> None:
        """Predict across one IMU interval."""
        self._coast = False
        self.predict(u=step)

    def coast(self, dt: float) -> None:
        """Predict ``dt`` seconds without IMU data (constant velocity and attitude, inflated noise)."""
        if dt <= 0:
            return
        self._coast = True
        self.predict(u=ImuStep(dt, np.zeros(3), np.zeros(3)))
        self._coast = False

    # --- updates ---------------------------------------------------------------------------
    def update(
        self, z, HJacobian, Hx, R=None, args=(), hx_args=(), residual=np.subtract, gain_mask: np.ndarray | None = None
    ) -> None:  # type: ignore[override]
        """filterpy's update, then the attitude error is folded into ``rot``.

        ``gain_mask`` (16 booleans, False = that state is not corrected) runs a Joseph-form update with the
        masked gain instead; the Joseph form gives the right covariance for any gain, so the filter stays
        consistent while, e.g., the position is left untouched.
        """
        if gain_mask is None:
            super().update(z, HJacobian, Hx, R=R, args=args, hx_args=hx_args, residual=residual)
        else:
            H = HJacobian(self.x, *args)
            PHT = self.P @ H.T
            S = H @ PHT + R
            SI = np.linalg.inv(S)
            K = (PHT @ SI) * np.asarray(gain_mask, dtype=float)[:, None]
            y = residual(z, Hx(self.x, *hx_args))
            self.x = self.x + K @ y
            I_KH = self._I - K @ H
            self.P = I_KH @ self.P @ I_KH.T + K @ R @ K.T
            self.S, self.SI, self.K, self.y = S, SI, K, y
        self._fold_attitude()

    def _fold_attitude(self) -> None:
        dth = self.x[TH].copy()
        if not dth.any():
            return
        self.rot = self.rot @ so3_exp(dth)
        self.x[TH] = 0.0
        # covariance of the reset error: G = I - 0.5 [dtheta]x on the attitude block
        G = np.eye(DIM)
        G[TH, TH] = I3 - 0.5 * skew(dth)
        self.P = G @ self.P @ G.T
        self.P = 0.5 * (self.P + self.P.T)

    def innovation(
        self, z: np.ndarray, hx: np.ndarray, H: np.ndarray, R: np.ndarray, residual=np.subtract
    ) -> tuple[np.ndarray, np.ndarray, float]:
        """(y, S, d2): residual, its covariance and squared Mahalanobis distance."""
        y = residual(z, hx)
        S = H @ self.P @ H.T + R
        d2 = float(y @ np.linalg.solve(S, y))
        return y, S, d2

    def measure(
        self,
        z: np.ndarray,
        hx: np.ndarray,
        H: np.ndarray,
        R: np.ndarray,
        *,
        gate: float | None = None,
        residual=np.subtract,
        gain_mask: np.ndarray | None = None,
    ) -> UpdateResult:
        """Gate (``d2 <= gate``, None = no gate) and apply one measurement ``z ~ hx + H dx``, noise ``R``."""
        _, _, d2 = self.innovation(z, hx, H, R, residual)
        if not math.isfinite(d2) or (gate is not None and d2 > gate):
            return UpdateResult(False, d2, len(z))
        self.update(z, lambda _x: H, lambda _x: hx, R=R, residual=residual, gain_mask=gain_mask)
        return UpdateResult(True, d2, len(z))

    # measurement models ---------------------------------------------------------------------
    def rate_variance(self) -> float:
        """Variance (per axis, (rad/s)^2) of the white gyro noise left in ``omega_lp``."""
        tau = self.rate_tau if self.rate_tau > 0 else 0.5 * self._last_dt
        return self.noise.gyro**2 / (2.0 * tau)

    def dvl_model(self, lever_arm: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Predicted velocity of the DVL point in body FRD, ``R^T v + omega x r``, and its Jacobian (3x16).

        omega is the low-passed rate ``omega_lp``; add :meth:`lever_noise` to the measurement covariance."""
        vb = self.rot.T @ self.x[V_]
        w = self.omega_lp
        hx = vb + np.array(
            [
                w[1] * lever_arm[2] - w[2] * lever_arm[1],
                w[2] * lever_arm[0] - w[0] * lever_arm[2],
                w[0] * lever_arm[1] - w[1] * lever_arm[0],
            ]
        )
        H = np.zeros((3, DIM))
        H[:, V_] = self.rot.T
        H[:, TH] = skew(vb)
        H[:, BG] = skew(lever_arm)  # omega = w_m - b_g  ->  d(omega x r)/d b_g = [r]x
        return hx, H

    def lever_noise(self, lever_arm: np.ndarray) -> np.ndarray:
        """Covariance (3x3, (m/s)^2) that the rate noise adds to ``omega x r``: [r]x Var(omega) [r]x^T."""
        S = skew(lever_arm)
        return self.rate_variance() * (S @ S.T)

    def depth_model(self) -> tuple[np.ndarray, np.ndarray]:
        H = np.zeros((1, DIM))
        H[0, 2] = 1.0
        return self.x[2:3].copy(), H

    def position_model(self) -> tuple[np.ndarray, np.ndarray]:
        H = np.zeros((3, DIM))
        H[:, P_] = I3
        return self.x[P_].copy(), H

    def euler_model(self, use_heading: bool = True) -> tuple[np.ndarray, np.ndarray]:
        """Predicted autopilot (roll, pitch[, yaw + b_h]) and the Jacobian w.r.t. the error state."""
        e = euler_from_rot(self.rot)
        H = np.zeros((3, DIM))
        H[:, TH] = _euler_jacobian(self.rot)
        if use_heading:
            e[2] = _angle_residual(e[2] + self.x[HB], 0.0)
            H[2, HB] = 1.0
            return e, H
        return e[:2], H[:2]

    angle_residual = staticmethod(_angle_residual)

    # --- covariance views ------------------------------------------------------------------
    def pose_covariance_ros(self) -> np.ndarray:
        """6x6 pose covariance in ROS order [x y z rotx roty rotz].

        Position in world NED; rotation about the fixed world axes (``R_true = exp(dphi) R``, dphi = R dtheta),
        as the ROS PoseWithCovariance comment specifies ("fixed-axis representation").
        """
        J = np.zeros((6, DIM))
        J[0:3, P_] = I3
        J[3:6, TH] = self.rot
        C = J @ self.P @ J.T
        return 0.5 * (C + C.T)

    def body_velocity(self) -> np.ndarray:
        return self.rot.T @ self.x[V_]

    def twist_covariance(self) -> np.ndarray:
        """6x6 body-FRD twist covariance [vx vy vz wx wy wz]: velocity estimate and gyro-bias estimate.

        The angular block is the covariance of the gyro-bias estimate (the slowly varying error of the
        bias-corrected rate); the IMU's white rate noise is not included.
        """
        J = np.zeros((6, DIM))
        J[0:3, V_] = self.rot.T
        J[0:3, TH] = skew(self.body_velocity())
        J[3:6, BG] = I3
        C = J @ self.P @ J.T
        return 0.5 * (C + C.T)

    def inflate_position(self, extra_var: float) -> None:
        """Add ``extra_var`` (m^2) to each position variance (used before a forced fix)."""
        self.P[P_, P_] += np.eye(3) * extra_var

    def inflate_velocity(self, extra_var: float) -> None:
        self.P[V_, V_] += np.eye(3) * extra_var
