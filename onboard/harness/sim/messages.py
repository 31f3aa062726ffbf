"""Simulator samples -> bus messages (the registry's types, onboard/bus/types.py)."""

from __future__ import annotations

import numpy as np

from onboard.harness.sim.camera import CameraModel
from onboard.harness.sim.core import VisibleObject
from onboard.harness.sim.sonar import SonarSettings
from onboard.harness.sim.world import TruthObject
from onboard.bus import types as m
from onboard.bus.masks import rle_encode
from onboard.frames import quat_from_rot


def compressed_image(stamp_ns: int, jpeg: bytes) -> m.CompressedImage:
    return m.CompressedImage(header=m.header(stamp_ns, "camera"), format="jpeg", data=m.u8(jpeg))


def camera_info(stamp_ns: int, cam: CameraModel) -> m.CameraInfo:
    K = cam.K
    P = np.zeros((3, 4))
    P[:3, :3] = K
    return m.CameraInfo(
        header=m.header(stamp_ns, "camera"),
        height=cam.height,
        width=cam.width,
        distortion_model="plumb_bob",
        d=m.f64(cam.D),
        k=m.f64(K, 9),
        r=m.f64(np.eye(3), 9),
        p=m.f64(P, 12),
        binning_x=0,
        binning_y=0,
        roi=m.RegionOfInterest(x_offset=0, y_offset=0, height=0, width=0, do_rectify=False),
    )


def sonar_ping(
    stamp_ns: int,
    settings: SonarSettings,
    image: np.ndarray,
    bearings_rad: np.ndarray,
    *,
    ping_id: int,
    device_id: int,
    speed_of_sound_mps: float,
    row_gains: np.ndarray | None = None,
) -> m.SonarPing:
    h_deg, v_deg, freq, _bw, _max = settings.mode
    bps = 2 if image.dtype == np.uint16 else 1
    raw = np.ascontiguousarray(image.astype("<u2") if bps == 2 else image.astype(np.uint8)).view(np.uint8).reshape(-1)
    n_r, n_b = image.shape
    return m.SonarPing(
        header=m.header(stamp_ns, "sonar"),
        device_model=settings.model,
        device_id=int(device_id),
        ping_id=int(ping_id),
        master_mode=int(settings.master_mode),
        frequency_hz=float(freq),
        speed_of_sound_mps=float(speed_of_sound_mps),
        range_m=float(settings.range_m),
        range_resolution_m=float(settings.range_resolution_m),
        gain_percent=float(settings.gain_percent),
        horizontal_aperture_rad=float(np.radians(h_deg)),
        vertical_aperture_rad=float(np.radians(v_deg)),
        n_ranges=int(n_r),
        n_beams=int(n_b),
        bearings_rad=m.f32(bearings_rad),
        bytes_per_sample=bps,
        image=raw,
        row_gains=m.f32(row_gains if row_gains is not None else np.zeros(0)),
    )


def _diag(values: list[float], n: int) -> np.ndarray:
    c = np.zeros((n, n))
    c[np.diag_indices(n)] = values
    return c.reshape(-1)


def imu(stamp_ns: int, gyro: np.ndarray, accel: np.ndarray, gyro_var: float, accel_var: float) -> m.Imu:
    ocov = np.zeros(9)
    ocov[0] = -1.0
    return m.Imu(
        header=m.header(stamp_ns, "body"),
        orientation=m.quaternion((1.0, 0.0, 0.0, 0.0)),
        orientation_covariance=ocov,
        angular_velocity=m.vector3(gyro),
        angular_velocity_covariance=m.f64(_diag([gyro_var] * 3, 3)),
        linear_acceleration=m.vector3(accel),
        linear_acceleration_covariance=m.f64(_diag([accel_var] * 3, 3)),
    )


def attitude(stamp_ns: int, R_wb: np.ndarray) -> m.QuaternionStamped:
    return m.QuaternionStamped(header=m.header(stamp_ns, "world"), quaternion=m.quaternion(quat_from_rot(R_wb)))


