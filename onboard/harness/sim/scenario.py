"""Simulated dive scenarios: one TOML file, one typed schema, validated with errors naming the key.

A scenario describes the pool or tank (shape, size, depth, materials), the objects on its floor
(class, position, yaw), the vehicle trajectory (laps over the objects at a constant-ish depth),
every sensor's mount, intrinsics and noise, the water and lighting, and a seed. The same seed
gives identical output. Built-in scenarios ``run1``..``run5`` (Table I of the paper) ship as
package data in ``onboard/harness/sim/scenarios``; ``load_scenario("run3")`` or a path.

Frames: world is local NED (x north, y east, z down, the pool surface at z = 0), body is FRD.
Positions in metres, angles in degrees in the file (keys end in ``_deg``) and radians in code.

``Scenario.oasis_config()`` returns the :class:`onboard.config.OasisConfig` that matches what is
simulated (intrinsics, distortion, extrinsics, sonar model and range, water density, EKF mode),
so the pipeline run on a simulated dive uses consistent parameters.
"""

from __future__ import annotations

import dataclasses
import math
import os
import tomllib
import typing
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from onboard.config import EkfConfig, OasisConfig, Transform, apply_overrides, coerce_value, opt, toml_value
from onboard.config import from_dict as config_from_dict

BUILTIN = ("run1", "run2", "run3", "run4", "run5")


class ScenarioError(ValueError):
    """A scenario value is missing, unknown or of the wrong form."""


def table(cls: type, doc: str) -> Any:
    return field(default_factory=cls, metadata={"doc": doc, "section": True})


def table_list(cls: type, doc: str) -> Any:
    return field(default_factory=list, metadata={"doc": doc, "item": cls})


# --- sections -----------------------------------------------------------------------------------


@dataclass
class PoolSpec:
    """The tank: a rectangle (indoor pool) or a circle (outdoor tank), centred on the world origin."""

    shape: str = opt("rectangle", "plan shape", choices=("rectangle", "circle"))
    length_m: float = opt(20.0, "rectangle: extent along north (x)", "m", min=2.0, max=200.0)
    width_m: float = opt(10.0, "rectangle: extent along east (y)", "m", min=2.0, max=200.0)
    diameter_m: float = opt(9.0, "circle: diameter", "m", min=2.0, max=200.0)
    depth_m: float = opt(3.0, "water depth, surface to floor", "m", min=0.5, max=100.0)
    floor: str = opt("tiles", "floor material", choices=("tiles", "concrete", "sand"))
    wall: str = opt("tiles", "wall material", choices=("tiles", "concrete", "steel"))
    lane_lines: bool = opt(True, "dark lane lines on the floor (indoor pools)")


@dataclass
class ObjectSpec:
    """One object resting on the floor."""

    cls: str = opt("tire", "object class (see onboard/harness/sim/catalog.py CLASSES)")
    north_m: float = opt(0.0, "centre, world x", "m")
    east_m: float = opt(0.0, "centre, world y", "m")
    yaw_deg: float = opt(0.0, "heading of the object's long axis", "deg", min=-360, max=360)
    scale: float = opt(1.0, "size factor on the class' nominal size", min=0.2, max=5.0)
    lean_against_wall: bool = opt(
        False, "stand against the nearest wall instead of lying free (ladders, wall markings)"
    )
    excluded_from_score: bool = opt(
        False,
        "a distractor (e.g. algae on a wall) that the front end may detect but the map "
        "score ignores: neither a ground-truth object nor, when a landmark lands on it, "
        "a false positive (as the paper scored its Run 5)",
    )


