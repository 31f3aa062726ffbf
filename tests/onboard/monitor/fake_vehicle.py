"""A vehicle for monitor tests: a synthetic dive recording and a live replay of it onto the bus.

:func:`make_dive` writes an OASIS MCAP with every stream the monitor shows (poses, map, health,
MAVLink output, objects with masks, measurements, camera JPEGs, sonar pings, DVL, IMU).
:class:`ReplayVehicle` is the vehicle side: a router-mode Zenoh session listening on a port that
publishes the recording's payloads in real time, looping, with the header stamps rewritten to the
wall clock (as a live vehicle's would be). It can be stopped and started again on the same port,
which is how the tests make the vehicle disappear and come back.
"""

from __future__ import annotations

import math
import struct
import threading
import time
from pathlib import Path

import cv2
import numpy as np

from onboard.bus import types as m
from onboard.bus.masks import rle_encode
from onboard.bus.recording import RecordingReader, RecordingWriter
from onboard.config import OasisConfig, ZenohConfig
from onboard.frames import quat_from_rpy

W, H = 640, 480
COMPONENTS = (
    "driver_oculus",
    "driver_dvl",
    "driver_camera",
    "driver_ardusub",
    "perception",
    "fusion",
    "ekf",
    "mapper",
    "autopilot_output",
    "health_alerts",
)
LANDMARKS = [
    (6.0, 2.0, 9.5, 0),
    (9.0, -3.0, 9.8, 1),
    (3.0, -6.0, 9.6, 0),
    (-2.0, -4.0, 9.7, 2),
    (-4.0, 3.0, 9.9, 1),
    (1.0, 7.0, 9.4, 2),
]


def _pose(t: float) -> tuple[tuple[float, float, float], float]:
    """A 12 m-radius circle at 5 m depth, 0.3 m/s; yaw along the track."""
    w = 0.3 / 12.0
    return (12.0 * math.cos(w * t), 12.0 * math.sin(w * t), 5.0 + 0.2 * math.sin(0.1 * t)), w * t + math.pi / 2


def _odometry(t_ns: int, pos: tuple[float, float, float], yaw: float, sigma: float) -> object:
    q = quat_from_rpy(0.01, -0.02, yaw)
    cov = np.zeros(36)
    cov[0] = cov[7] = sigma**2
    cov[14] = 0.02**2
    cov[21] = cov[28] = math.radians(1.0) ** 2
    cov[35] = math.radians(2.5) ** 2
    return m.Odometry(
        header=m.header(t_ns, "world"),
        child_frame_id="body",
        pose=m.PoseWithCovariance(
            pose=m.Pose(position=m.point(pos), orientation=m.quaternion(q)), covariance=m.f64(cov, 36)
        ),
        twist=m.TwistWithCovariance(
            twist=m.Twist(linear=m.vector3((0.3, 0.0, 0.0)), angular=m.vector3((0.0, 0.0, 0.025))),
            covariance=m.f64(np.eye(6).reshape(-1) * 1e-3, 36),
        ),
    )


def health(
    t_ns: int,
    name: str,
    state: int = 0,
    status: str = "running",
    processed: int = 0,
    failed: int = 0,
    last_error: str = "",
    inputs: tuple[str, ...] = (),
) -> object:
    return m.Health(
        header=m.header(t_ns),
        component=name,
        state=state,
        status=status,
        input_names=list(inputs),
        input_rates_hz=m.f32([10.0] * len(inputs)),
        latency_ms=3.5,
        processed=processed,
        dropped=0,
        failed=failed,
        last_error=last_error,
    )


def _camera_frame(i: int) -> bytes:
    y = np.linspace(40, 110, H, dtype=np.float32)[:, None]
    img = np.dstack([np.broadcast_to(y * 0.6, (H, W)), np.broadcast_to(y, (H, W)), np.broadcast_to(y * 0.8, (H, W))])
    img = img.astype(np.uint8).copy()
    cv2.circle(img, (200 + 3 * (i % 20), 260), 60, (40, 140, 200), -1)
    cv2.rectangle(img, (400, 180), (520, 330), (160, 160, 60), -1)
    ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, 80])
    assert ok
    return buf.tobytes()


