"""ROS messages from bags -> OASIS bus messages (one function per source type).

Frames. OASIS uses world NED / body FRD (docs/conventions.md); ROS follows REP 103: world ENU, body
FLU. With ``frames="ros"`` (default) poses, twists, IMU data and their covariances are rotated:

    p_ned = A p_enu, A = [[0,1,0],[1,0,0],[0,0,-1]]      v_frd = B v_flu, B = diag(1,-1,-1)
    R_ned_frd = A R_enu_flu B                              C' = J C J^T

with ``J = blockdiag(A, A)`` for pose covariances (position and rotation about world axes) and
``blockdiag(B, B)`` for body twists. ``frames="oasis"`` takes them as already NED/FRD.
DVL messages are in the device's own frame (the Water Linked A50: x forward, y right, z down;
marine_acoustic_msgs/Dvl: z along the DVL axis, x vehicle forward) and are rotated into body
FRD with ``frames.body_T_dvl`` from the config, as the live DVL driver does. Sonar bearings are
radians, + starboard: marine_acoustic_msgs/ProjectedSonarImage beam directions are read as
``bearing = atan2(-y, z)`` (UW-APL's oculus_sonar_driver writes ``y = -sin(bearing), z = cos``);
sonar_oculus/OculusPing bearings are the Oculus table in 1/100 degree.

Each converter returns the OASIS message, or raises ``ValueError`` for a message it cannot
convert (counted by the importer, never fatal).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np

from onboard.bus import types as msgs
from onboard.config import OasisConfig
from onboard.frames import RigidTransform, quat_from_rot, rot_from_quat

A_NED_ENU = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])
B_FLU_FRD = np.diag([1.0, -1.0, -1.0])
NAN = float("nan")


@dataclass
class Context:
    """What converters need besides the message: config, frame convention, the stamp to use."""

    config: OasisConfig
    frames: str = "ros"  # "ros" (REP 103 ENU/FLU) or "oasis" (already NED/FRD)
    stamp_ns: int = 0  # the stamp the output gets (header stamp or bag time)

    @property
    def ros(self) -> bool:
        return self.frames == "ros"


# --- small helpers ---------------------------------------------------------------------------------


def _vec(v: Any) -> np.ndarray:
    return np.array([float(v.x), float(v.y), float(v.z)])


def _quat_wxyz(q: Any) -> np.ndarray:
    return np.array([float(q.w), float(q.x), float(q.y), float(q.z)])


def _field(msg: Any, *names: str, default: Any = None) -> Any:
    for n in names:
        if hasattr(msg, n):
            return getattr(msg, n)
    return default


def _rotate_cov(cov: Any, J: np.ndarray) -> np.ndarray:
    c = np.asarray(cov, dtype=float).reshape(J.shape[0], J.shape[0])
    return (J @ c @ J.T).reshape(-1)


def _orientation_ned_frd(q_wxyz: np.ndarray) -> np.ndarray:
    if not np.all(np.isfinite(q_wxyz)) or np.linalg.norm(q_wxyz) < 1e-9:
        raise ValueError("orientation quaternion is zero or not finite")
    return quat_from_rot(A_NED_ENU @ rot_from_quat(q_wxyz) @ B_FLU_FRD)


def _header(ctx: Context, frame: str) -> Any:
    return msgs.header(ctx.stamp_ns, frame)


def _pose(ctx: Context, pose: Any) -> tuple[np.ndarray, np.ndarray]:
    p, q = _vec(pose.position), _quat_wxyz(pose.orientation)
    if ctx.ros:
        return A_NED_ENU @ p, _orientation_ned_frd(q)
    return p, q / np.linalg.norm(q)


def _pose_msg(p: np.ndarray, q: np.ndarray) -> Any:
    return msgs.Pose(position=msgs.point(p), orientation=msgs.quaternion(q))


def _block(M: np.ndarray) -> np.ndarray:
    J = np.zeros((6, 6))
    J[:3, :3] = M
    J[3:, 3:] = M
    return J


# --- camera --------------------------------------------------------------------------------------

_BAYER = {
    "bayer_rggb8": cv2.COLOR_BayerRG2BGR,
    "bayer_bggr8": cv2.COLOR_BayerBG2BGR,
    "bayer_gbrg8": cv2.COLOR_BayerGB2BGR,
    "bayer_grbg8": cv2.COLOR_BayerGR2BGR,
}


def image_to_bgr(msg: Any) -> np.ndarray:
    """A sensor_msgs/Image as an 8-bit BGR (or gray) array; rows honour ``step`` padding."""
    h, w, step = int(msg.height), int(msg.width), int(msg.step)
    enc = str(msg.encoding).lower()
    data = np.asarray(msg.data, dtype=np.uint8)
    if h <= 0 or w <= 0 or step <= 0 or data.size < h * step:
        raise ValueError(f"image {w}x{h} step {step} with {data.size} bytes")
    rows = data[: h * step].reshape(h, step)
    if enc in ("mono16", "16uc1"):
        px = rows[:, : w * 2].copy().view(">u2" if msg.is_bigendian else "<u2").reshape(h, w)
        return cv2.convertScaleAbs(px, alpha=255.0 / max(1, int(px.max())))
    channels = {"mono8": 1, "8uc1": 1, "bgr8": 3, "rgb8": 3, "8uc3": 3, "bgra8": 4, "rgba8": 4, "8uc4": 4}
    if enc in channels:
        c = channels[enc]
        px = rows[:, : w * c].reshape(h, w, c) if c > 1 else rows[:, :w]
        if enc == "rgb8":
            return cv2.cvtColor(px, cv2.COLOR_RGB2BGR)
        if enc == "rgba8":
            return cv2.cvtColor(px, cv2.COLOR_RGBA2BGR)
        if c == 4:
            return cv2.cvtColor(px, cv2.COLOR_BGRA2BGR)
        return np.ascontiguousarray(px)
    if enc in _BAYER:
        return cv2.cvtColor(np.ascontiguousarray(rows[:, :w]), _BAYER[enc])
    if enc in ("yuv422", "uyvy"):
        return cv2.cvtColor(rows[:, : w * 2].reshape(h, w, 2), cv2.COLOR_YUV2BGR_UYVY)
    if enc in ("yuv422_yuy2", "yuyv", "yuy2"):
        return cv2.cvtColor(rows[:, : w * 2].reshape(h, w, 2), cv2.COLOR_YUV2BGR_YUY2)
    raise ValueError(f"unsupported image encoding {msg.encoding!r}")


def _jpeg(img: np.ndarray, quality: int) -> bytes:
    ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, int(quality)])
    if not ok:
        raise ValueError("JPEG encoding failed")
    return buf.tobytes()


def from_image(msg: Any, ctx: Context) -> Any:
    jpeg = _jpeg(image_to_bgr(msg), ctx.config.camera.jpeg_quality)
    return msgs.CompressedImage(header=_header(ctx, "camera"), format="jpeg", data=msgs.u8(jpeg))


def from_compressed_image(msg: Any, ctx: Context) -> Any:
    data = bytes(np.asarray(msg.data, dtype=np.uint8).tobytes())
    fmt = str(msg.format).lower()
    if "jpeg" in fmt or "jpg" in fmt or data[:3] == b"\xff\xd8\xff":
        jpeg = data  # passed through untouched
    else:
        img = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)
        if img is None:
            raise ValueError(f"cannot decode compressed image format {msg.format!r}")
        jpeg = _jpeg(img, ctx.config.camera.jpeg_quality)
    return msgs.CompressedImage(header=_header(ctx, "camera"), format="jpeg", data=msgs.u8(jpeg))


def from_camera_info(msg: Any, ctx: Context) -> Any:
    d = np.asarray(_field(msg, "d", "D"), dtype=float)
    roi = msg.roi
    return msgs.CameraInfo(
        header=_header(ctx, "camera"),
        height=int(msg.height),
        width=int(msg.width),
        distortion_model=str(msg.distortion_model or "plumb_bob"),
        d=msgs.f64(d),
        k=msgs.f64(_field(msg, "k", "K"), 9),
        r=msgs.f64(_field(msg, "r", "R"), 9),
        p=msgs.f64(_field(msg, "p", "P"), 12),
        binning_x=int(msg.binning_x),
        binning_y=int(msg.binning_y),
        roi=msgs.RegionOfInterest(
            x_offset=int(roi.x_offset),
            y_offset=int(roi.y_offset),
            height=int(roi.height),
            width=int(roi.width),
            do_rectify=bool(roi.do_rectify),
        ),
    )


# --- navigation ------------------------------------------------------------------------------------


def from_imu(msg: Any, ctx: Context) -> Any:
    gyro, acc = _vec(msg.angular_velocity), _vec(msg.linear_acceleration)
    q = _quat_wxyz(msg.orientation)
    ocov = np.asarray(msg.orientation_covariance, dtype=float)
    gcov = np.asarray(msg.angular_velocity_covariance, dtype=float)
    acov = np.asarray(msg.linear_acceleration_covariance, dtype=float)
    orientation_known = ocov[0] != -1.0 and np.linalg.norm(q) > 1e-9
    if ctx.ros:
        gyro, acc = B_FLU_FRD @ gyro, B_FLU_FRD @ acc
        gcov, acov = _rotate_cov(gcov, B_FLU_FRD), _rotate_cov(acov, B_FLU_FRD)
        if orientation_known:
            q = _orientation_ned_frd(q)
            ocov = _rotate_cov(ocov, A_NED_ENU)
    if not orientation_known:
        q = np.array([1.0, 0.0, 0.0, 0.0])
        ocov = np.zeros(9)
        ocov[0] = -1.0
    return msgs.Imu(
        header=_header(ctx, "body"),
        orientation=msgs.quaternion(q),
        orientation_covariance=msgs.f64(ocov, 9),
        angular_velocity=msgs.vector3(gyro),
        angular_velocity_covariance=msgs.f64(gcov, 9),
        linear_acceleration=msgs.vector3(acc),
        linear_acceleration_covariance=msgs.f64(acov, 9),
    )


def from_fluid_pressure(msg: Any, ctx: Context) -> Any:
    p = float(msg.fluid_pressure)
    if not math.isfinite(p) or p <= 0:
        raise ValueError(f"fluid pressure {p}")
    return msgs.FluidPressure(header=_header(ctx, "body"), fluid_pressure=p, variance=float(msg.variance))


def from_odometry(msg: Any, ctx: Context) -> Any:
    p, q = _pose(ctx, msg.pose.pose)
    pcov = np.asarray(msg.pose.covariance, dtype=float)
    lin, ang = _vec(msg.twist.twist.linear), _vec(msg.twist.twist.angular)
    tcov = np.asarray(msg.twist.covariance, dtype=float)
    if ctx.ros:
        pcov = _rotate_cov(pcov, _block(A_NED_ENU))
        lin, ang = B_FLU_FRD @ lin, B_FLU_FRD @ ang
        tcov = _rotate_cov(tcov, _block(B_FLU_FRD))
    return msgs.Odometry(
        header=_header(ctx, "world"),
        child_frame_id="body",
        pose=msgs.PoseWithCovariance(pose=_pose_msg(p, q), covariance=msgs.f64(pcov, 36)),
        twist=msgs.TwistWithCovariance(
            twist=msgs.Twist(linear=msgs.vector3(lin), angular=msgs.vector3(ang)), covariance=msgs.f64(tcov, 36)
        ),
    )


def _pose_with_cov(ctx: Context, pose: Any, cov: np.ndarray | None) -> Any:
    p, q = _pose(ctx, pose)
    if cov is None:
        cov = np.zeros(36)
        cov[21] = cov[28] = cov[35] = -1.0  # orientation unknown (nav/fix convention)
    elif ctx.ros:
        cov = _rotate_cov(cov, _block(A_NED_ENU))
    return msgs.PoseWithCovarianceStamped(
        header=_header(ctx, "world"), pose=msgs.PoseWithCovariance(pose=_pose_msg(p, q), covariance=msgs.f64(cov, 36))
    )


def from_pose_with_covariance_stamped(msg: Any, ctx: Context) -> Any:
    return _pose_with_cov(ctx, msg.pose.pose, np.asarray(msg.pose.covariance, dtype=float))


def from_pose_stamped(msg: Any, ctx: Context) -> Any:
    return _pose_with_cov(ctx, msg.pose, None)


# --- sonar -----------------------------------------------------------------------------------------

_APERTURES_DEG = {"M750d": ((1.0e6, 20.0, 1), (1.5e6, 12.0, 2)), "M1200d": ((1.5e6, 20.0, 1), (9e9, 12.0, 2))}


def _vertical_aperture_and_mode(frequency_hz: float, model: str) -> tuple[float, int]:
    """Elevation beamwidth (rad) and master mode from the frequency (docs/protocols.md 1.10)."""
    if not frequency_hz or not math.isfinite(frequency_hz):
        return NAN, 0
    for limit, deg, mode in _APERTURES_DEG.get(model, _APERTURES_DEG["M750d"]):
        if frequency_hz < limit:
            return math.radians(deg), mode
    return math.radians(12.0), 2


def _image_to_u8_or_u16(raw: np.ndarray, dtype: int, big_endian: bool, n: int) -> tuple[np.ndarray, int]:
    kinds = {0: "u1", 1: "i1", 2: "u2", 3: "i2", 4: "u4", 5: "i4", 6: "u8", 7: "i8", 8: "f4", 9: "f8"}
    if dtype not in kinds:
        raise ValueError(f"sonar image dtype {dtype}")
    dt = np.dtype(kinds[dtype]).newbyteorder(">" if big_endian else "<")
    if raw.size < n * dt.itemsize:
        raise ValueError(f"sonar image has {raw.size} bytes, needs {n * dt.itemsize}")
    v = raw[: n * dt.itemsize].view(dt)
    if dtype == 0:
        return v.astype(np.uint8), 1
    if dtype == 2:
        return v.astype("<u2").view(np.uint8), 2
    # other types: scaled into 16 bits (the relative intensity is what fusion uses)
    f = v.astype(np.float64)
    f = np.clip(f - min(0.0, float(np.nanmin(f))), 0, None)
    top = float(np.nanmax(f)) or 1.0
    return np.nan_to_num(f / top * 65535.0).astype("<u2").view(np.uint8), 2


def from_projected_sonar_image(msg: Any, ctx: Context) -> Any:
    dirs = np.array([[d.x, d.y, d.z] for d in msg.beam_directions], dtype=float).reshape(-1, 3)
    ranges = np.asarray(msg.ranges, dtype=float)
    n_beams = int(msg.image.beam_count) or len(dirs)
    if len(dirs) != n_beams or n_beams == 0 or ranges.size == 0:
        raise ValueError(f"{len(dirs)} beam directions for {n_beams} beams, {ranges.size} ranges")
    bearings = np.arctan2(-dirs[:, 1], dirs[:, 2])
    res = float(np.median(np.diff(ranges))) if ranges.size > 1 else float(ranges[0]) * 2
    image, bps = _image_to_u8_or_u16(
        np.asarray(msg.image.data, dtype=np.uint8),
        int(msg.image.dtype),
        bool(msg.image.is_bigendian),
        ranges.size * n_beams,
    )
    info = msg.ping_info
    freq = float(info.frequency)
    model = ctx.config.sonar.model
    vert, mode = _vertical_aperture_and_mode(freq, model)
    if len(info.tx_beamwidths):
        vert = float(np.asarray(info.tx_beamwidths)[0])
    spacing = float(np.median(np.abs(np.diff(bearings)))) if n_beams > 1 else 0.0
    return msgs.SonarPing(
        header=_header(ctx, "sonar"),
        device_model="",
        device_id=0,
        ping_id=int(info.ping_no) & 0xFFFFFFFF,
        master_mode=mode,
        frequency_hz=freq,
        speed_of_sound_mps=float(info.sound_speed),
        range_m=float(ranges[-1] + res / 2),
        range_resolution_m=res,
        gain_percent=NAN,
        horizontal_aperture_rad=float(bearings.max() - bearings.min() + spacing),
        vertical_aperture_rad=vert,
        n_ranges=int(ranges.size),
        n_beams=n_beams,
        bearings_rad=msgs.f32(bearings),
        bytes_per_sample=bps,
        image=msgs.u8(image),
        row_gains=msgs.f32([]),
    )


def _decode_ping_image(ping: Any) -> np.ndarray:
    if hasattr(ping, "format"):  # CompressedImage
        img = cv2.imdecode(np.asarray(ping.data, dtype=np.uint8), cv2.IMREAD_UNCHANGED)
        if img is None:
            raise ValueError(f"cannot decode the ping image ({ping.format!r})")
    else:  # sensor_msgs/Image (OculusPingUncompressed)
        h, w = int(ping.height), int(ping.width)
        data = np.asarray(ping.data, dtype=np.uint8)
        if data.size < h * w:
            raise ValueError(f"ping image {w}x{h} with {data.size} bytes")
        img = data[: h * w].reshape(h, w)
    if img.ndim == 3:
        img = img[:, :, 0]
    return img


def from_oculus_ping(msg: Any, ctx: Context) -> Any:
    n_ranges, n_beams = int(msg.num_ranges), int(msg.num_beams)
    bearings = np.asarray(msg.bearings, dtype=np.int64) * (math.pi / 18000.0)
    if bearings.size != n_beams or n_beams == 0 or n_ranges == 0:
        raise ValueError(f"{bearings.size} bearings for {n_beams} beams x {n_ranges} ranges")
    img = _decode_ping_image(msg.ping)
    if img.shape == (n_beams, n_ranges) and n_beams != n_ranges:
        img = img.T
    if img.shape != (n_ranges, n_beams):
        raise ValueError(f"ping image {img.shape} is not {n_ranges} ranges x {n_beams} beams")
    bps = 2 if img.dtype == np.uint16 else 1
    data = np.ascontiguousarray(img.astype("<u2" if bps == 2 else np.uint8)).view(np.uint8).reshape(-1)
    fire = msg.fire_msg
    mode = int(fire.mode)
    model = ctx.config.sonar.model
    freq = float(_field(msg, "frequency", default=0.0) or 0.0)
    if not freq:  # the older message has no frequency: the mode's nominal one
        freq = {("M750d", 1): 750e3, ("M750d", 2): 1.2e6, ("M1200d", 1): 1.2e6, ("M1200d", 2): 2.1e6}.get(
            (model, mode), 0.0
        )
    vert, _ = _vertical_aperture_and_mode(freq, model)
    sos = float(_field(msg, "speed_of_sound", default=0.0) or 0.0) or float(fire.speed_of_sound)
    res = float(msg.range_resolution)
    spacing = float(np.median(np.abs(np.diff(bearings)))) if n_beams > 1 else 0.0
    return msgs.SonarPing(
        header=_header(ctx, "sonar"),
        device_model="",
        device_id=0,
        ping_id=int(msg.ping_id),
        master_mode=mode,
        frequency_hz=freq,
        speed_of_sound_mps=sos,
        range_m=float(fire.range) or n_ranges * res,
        range_resolution_m=res,
        gain_percent=float(fire.gain),
        horizontal_aperture_rad=float(bearings.max() - bearings.min() + spacing),
        vertical_aperture_rad=vert,
        n_ranges=n_ranges,
        n_beams=n_beams,
        bearings_rad=msgs.f32(bearings),
        bytes_per_sample=bps,
        image=msgs.u8(data),
        row_gains=msgs.f32([]),
    )


# --- DVL -------------------------------------------------------------------------------------------


def from_dvl(msg: Any, ctx: Context) -> Any:
    """Any DVL message with a ``velocity`` Vector3 (Water Linked A50 ROS 1/2, marine_acoustic_msgs/Dvl,
    UUV-simulator style): device frame -> body FRD with ``frames.body_T_dvl``."""
    cfg = ctx.config.dvl
    v = _vec(msg.velocity)
    cov_raw = _field(msg, "velocity_covar", "velocity_covariance", "covariance")
    cov = np.asarray(cov_raw, dtype=float).reshape(-1) if cov_raw is not None else np.zeros(0)
    fom = float(_field(msg, "fom", default=-1.0))
    valid = _field(msg, "velocity_valid")
    if valid is None:
        good = _field(msg, "num_good_beams")
        valid = (good is None or int(good) >= 3) and not (cov.size == 9 and cov[0] < 0)
    valid = bool(valid) and bool(np.all(np.isfinite(v)))
    if cov.size != 9 or not np.all(np.isfinite(cov)) or cov[0] <= 0:
        sigma = cfg.velocity_sigma_mps if valid else cfg.lost_sigma_mps
        cov = np.eye(3).reshape(-1) * sigma**2
    if not valid:
        v = np.zeros(3)
        cov = np.eye(3).reshape(-1) * cfg.lost_sigma_mps**2
    R = RigidTransform.from_config(ctx.config.frames.body_T_dvl).R
    altitude = float(_field(msg, "altitude", default=-1.0))
    msgtype = getattr(msg, "__msgtype__", "")
    source = "a50" if msgtype.startswith(("waterlinked_a50_ros_driver/", "dvl_msgs/")) else "bag"
    return msgs.DvlVelocity(
        header=_header(ctx, "body"),
        velocity=msgs.vector3(R @ v),
        covariance=msgs.f64(_rotate_cov(cov, R), 9),
        valid=valid,
        figure_of_merit_mps=fom,
        altitude_m=altitude if altitude > 0 else -1.0,
        source=source,
    )