@dataclass
class TrajectorySpec:
    """Laps around a rounded rectangle over the objects, body FRD heading along the path."""

    pattern: str = opt("laps", "path shape: rounded-rectangle laps", choices=("laps",))
    laps: int = opt(2, "number of laps", min=1, max=50)
    center_north_m: float = opt(0.0, "loop centre, world x", "m")
    center_east_m: float = opt(0.0, "loop centre, world y", "m")
    length_m: float = opt(10.0, "loop extent along its heading", "m", min=0.5, max=500)
    width_m: float = opt(4.0, "loop extent across its heading", "m", min=0.5, max=500)
    corner_radius_m: float = opt(
        1.5, "corner radius (width/2 with length = width gives a circle)", "m", min=0.1, max=250
    )
    heading_deg: float = opt(0.0, "direction of the loop's long side", "deg", min=-360, max=360)
    clockwise: bool = opt(True, "travel direction seen from above (north up, east right)")
    speed_mps: float = opt(0.3, "cruise speed along the path", "m/s", min=0.02, max=3.0)
    depth_m: float = opt(1.6, "cruise depth of the body origin", "m", min=0.1, max=100)
    lap_offsets_m: list[float] = opt([0.0], "lateral offset of each lap (cycled), + = outward", "m")
    lap_depth_offsets_m: list[float] = opt([0.0], "depth offset of each lap (cycled)", "m")
    start_dwell_s: float = opt(5.0, "stationary time before moving (IMU/EKF initialisation)", "s", min=0.0, max=600)
    end_dwell_s: float = opt(2.0, "stationary time after the last lap", "s", min=0.0, max=600)
    accel_time_s: float = opt(3.0, "time to ramp from rest to cruise speed", "s", min=0.1, max=60)
    roll_pitch_amplitude_deg: float = opt(1.5, "amplitude of the small roll/pitch motion", "deg", min=0.0, max=20)
    yaw_wobble_deg: float = opt(2.0, "amplitude of heading wobble around the path tangent", "deg", min=0.0, max=30)
    heave_amplitude_m: float = opt(0.04, "amplitude of depth wobble", "m", min=0.0, max=1.0)
    sway_amplitude_m: float = opt(0.08, "amplitude of lateral wobble", "m", min=0.0, max=2.0)


@dataclass
class WaterSpec:
    salinity_ppt: float = opt(0.0, "salinity (0 fresh, 35 sea)", "ppt", min=0.0, max=50.0)
    density_kgm3: float = opt(997.0, "density used for pressure", "kg/m^3", min=900, max=1100)
    temperature_c: float = opt(26.0, "water temperature (speed of sound)", "degC", min=-2, max=40)
    attenuation_rgb: list[float] = opt(
        [0.30, 0.085, 0.07],
        "light attenuation coefficient per channel (R, G, B); red: pure "
        "water's absorption over a camera's red band (~0.22-0.34 /m at 600-650 nm)",
        "1/m",
        length=3,
    )
    backscatter_rgb: list[float] = opt(
        [0.05, 0.48, 0.70],
        "veiling light colour (R, G, B), linear 0..1 (the far water colour of real pool frames, docs/sim/README.md)",
        length=3,
    )
    turbidity: float = opt(1.0, "scale on attenuation and backscatter", min=0.0, max=10.0)
    forward_scatter_per_m: float = opt(
        0.12,
        "forward-scatter coefficient: the share of the light from a surface at range r that reaches the camera "
        "blurred is 1 - exp(-k r) (scaled by turbidity; docs/sim/README.md: measured sharpness of real pool frames)",
        "1/m",
        min=0.0,
        max=5.0,
    )
    forward_scatter_sigma_px: float = opt(3.0, "width (1-sigma) of the forward-scatter blur", "px", min=0.5, max=30.0)
    atmospheric_pressure_pa: float = opt(101325.0, "pressure at the surface", "Pa", min=50000, max=120000)


@dataclass
class LightChange:
    start_s: float = opt(0.0, "start of the change", "s", min=0.0)
    duration_s: float = opt(10.0, "length of the change (cosine ramps in and out)", "s", min=0.1)
    gain: float = opt(0.5, "illumination factor at the middle of the change", min=0.0, max=5.0)