def pressure(stamp_ns: int, pa: float, sigma_pa: float) -> m.FluidPressure:
    return m.FluidPressure(header=m.header(stamp_ns, "body"), fluid_pressure=float(pa), variance=float(sigma_pa**2))


def dvl_velocity(
    stamp_ns: int, v_body: np.ndarray, valid: bool, fom: float, altitude: float, sigma: float, lost_sigma: float = 10.0
) -> m.DvlVelocity:
    var = sigma * sigma if valid else lost_sigma * lost_sigma
    return m.DvlVelocity(
        header=m.header(stamp_ns, "body"),
        velocity=m.vector3(v_body if valid else (0, 0, 0)),
        covariance=m.f64(_diag([var] * 3, 3)),
        valid=bool(valid),
        figure_of_merit_mps=float(fom),
        altitude_m=float(altitude if valid else -1.0),
        source="sim",
    )


def pose_cov(
    stamp_ns: int, frame: str, position: np.ndarray, q_wxyz: np.ndarray, pos_var: np.ndarray, rot_var: float | None
) -> m.PoseWithCovarianceStamped:
    cov = np.zeros((6, 6))
    cov[0, 0], cov[1, 1], cov[2, 2] = pos_var
    if rot_var is None:
        cov[3, 3] = cov[4, 4] = cov[5, 5] = -1.0
    else:
        cov[3, 3] = cov[4, 4] = cov[5, 5] = rot_var
    return m.PoseWithCovarianceStamped(
        header=m.header(stamp_ns, frame),
        pose=m.PoseWithCovariance(
            pose=m.Pose(position=m.point(position), orientation=m.quaternion(q_wxyz)), covariance=m.f64(cov, 36)
        ),
    )


def truth_pose(
    stamp_ns: int, position: np.ndarray, R_wb: np.ndarray, v_body: np.ndarray, omega_body: np.ndarray
) -> m.Odometry:
    return m.Odometry(
        header=m.header(stamp_ns, "world"),
        child_frame_id="body",
        pose=m.PoseWithCovariance(
            pose=m.Pose(position=m.point(position), orientation=m.quaternion(quat_from_rot(R_wb))),
            covariance=m.f64(np.zeros(36), 36),
        ),
        twist=m.TwistWithCovariance(
            twist=m.Twist(linear=m.vector3(v_body), angular=m.vector3(omega_body)), covariance=m.f64(np.zeros(36), 36)
        ),
    )


def truth_objects(stamp_ns: int, objects: list[TruthObject]) -> m.TruthObjects:
    return m.TruthObjects(
        header=m.header(stamp_ns, "world"),
        objects=[
            m.TruthObject(
                id=o.id,
                class_id=o.class_id,
                class_name=o.class_name,
                position=m.point(o.position),
                size=m.vector3(o.size),
                yaw_rad=float(o.yaw_rad),
            )
            for o in objects
        ],
    )


def truth_masks(stamp_ns: int, width: int, height: int, visible: list[VisibleObject]) -> m.ObjectObservations:
    objs = []
    for i, v in enumerate(visible):
        x, y, w, h = v.bbox
        objs.append(
            m.ObjectObservation(
                index=i,
                truth_id=v.id,
                class_id=v.class_id,
                class_name=v.class_name,
                centroid_u=float(v.centroid_u),
                centroid_v=float(v.centroid_v),
                bbox_x=int(x),
                bbox_y=int(y),
                bbox_width=int(w),
                bbox_height=int(h),
                area_px=int(v.area),
                score=1.0,
                mask_width=int(width),
                mask_height=int(height),
                mask_rle=m.u32(rle_encode(v.mask)),
                embedding_kind="",
                embedding_rows=0,
                embedding=m.f32(np.zeros(0)),
            )
        )
    return m.ObjectObservations(
        header=m.header(stamp_ns, "camera"), image_width=int(width), image_height=int(height), objects=objs
    )