def _objects(t_ns: int, i: int) -> object:
    objs = []
    for k, (cx, cy, rw, rh) in enumerate(((200 + 3 * (i % 20), 260, 60, 60), (460, 255, 60, 75))):
        mask = np.zeros((H // 2, W // 2), dtype=bool)  # masks on a half-resolution grid
        yy, xx = np.mgrid[0 : H // 2, 0 : W // 2]
        mask[((xx - cx / 2) / (rw / 2)) ** 2 + ((yy - cy / 2) / (rh / 2)) ** 2 <= 1.0] = True
        objs.append(
            m.ObjectObservation(
                index=k,
                truth_id=-1,
                class_id=-1,
                class_name="",
                centroid_u=float(cx),
                centroid_v=float(cy),
                bbox_x=int(cx - rw),
                bbox_y=int(cy - rh),
                bbox_width=int(2 * rw),
                bbox_height=int(2 * rh),
                area_px=int(mask.sum() * 4),
                score=0.8 - 0.1 * k,
                mask_width=W // 2,
                mask_height=H // 2,
                mask_rle=m.u32(rle_encode(mask)),
                embedding_kind="pa",
                embedding_rows=1,
                embedding=m.f32(np.ones(8) / math.sqrt(8)),
            )
        )
    return m.ObjectObservations(header=m.header(t_ns, "camera"), image_width=W, image_height=H, objects=objs)


def _measurements(t_ns: int) -> object:
    meas = [
        m.ObjectMeasurement(
            observation_index=0,
            truth_id=-1,
            class_id=-1,
            bearing_rad=-0.2,
            elevation_rad=0.05,
            range_m=4.2,
            point_body=m.point((4.1, -0.8, 0.2)),
            covariance_body=m.f64(np.eye(3).reshape(-1) * 0.01, 9),
            embedding_kind="pa",
            embedding_rows=1,
            embedding=m.f32(np.ones(8) / math.sqrt(8)),
        )
    ]
    return m.ObjectMeasurements(header=m.header(t_ns, "body"), sonar_stamp_ns=t_ns, unranged_count=1, measurements=meas)


def _sonar(t_ns: int, i: int) -> object:
    n_r, n_b = 300, 256
    img = (np.random.default_rng(i).random((n_r, n_b)) * 40).astype(np.uint8)
    img[180:200, 90:110] = 230
    img[120:130, 170:200] = 180
    bearings = np.linspace(-math.radians(65), math.radians(65), n_b)
    return m.SonarPing(
        header=m.header(t_ns, "sonar"),
        device_model="M750d",
        device_id=1,
        ping_id=i,
        master_mode=1,
        frequency_hz=750e3,
        speed_of_sound_mps=1500.0,
        range_m=10.0,
        range_resolution_m=10.0 / n_r,
        gain_percent=50.0,
        horizontal_aperture_rad=math.radians(130),
        vertical_aperture_rad=math.radians(20),
        n_ranges=n_r,
        n_beams=n_b,
        bearings_rad=m.f32(bearings),
        bytes_per_sample=1,
        image=m.u8(img.reshape(-1)),
        row_gains=m.f32([]),
    )


def _landmarks(t_ns: int, n: int, keyframes: int) -> object:
    lms = []
    for k, (x, y, z, g) in enumerate(LANDMARKS[:n]):
        cov = np.diag([0.04 + 0.01 * k, 0.03, 0.02])
        lms.append(
            m.Landmark(
                id=k + 1,
                position=m.point((x, y, z)),
                covariance=m.f64(cov.reshape(-1), 9),
                semantic_group=g,
                class_id=-1,
                observation_count=3 + 2 * k,
                tentative=k == n - 1,
                embedding_kind="pa",
                embedding_rows=1,
                embedding=m.f32(np.ones(8) / math.sqrt(8)),
            )
        )
    return m.LandmarkMap(header=m.header(t_ns, "world"), keyframe_count=keyframes, landmarks=lms)


def make_dive(path: Path, seconds: float = 12.0, t0_ns: int = 1_700_000_000_000_000_000) -> Path:
    """Write a synthetic dive of ``seconds`` to ``path``."""
    frames = [_camera_frame(i) for i in range(4)]
    events: list[tuple[int, str, object]] = []
    dt_ns = 10_000_000  # 100 Hz base tick
    for k in range(int(seconds * 100)):
        t = k * 0.01
        t_ns = t0_ns + k * dt_ns
        pos, yaw = _pose(t)
        if k % 2 == 0:
            events.append(
                (
                    t_ns,
                    "autopilot/imu",
                    m.Imu(
                        header=m.header(t_ns, "body"),
                        orientation=m.quaternion((1, 0, 0, 0)),
                        orientation_covariance=m.f64([-1] + [0] * 8, 9),
                        angular_velocity=m.vector3((0, 0, 0.025)),
                        angular_velocity_covariance=m.f64(np.zeros(9), 9),
                        linear_acceleration=m.vector3((0, 0, -9.81)),
                        linear_acceleration_covariance=m.f64(np.zeros(9), 9),
                    ),
                )
            )
        if k % 5 == 0:
            drift = (0.02 * t, -0.015 * t, 0.0)
            events.append(
                (t_ns, "nav/odometry", _odometry(t_ns, tuple(p + d for p, d in zip(pos, drift)), yaw, 0.05 + 0.01 * t))
            )
        if k % 10 == 0:
            events.append((t_ns, "nav/corrected", _odometry(t_ns, pos, yaw, 0.12)))
            i = k // 10
            events.append(
                (
                    t_ns,
                    "camera/image",
                    m.CompressedImage(
                        header=m.header(t_ns, "camera"), format="jpeg", data=m.u8(frames[i % len(frames)])
                    ),
                )
            )
            events.append((t_ns, "sonar/ping", _sonar(t_ns, i)))
        if k % 12 == 0:
            events.append(
                (
                    t_ns,
                    "dvl/velocity",
                    m.DvlVelocity(
                        header=m.header(t_ns, "body"),
                        velocity=m.vector3((0.3, 0.0, 0.0)),
                        covariance=m.f64(np.eye(3).reshape(-1) * 1e-4, 9),
                        valid=True,
                        figure_of_merit_mps=0.004,
                        altitude_m=4.8,
                        source="sim",
                    ),
                )
            )
        if k % 50 == 0:
            i = k // 50
            img_ns = t_ns - 200_000_000 if k >= 20 else t_ns
            # objects of the frame taken 0.2 s earlier (perception latency); frames are 10 Hz
            events.append((t_ns, "perception/objects", _objects(img_ns, (img_ns - t0_ns) // 100_000_000)))
            events.append((t_ns, "perception/measurements", _measurements(img_ns)))
        if k % 100 == 0:
            s = k // 100
            events.append(
                (
                    t_ns,
                    "autopilot/output",
                    m.NavOutputStatus(
                        header=m.header(t_ns),
                        state="sending",
                        message_type="VISION_POSITION_ESTIMATE",
                        sent_count=5 * s,
                        suppressed_count=1,
                        reset_counter=1,
                        last_sent_age_s=0.12,
                        autopilot_version="4.5.1",
                        last_reason="",
                    ),
                )
            )
            events.append(
                (
                    t_ns,
                    "health/supervisor",
                    health(
                        t_ns,
                        "supervisor",
                        status="10/10 processes up; restarts ekf=1",
                        failed=1,
                        last_error="ekf: health of ekf stopped 5.1 s ago",
                    ),
                )
            )
            for name in COMPONENTS:
                status = {
                    "mapper": "associated 41, new 6, gated out 3, tentative 1; 12 ms/keyframe",
                    "driver_dvl": "bottom lock, altitude 4.8 m",
                    "ekf": "DVL+IMU+depth, 50 Hz",
                }.get(name, "running")
                events.append((t_ns, f"health/{name}", health(t_ns, name, status=status, processed=s * 10)))
            events.append((t_ns, "map/landmarks", _landmarks(t_ns, min(len(LANDMARKS), 2 + s // 2), 10 + 3 * s)))
    events.sort(key=lambda e: e[0])
    with RecordingWriter(path) as w:
        for t_ns, name, msg in events:
            w.write(name, msg, t_ns)
    return path


_STAMP = struct.Struct("<iI")


def restamp(payload: bytes, stamp_ns: int) -> bytes:
    """The payload with its header stamp replaced (little-endian CDR, header first)."""
    b = bytearray(payload)
    _STAMP.pack_into(b, 4, *divmod(int(stamp_ns), 1_000_000_000))
    return bytes(b)


class ReplayVehicle:
    """Publishes a recording live (looping, restamped to the wall clock) from a router on ``port``."""

    def __init__(self, recording: Path, port: int, vehicle: str = "bluerov2") -> None:
        self.recording = recording
        self.port = port
        self.vehicle = vehicle
        with RecordingReader(recording) as r:
            self.messages = [(rm.stream, rm.log_time_ns, rm.payload) for rm in r.messages()]
        self.bus = None
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self.published = 0
        self.loops = 0

    def start(self) -> ReplayVehicle:
        from onboard.bus import Bus

        cfg = OasisConfig()
        cfg.vehicle.id = self.vehicle
        zc = ZenohConfig(
            mode="router",
            listen=[f"tcp/127.0.0.1:{self.port}"],
            connect=[],
            multicast_scouting=False,
            gossip_scouting=False,
            shared_memory=False,
        )
        self.bus = Bus.open(cfg, zenoh_cfg=zc)
        self._stop.clear()
        self._thread = threading.Thread(target=self._loop, daemon=True)
        self._thread.start()
        return self

    def _loop(self) -> None:
        from onboard.bus.streams import STREAMS

        pubs = {}
        t_first = self.messages[0][1]
        while not self._stop.is_set():
            wall0 = time.monotonic()
            epoch0 = time.time_ns()
            for stream, t_ns, payload in self.messages:
                due = wall0 + (t_ns - t_first) * 1e-9
                while not self._stop.is_set() and time.monotonic() < due:
                    time.sleep(min(0.005, max(0.0, due - time.monotonic())))
                if self._stop.is_set():
                    return
                pub = pubs.get(stream)
                if pub is None:
                    spec = next(s for s in STREAMS.values() if s.matches(stream))
                    params = {}
                    if spec.params:
                        params = {spec.params[0]: stream.split("/", 1)[1]}
                    pub = pubs[stream] = self.bus.publisher(spec.name, **params)
                pub.put_raw(restamp(payload, epoch0 + (t_ns - t_first)))
                self.published += 1
            self.loops += 1

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(3.0)
        if self.bus is not None:
            self.bus.close()
            self.bus = None