@dataclass
class LightingSpec:
    ambient: float = opt(0.55, "downwelling ambient light (ceiling lights or sun)", min=0.0, max=5.0)
    vehicle_lights: float = opt(0.6, "vehicle lamp strength at 1 m", min=0.0, max=10.0)
    caustics: float = opt(0.0, "strength of moving sunlight caustics on up-facing surfaces", min=0.0, max=3.0)
    caustic_scale_m: float = opt(0.9, "size of a caustic cell", "m", min=0.05, max=20)
    caustic_speed_mps: float = opt(0.12, "drift speed of the caustic pattern", "m/s", min=0.0, max=5)
    exposure: float = opt(1.0, "camera exposure factor", min=0.05, max=20)
    changes: list[LightChange] = table_list(LightChange, "lighting changes over time (clouds, lamps dimming)")


@dataclass
class MountSpec:
    """A sensor mount in body FRD: position and a down-tilt (positive = looking down)."""

    x: float = opt(0.0, "forward", "m")
    y: float = opt(0.0, "starboard", "m")
    z: float = opt(0.0, "down", "m")
    tilt_down_deg: float = opt(0.0, "rotation down from the body x axis", "deg", min=-90, max=90)
    yaw_deg: float = opt(0.0, "rotation about body z (DVL mounting)", "deg", min=-180, max=180)


# Default rig (indoor pool, ~1.3 m above the objects): the sonar's 20 deg vertical aperture is
# aimed 2 deg below the optical axis, at the band of the image where objects are fully in view for
# most of their pass (python -m onboard.harness.sim.coverage measures it; docs/sim/README.md has the numbers).
def _camera_mount() -> MountSpec:
    return MountSpec(x=0.20, y=0.0, z=0.0, tilt_down_deg=18.0)


def _sonar_mount() -> MountSpec:
    return MountSpec(x=0.25, y=0.0, z=-0.10, tilt_down_deg=20.0)


def _dvl_mount() -> MountSpec:
    return MountSpec(x=-0.05, y=0.0, z=0.15, tilt_down_deg=0.0)


@dataclass
class CameraSpec:
    width: int = opt(640, "image width", "px", min=16, max=4096)
    height: int = opt(480, "image height", "px", min=16, max=4096)
    fx: float = opt(381.4, "focal length x (80 deg horizontal FOV at 640 px)", "px", min=1.0)
    fy: float = opt(384.1, "focal length y (64 deg vertical FOV at 480 px)", "px", min=1.0)
    cx: float = opt(320.0, "principal point x", "px")
    cy: float = opt(240.0, "principal point y", "px")
    distortion: list[float] = opt([-0.05, 0.01, 0.0, 0.0, 0.0], "plumb-bob k1, k2, p1, p2, k3", length=5)
    rate_hz: float = opt(
        5.0, "frames per second served live (and written offline unless offline_rate_hz is set)", "Hz", min=0.1, max=60
    )
    offline_rate_hz: float = opt(
        0.0,
        "frames per second written offline; 0 = rate_hz (perception processes ~2 Hz, so 2 is "
        "all an offline evaluation uses)",
        "Hz",
        min=0.0,
        max=60,
    )
    jpeg_quality: int = opt(88, "JPEG quality", min=10, max=100)
    noise_sigma: float = opt(0.012, "sensor noise 1-sigma, fraction of full scale", min=0.0, max=0.5)
    blur_sigma_px: float = opt(0.7, "optical blur 1-sigma", "px", min=0.0, max=10)
    vignetting: float = opt(
        0.12,
        "light lost in the image corners (0 = none): gain 1 - v (1 - cos^3) of the ray angle "
        "(real pool frames: corners as bright as the centre, docs/sim/README.md)",
        min=0.0,
        max=1.0,
    )
    mount: MountSpec = field(
        default_factory=_camera_mount, metadata={"doc": "camera centre and tilt in body FRD", "section": True}
    )


