"""ArduSub telemetry -> OASIS bus messages (pure functions, no I/O).

Units as ArduPilot fills the messages (docs/protocols.md 3.5):

| message | gyro | accel | stamp |
|---|---|---|---|
| HIGHRES_IMU (105) | rad/s (f32) | m/s^2 (f32) | ``time_usec`` since boot |
| RAW_IMU (27) | counts x ``raw_imu_gyro_scale_rps`` | counts x ``raw_imu_accel_scale_mps2`` | ``time_usec`` since boot |
| SCALED_IMU/2/3 (26/116/129) | mrad/s | mG (1 mG = 9.80665e-3 m/s^2) | ``time_boot_ms`` |

MAVLink defines RAW_IMU as unscaled sensor counts; ArduPilot nevertheless fills it with the
same mG / mrad/s as SCALED_IMU, hence the default scales 9.80665e-3 m/s^2 and 1e-3 rad/s per
count (config ``autopilot.raw_imu_*``; set them for an autopilot that sends true counts).
All IMU axes are body FRD; the accelerometer measures specific force, so at rest z reads about
-9.8 m/s^2. ATTITUDE is roll/pitch/yaw (rad) of body FRD in world NED, ``R = Rz(yaw) Ry(pitch)
Rx(roll)``. SCALED_PRESSURE* carry ``press_abs`` in hPa (x100 -> Pa) and temperature in cdegC.

Autopilots that have no second/third IMU still send SCALED_IMU2/3 filled with zeros; a sample
whose accelerometer and gyro are all exactly zero is not a measurement and is rejected (an
accelerometer at rest or in motion never reads exactly 0, 0, 0). So are non-finite values and
accelerations beyond 50 g.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from onboard.bus import types as msgs
from onboard.frames import quat_from_rpy

G0 = 9.80665
MG = G0 * 1e-3  # m/s^2 per milli-g
MRAD = 1e-3  # rad/s per mrad/s
MAX_ACCEL_MPS2 = 50 * G0
MAX_GYRO_RPS = 50.0

#: IMU messages in the order ``imu_message = "auto"`` prefers them
IMU_PREFERENCE = ("HIGHRES_IMU", "RAW_IMU", "SCALED_IMU", "SCALED_IMU2", "SCALED_IMU3")
PRESSURE_MESSAGES = ("SCALED_PRESSURE", "SCALED_PRESSURE2", "SCALED_PRESSURE3")
BODY_FRAME = "body"


@dataclass(frozen=True)
class ImuSample:
    """One IMU measurement in body FRD: gyro rad/s, specific force m/s^2, autopilot stamp ns."""

    source: str
    t_autopilot_ns: int
    gyro_rps: tuple[float, float, float]
    accel_mps2: tuple[float, float, float]


@dataclass(frozen=True)
class AttitudeSample:
    t_autopilot_ns: int
    roll: float
    pitch: float
    yaw: float

    @property
    def quaternion_wxyz(self) -> np.ndarray:
        return quat_from_rpy(self.roll, self.pitch, self.yaw)


@dataclass(frozen=True)
class PressureSample:
    source: str
    t_autopilot_ns: int
    pressure_pa: float
    temperature_c: float


#: messages whose stamp is the autopilot boot clock at (about) measurement/send time: the clock
#: offset evidence. Not every stamped message qualifies: GPS_RAW_INT.time_usec, for one, is the
#: (possibly stale) time of the last GPS fix.
CLOCK_MESSAGES = frozenset(
    {
        "SYSTEM_TIME",
        "ATTITUDE",
        "ATTITUDE_QUATERNION",
        "RAW_IMU",
        "SCALED_IMU",
        "SCALED_IMU2",
        "SCALED_IMU3",
        "HIGHRES_IMU",
        "SCALED_PRESSURE",
        "SCALED_PRESSURE2",
        "SCALED_PRESSURE3",
        "GLOBAL_POSITION_INT",
        "LOCAL_POSITION_NED",
        "NAMED_VALUE_FLOAT",
    }
)


def autopilot_time_ns(msg: object) -> int | None:
    """The autopilot boot-clock stamp of a message, ns (``time_usec`` preferred, else ``time_boot_ms``).

    ``time_usec`` values beyond 10^15 us (31 years) are Unix time, not boot time, and are ignored.
    """
    usec = getattr(msg, "time_usec", None)
    if isinstance(usec, int) and 0 < usec < 10**15:
        return usec * 1000
    ms = getattr(msg, "time_boot_ms", None)
    if isinstance(ms, int) and ms > 0:
        return ms * 1_000_000
    return None


def _finite(*values: float) -> bool:
    return all(math.isfinite(v) for v in values)


def is_absent_imu(msg: object) -> bool:
    """An IMU message whose accelerometer and gyro read exactly zero: the autopilot has no such IMU (ArduSub
    sends SCALED_IMU3 filled with zeros without a third IMU). Not a measurement, and not a fault either."""
    try:
        values = [float(getattr(msg, k)) for k in ("xgyro", "ygyro", "zgyro", "xacc", "yacc", "zacc")]
    except (AttributeError, TypeError, ValueError):
        return False
    return not any(values)


def imu_sample(msg: object, raw_accel_scale: float = MG, raw_gyro_scale: float = MRAD) -> ImuSample | None:
    """The IMU measurement in a HIGHRES_IMU / RAW_IMU / SCALED_IMU* message, or None if implausible."""
    kind = msg.get_type()  # type: ignore[attr-defined]
    if kind == "HIGHRES_IMU":
        gs, as_ = 1.0, 1.0
    elif kind == "RAW_IMU":
        gs, as_ = raw_gyro_scale, raw_accel_scale
    elif kind in ("SCALED_IMU", "SCALED_IMU2", "SCALED_IMU3"):
        gs, as_ = MRAD, MG
    else:
        return None
    t = autopilot_time_ns(msg)
    if t is None:
        return None
    raw_g = (float(msg.xgyro), float(msg.ygyro), float(msg.zgyro))  # type: ignore[attr-defined]
    raw_a = (float(msg.xacc), float(msg.yacc), float(msg.zacc))  # type: ignore[attr-defined]
    if not _finite(*raw_g, *raw_a) or (not any(raw_g) and not any(raw_a)):
        return None
    gyro = tuple(v * gs for v in raw_g)
    accel = tuple(v * as_ for v in raw_a)
    if max(abs(v) for v in accel) > MAX_ACCEL_MPS2 or max(abs(v) for v in gyro) > MAX_GYRO_RPS:
        return None
    return ImuSample(kind, t, gyro, accel)  # type: ignore[arg-type]


def attitude_sample(msg: object) -> AttitudeSample | None:
    """ATTITUDE (rad, body FRD in world NED) or None when not finite."""
    t = autopilot_time_ns(msg)
    r, p, y = float(msg.roll), float(msg.pitch), float(msg.yaw)  # type: ignore[attr-defined]
    if t is None or not _finite(r, p, y) or abs(p) > math.pi / 2 + 1e-3 or abs(r) > math.pi + 1e-3:
        return None
    return AttitudeSample(t, r, p, y)


def pressure_sample(msg: object) -> PressureSample | None:
    """SCALED_PRESSURE* in Pa and degC, or None when not a plausible absolute pressure (0.1-200 bar)."""
    t = autopilot_time_ns(msg)
    hpa = float(msg.press_abs)  # type: ignore[attr-defined]
    if t is None or not math.isfinite(hpa) or not 100.0 <= hpa <= 200_000.0:
        return None
    return PressureSample(msg.get_type(), t, hpa * 100.0, float(msg.temperature) / 100.0)  # type: ignore[attr-defined]


def depth_m(pressure_pa: float, fluid_density_kgm3: float, atmospheric_pa: float, gravity_mps2: float = G0) -> float:
    """Depth below the surface, metres positive down, from absolute pressure (hydrostatic)."""
    return (pressure_pa - atmospheric_pa) / (fluid_density_kgm3 * gravity_mps2)


# --- bus messages --------------------------------------------------------------------------------


def imu_message(sample: ImuSample, stamp_ns: int) -> object:
    """sensor_msgs/Imu, frame body (FRD); orientation unknown (covariance[0] = -1), other covariances 0 = unknown."""
    orient_cov = np.zeros(9)
    orient_cov[0] = -1.0
    return msgs.Imu(
        header=msgs.header(stamp_ns, BODY_FRAME),
        orientation=msgs.quaternion((1.0, 0.0, 0.0, 0.0)),
        orientation_covariance=msgs.f64(orient_cov, 9),
        angular_velocity=msgs.vector3(sample.gyro_rps),
        angular_velocity_covariance=msgs.f64(np.zeros(9), 9),
        linear_acceleration=msgs.vector3(sample.accel_mps2),
        linear_acceleration_covariance=msgs.f64(np.zeros(9), 9),
    )


def attitude_message(sample: AttitudeSample, stamp_ns: int) -> object:
    """geometry_msgs/QuaternionStamped: body FRD relative to world NED (header frame ``world``)."""
    return msgs.QuaternionStamped(
        header=msgs.header(stamp_ns, "world"), quaternion=msgs.quaternion(sample.quaternion_wxyz)
    )


def pressure_message(sample: PressureSample, stamp_ns: int) -> object:
    """sensor_msgs/FluidPressure in Pa (variance 0 = unknown)."""
    return msgs.FluidPressure(header=msgs.header(stamp_ns, BODY_FRAME), fluid_pressure=sample.pressure_pa, variance=0.0)