@dataclass
class SonarSpec:
    model: str = opt("M750d", "Oculus model", choices=("M750d", "M1200d"))
    frequency_mode: int = opt(1, "1 = low frequency (wide aperture), 2 = high frequency (narrow)", choices=(1, 2))
    range_m: float = opt(10.0, "maximum range", "m", min=0.5, max=120)
    range_resolution_m: float = opt(0.02, "metres per range bin", "m", min=0.001, max=1.0)
    beams: int = opt(256, "beams", choices=(256, 512))
    bits: int = opt(8, "sample width", choices=(8, 16))
    gain_percent: float = opt(50.0, "receiver gain", "%", min=0.0, max=100.0)
    gamma: int = opt(127, "gamma byte as the fire message carries it (255 = linear)", min=1, max=255)
    rate_hz: float = opt(10.0, "pings per second offline", "Hz", min=0.5, max=40)
    elevation_samples: int = opt(96, "rays across the vertical aperture per beam", min=8, max=512)
    speckle: float = opt(1.0, "speckle strength (0 = none, 1 = fully developed)", min=0.0, max=1.0)
    noise_floor: float = opt(0.015, "additive noise floor, fraction of full scale", min=0.0, max=1.0)
    absorption_db_per_m: float = opt(0.25, "two-way residual absorption after the sonar's TVG", "dB/m", min=0.0, max=10)
    multipath_gain: float = opt(0.25, "strength of surface-bounce ghosts relative to the direct echo", min=0.0, max=2.0)
    device_id: int = opt(7892, "Oculus srcDeviceId", min=0, max=65535)
    mount: MountSpec = field(
        default_factory=_sonar_mount, metadata={"doc": "sonar acoustic centre and tilt in body FRD", "section": True}
    )


@dataclass
class ImuSpec:
    rate_hz: float = opt(100.0, "IMU rate", "Hz", min=10, max=1000)
    gyro_noise_rps: float = opt(0.002, "gyro white noise density", "rad/s/sqrt(Hz)", min=0.0)
    accel_noise_mps2: float = opt(0.02, "accelerometer white noise density", "m/s^2/sqrt(Hz)", min=0.0)
    gyro_bias_walk: float = opt(1e-5, "gyro bias random walk", "rad/s^2/sqrt(Hz)", min=0.0)
    accel_bias_walk: float = opt(1e-4, "accelerometer bias random walk", "m/s^3/sqrt(Hz)", min=0.0)
    gyro_bias_init_rps: float = opt(0.003, "1-sigma of the initial gyro bias", "rad/s", min=0.0)
    accel_bias_init_mps2: float = opt(0.05, "1-sigma of the initial accelerometer bias", "m/s^2", min=0.0)


@dataclass
class AttitudeSpec:
    rate_hz: float = opt(20.0, "attitude rate", "Hz", min=1, max=400)
    roll_pitch_sigma_deg: float = opt(0.3, "roll/pitch noise 1-sigma", "deg", min=0.0)
    heading_sigma_deg: float = opt(0.8, "heading noise 1-sigma", "deg", min=0.0)
    heading_bias_deg: float = opt(1.5, "constant compass heading error", "deg", min=-45, max=45)
    # Pool compasses read the rebar and steel of the building: the heading error depends on where the
    # vehicle is (onboard/harness/sim/nav_sensors.py MagneticDisturbance), a few degrees in an indoor pool.
    magnetic_disturbance_deg: float = opt(
        3.0,
        "RMS heading error from the pool's magnetic disturbance (rebar, steel): a "
        "smooth seeded field over the horizontal position; 0 = none",
        "deg",
        min=0.0,
        max=45,
    )
    magnetic_wavelength_m: float = opt(
        9.0, "typical spatial wavelength of the magnetic disturbance field", "m", min=0.5, max=1000
    )
    magnetic_components: int = opt(
        4, "seeded plane-wave sinusoids summed into the magnetic disturbance field", min=1, max=64
    )
    magnetic_seed: int = opt(
        3,
        "seed of the magnetic disturbance field: it belongs to the pool, so scenarios in the same "
        "pool share it (the scenario seed drives the noise)",
        min=0,
    )
    heading_walk_deg_per_sqrt_min: float = opt(
        0.5,
        "random walk of the heading error (gyro-bias-like drift the disturbed compass does not pin down); 0 = none",
        "deg/sqrt(min)",
        min=0.0,
        max=30,
    )
    heading_walk_correlation_min: float = opt(
        10.0,
        "correlation time of the heading walk: a first-order Gauss-Markov "
        "process (the compass bounds its RMS at walk x sqrt(this / 2)); 0 = a "
        "pure random walk",
        "min",
        min=0.0,
        max=10000,
    )


@dataclass
class PressureSpec:
    rate_hz: float = opt(10.0, "Bar30 rate", "Hz", min=1, max=100)
    sigma_pa: float = opt(15.0, "pressure noise 1-sigma", "Pa", min=0.0)


@dataclass
class DvlSpec:
    enabled: bool = opt(True, "simulate the DVL (run 5 uses absolute fixes instead)")
    rate_hz: float = opt(8.0, "velocity reports per second", "Hz", min=1, max=15)
    sigma_mps: float = opt(0.006, "velocity noise 1-sigma per axis", "m/s", min=0.0)
    max_altitude_m: float = opt(50.0, "no bottom lock above this altitude", "m", min=0.1)
    min_altitude_m: float = opt(0.05, "no bottom lock below this altitude", "m", min=0.0)
    dropout_rate_per_min: float = opt(0.5, "random lock losses per minute", "1/min", min=0.0, max=60)
    dropout_mean_s: float = opt(1.5, "mean length of a lock loss", "s", min=0.05, max=60)
    position_rate_hz: float = opt(4.0, "A50 dead-reckoning (position_local) reports per second", "Hz", min=0.1, max=15)
    # Water Linked give the A50's long-term velocity accuracy as +-1 % (standard edition; +-0.1 % for the
    # Performance edition), see discuss.bluerobotics.com/t/dvl-a50-accuracy/14873: a sound-speed/beam-angle
    # scale error of that order, not modelled by OASIS' EKF
    scale_error_percent: float = opt(
        0.8,
        "velocity scale-factor error: reports are (1 + this/100) x the true velocity "
        "(A50 long-term accuracy about +-1 %); 0 = none",
        "%",
        min=-10,
        max=10,
    )
    mount_yaw_error_deg: float = opt(
        1.0,
        "the transducer is really rotated this much further about body z than dvl.mount "
        "(which is what the OASIS config is given); 0 = none",
        "deg",
        min=-20,
        max=20,
    )
    mount: MountSpec = field(
        default_factory=_dvl_mount,
        metadata={"doc": "transducer centre in body FRD (yaw = mounting rotation)", "section": True},
    )


@dataclass
class FixSpec:
    enabled: bool = opt(False, "absolute position fixes (iLBL / USBL)")
    rate_hz: float = opt(1.0, "fixes per second", "Hz", min=0.05, max=20)
    sigma_m: float = opt(0.15, "horizontal 1-sigma", "m", min=0.0)
    sigma_z_m: float = opt(0.10, "vertical 1-sigma", "m", min=0.0)
    dropout_probability: float = opt(0.05, "probability that a fix is missing", min=0.0, max=1.0)


@dataclass
class Scenario:
    """A whole simulated dive."""

    name: str = opt("custom", "scenario name")
    description: str = opt("", "what the scenario replicates")
    seed: int = opt(1, "random seed: same seed, same output", min=0)
    duration_s: float = opt(0.0, "stop after this long (0 = when the trajectory ends)", "s", min=0.0)
    start_time_s: float = opt(1710849600.0, "run-clock time of the first sample (Unix seconds)", "s", min=0.0)
    pool: PoolSpec = table(PoolSpec, "tank geometry and materials")
    objects: list[ObjectSpec] = table_list(ObjectSpec, "objects on the floor")
    trajectory: TrajectorySpec = table(TrajectorySpec, "vehicle path")
    water: WaterSpec = table(WaterSpec, "water optics and density")
    lighting: LightingSpec = table(LightingSpec, "illumination")
    camera: CameraSpec = table(CameraSpec, "camera intrinsics, rate, mount, noise")
    sonar: SonarSpec = table(SonarSpec, "Oculus multibeam settings, mount, noise")
    imu: ImuSpec = table(ImuSpec, "autopilot IMU")
    attitude: AttitudeSpec = table(AttitudeSpec, "autopilot attitude")
    pressure: PressureSpec = table(PressureSpec, "Bar30 depth sensor")
    dvl: DvlSpec = table(DvlSpec, "Water Linked A50")
    fix: FixSpec = table(FixSpec, "absolute position fixes")

    # --- derived ------------------------------------------------------------------------------

    def oasis_config(self, base: OasisConfig | None = None) -> OasisConfig:
        """The OASIS configuration matching this simulation (intrinsics, extrinsics, sonar, water, EKF mode).

        Everything not simulated keeps the value of ``base`` (defaults when None).
        """
        from onboard.config import asdict

        data = asdict(base) if base is not None else {}
        cam = self.camera
        data.setdefault("camera", {}).update(
            {
                "width": cam.width,
                "height": cam.height,
                "fx": cam.fx,
                "fy": cam.fy,
                "cx": cam.cx,
                "cy": cam.cy,
                "distortion": list(cam.distortion),
                "jpeg_quality": cam.jpeg_quality,
            }
        )
        frames = data.setdefault("frames", {})
        frames["body_T_camera"] = _transform_dict(camera_mount_transform(cam.mount))
        frames["body_T_sonar"] = _transform_dict(sensor_mount_transform(self.sonar.mount))
        frames["body_T_dvl"] = _transform_dict(sensor_mount_transform(self.dvl.mount))
        data.setdefault("sonar", {}).update(
            {
                "model": self.sonar.model,
                "frequency_mode": self.sonar.frequency_mode,
                "range_m": self.sonar.range_m,
                "gain_percent": self.sonar.gain_percent,
                "bits": self.sonar.bits,
                "beams": self.sonar.beams,
                "gamma": self.sonar.gamma,
                "salinity_ppt": self.water.salinity_ppt,
            }
        )
        data.setdefault("water", {}).update(
            {
                "fluid_density_kgm3": self.water.density_kgm3,
                "atmospheric_pressure_pa": self.water.atmospheric_pressure_pa,
            }
        )
        ekf = data.setdefault("ekf", {})
        ekf.update(
            {
                "mode": "absolute" if (self.fix.enabled and not self.dvl.enabled) else "dvl",
                "gyro_noise_rps": self.imu.gyro_noise_rps,
                "accel_noise_mps2": self.imu.accel_noise_mps2,
                "gyro_bias_walk": self.imu.gyro_bias_walk,
                "accel_bias_walk": self.imu.accel_bias_walk,
                "fix_sigma_m": max(self.fix.sigma_m, 0.001),
                "heading_bias_sigma_deg": self.heading_error_magnitude_deg(
                    ekf.get("heading_bias_sigma_deg", EkfConfig().heading_bias_sigma_deg)
                ),
            }
        )
        data.setdefault("dvl", {}).update(
            {"kind": "a50" if self.dvl.enabled else "none", "velocity_sigma_mps": max(self.dvl.sigma_mps, 1e-5)}
        )
        return config_from_dict(data)

    def heading_error_magnitude_deg(self, floor_deg: float = 0.0) -> float:
        """A plausible 1-sigma of the slowly varying heading error, for the EKF's compass-error state, deg.

        The root-sum-square of the magnitudes of the systematic heading errors simulated: constant
        compass error, RMS of the magnetic disturbance, DVL mounting yaw error (the EKF's compass-error
        state also absorbs a constant DVL yaw), and at least ``floor_deg`` (``oasis_config`` passes the
        base config's value, the EKF default without one). Only a
        magnitude: the EKF still sees the errors themselves (a position-dependent field, a random
        walk) as unmodelled, as it would on a real dive.
        """
        a, d = self.attitude, self.dvl
        rss = math.sqrt(
            a.heading_bias_deg**2 + a.magnetic_disturbance_deg**2 + (d.mount_yaw_error_deg**2 if d.enabled else 0.0)
        )
        return round(max(floor_deg, rss), 1)

    @property
    def end_of_motion_s(self) -> float:
        from onboard.harness.sim.trajectory import Trajectory

        return Trajectory(self).duration_s

    def run_duration_s(self) -> float:
        """Simulated length: ``duration_s`` when set, else the trajectory's end."""
        return self.duration_s if self.duration_s > 0 else self.end_of_motion_s


def _transform_dict(tf: Transform) -> dict:
    return dataclasses.asdict(tf)


def camera_mount_transform(m: MountSpec) -> Transform:
    """body_T_camera for the optical frame (x right, y down, z forward) tilted down by ``tilt_down_deg``."""
    from onboard.frames import rot_from_rpy, rot_x, rot_y, rot_z, rpy_from_rot

    R = rot_z(math.radians(m.yaw_deg)) @ rot_y(-math.radians(m.tilt_down_deg)) @ rot_z(math.pi / 2) @ rot_x(math.pi / 2)
    roll, pitch, yaw = rpy_from_rot(R)
    assert np.allclose(rot_from_rpy(roll, pitch, yaw), R, atol=1e-9)
    return Transform(
        x=m.x, y=m.y, z=m.z, roll_deg=_clean_deg(roll), pitch_deg=_clean_deg(pitch), yaw_deg=_clean_deg(yaw)
    )


def sensor_mount_transform(m: MountSpec) -> Transform:
    """body_T_sensor for a forward-looking sensor frame (x forward, y starboard, z down) tilted down."""
    return Transform(x=m.x, y=m.y, z=m.z, roll_deg=0.0, pitch_deg=-m.tilt_down_deg, yaw_deg=m.yaw_deg)


def _clean_deg(rad: float) -> float:
    d = math.degrees(rad)
    r = round(d, 9)
    return 0.0 if r == 0 else r


# --- loading and validation ---------------------------------------------------------------------


# TOML spelling -> field name where Python needs another word
_ALIASES = {"class": "cls"}
_REVERSE = {v: k for k, v in _ALIASES.items()}


def _build(cls: type, data: Any, prefix: str) -> Any:
    if not isinstance(data, dict):
        raise ScenarioError(f"scenario key '{prefix or '<root>'}': expected a table, got {data!r}")
    hints = typing.get_type_hints(cls)
    known = {f.name: f for f in dataclasses.fields(cls)}
    values: dict[str, Any] = {}
    for raw_name, value in data.items():
        name = _ALIASES.get(raw_name, raw_name)
        where = f"{prefix}.{raw_name}" if prefix else raw_name
        if name not in known:
            options = ", ".join(_REVERSE.get(n, n) for n in known)
            raise ScenarioError(f"unknown scenario key '{where}'; known keys here: {options}")
        f = known[name]
        tp = hints[name]
        if dataclasses.is_dataclass(tp):
            values[name] = _build(tp, value, where)
        elif f.metadata.get("item") is not None:
            item_cls = f.metadata["item"]
            if not isinstance(value, list):
                raise ScenarioError(f"scenario key '{where}': expected an array of tables, got {value!r}")
            values[name] = [_build(item_cls, v, f"{where}[{i}]") for i, v in enumerate(value)]
        else:
            values[name] = coerce_value(where, value, tp, dict(f.metadata), error=ScenarioError, noun="scenario")
    return cls(**values)


def _check(sc: Scenario) -> None:
    """Cross-field checks: objects inside the pool, a known class, a loop that fits."""
    from onboard.harness.sim.catalog import CLASSES

    pool = sc.pool
    for i, obj in enumerate(sc.objects):
        if obj.cls not in CLASSES:
            raise ScenarioError(
                f"scenario key 'objects[{i}].class': got {obj.cls!r}, expected one of "
                + ", ".join(repr(c) for c in CLASSES)
            )
        if pool.shape == "rectangle":
            inside = abs(obj.north_m) < pool.length_m / 2 and abs(obj.east_m) < pool.width_m / 2
        else:
            inside = math.hypot(obj.north_m, obj.east_m) < pool.diameter_m / 2
        if not inside:
            raise ScenarioError(
                f"scenario key 'objects[{i}]': position ({obj.north_m}, {obj.east_m}) m is outside the pool"
            )
    tr = sc.trajectory
    if tr.depth_m >= pool.depth_m - 0.2:
        raise ScenarioError(
            f"scenario key 'trajectory.depth_m': got {tr.depth_m!r}, expected < pool depth {pool.depth_m} m minus 0.2 m"
        )
    if 2 * tr.corner_radius_m > min(tr.length_m, tr.width_m) + 1e-9:
        raise ScenarioError(
            f"scenario key 'trajectory.corner_radius_m': got {tr.corner_radius_m!r}, expected "
            f"<= half of min(length_m, width_m) = {min(tr.length_m, tr.width_m) / 2}"
        )
    if not tr.lap_offsets_m or not tr.lap_depth_offsets_m:
        raise ScenarioError("scenario key 'trajectory.lap_offsets_m': expected at least one value")
    if not (sc.dvl.enabled or sc.fix.enabled):
        raise ScenarioError("scenario key 'dvl.enabled': a scenario needs the DVL or absolute fixes (fix.enabled)")


def from_dict(data: dict) -> Scenario:
    """Validate a TOML-shaped dict into a :class:`Scenario` (missing keys take defaults)."""
    sc = _build(Scenario, data, "")
    _check(sc)
    return sc


def builtin_path(name: str) -> Path:
    return Path(str(resources.files("onboard.harness.sim") / "scenarios" / f"{name}.toml"))


def read_scenario_toml(name_or_path: str | os.PathLike) -> tuple[dict, str]:
    """The raw TOML dict of a built-in name or a file path, and where it came from."""
    text_path = Path(name_or_path)
    if not text_path.suffix and not text_path.exists():
        text_path = builtin_path(str(name_or_path))
        if not text_path.is_file():
            raise ScenarioError(
                f"unknown scenario {str(name_or_path)!r}: not a file and not a built-in ({', '.join(BUILTIN)})"
            )
    try:
        text = text_path.read_text(encoding="utf-8")
    except OSError as exc:
        raise ScenarioError(f"cannot read scenario file {text_path}: {exc.strerror or exc}") from None
    try:
        return tomllib.loads(text), str(text_path)
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(f"scenario file {text_path} is not valid TOML: {exc}") from None


def load_scenario(name_or_path: str | os.PathLike, overrides: list[str] | None = None) -> Scenario:
    """Load a built-in scenario (``run1``..``run5``) or a TOML file, with ``key=value`` overrides.

    Overrides use the config syntax: ``duration_s=8``, ``camera.rate_hz=2``, ``sonar.beams=512``.
    """
    data, where = read_scenario_toml(name_or_path)
    if overrides:
        try:
            data = apply_overrides(data, overrides)
        except ValueError as exc:
            raise ScenarioError(str(exc)) from None
    try:
        return from_dict(data)
    except ScenarioError as exc:
        raise ScenarioError(f"{exc} (in {where})") from None


def scenario_toml_text(name_or_path: str | os.PathLike) -> str:
    """The scenario file text (for recording metadata)."""
    _data, where = read_scenario_toml(name_or_path)
    return Path(where).read_text(encoding="utf-8")


def scenario_to_toml(sc: Scenario) -> str:
    """The effective scenario (after overrides) as TOML that :func:`load_scenario` reads back."""
    lines: list[str] = []

    def emit(obj: Any, prefix: str, array: bool = False) -> None:
        scalars, tables, arrays = [], [], []
        for f in dataclasses.fields(obj):
            v = getattr(obj, f.name)
            key = _REVERSE.get(f.name, f.name)
            if dataclasses.is_dataclass(v):
                tables.append((key, v))
            elif f.metadata.get("item") is not None:
                arrays.append((key, v))
            else:
                scalars.append((key, v))
        if prefix:
            lines.append("")
            lines.append(f"[[{prefix}]]" if array else f"[{prefix}]")
        for key, v in scalars:
            lines.append(f"{key} = {toml_value(v)}")
        for key, v in tables:
            emit(v, f"{prefix}.{key}" if prefix else key)
        for key, items in arrays:
            for item in items:
                emit(item, f"{prefix}.{key}" if prefix else key, array=True)

    emit(sc, "")
    return "\n".join(lines) + "\n"
