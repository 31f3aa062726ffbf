"""``oasis monitor --foxglove``: the vehicle's bus as a Foxglove WebSocket server (foxglove-sdk).

The server speaks ``foxglove.sdk.v1`` (dependencies.md 2g; viewers that only offer
``foxglove.websocket.v1`` are refused). Channels (sent only to clients that subscribe):

- every bus stream as it travels, ``/<stream>`` (``/camera/image``, ``/health/ekf`` ...), CDR with
  its ROS 2 ``ros2msg`` schema, so any field can be plotted or inspected;
- derived views with foxglove.messages schemas (protobuf):

  ========================= ======================= ==================================================
  topic                     schema                  what
  ========================= ======================= ==================================================
  /viz/camera_overlay       CompressedImage         camera frame with the discovered masks drawn on it
  /viz/masks                ImageAnnotations        mask outlines + labels, to overlay on /camera/image
  /viz/sonar_fan            CompressedImage         the ping as a fan (sonar at the bottom, starboard right)
  /viz/trajectory           SceneUpdate             odometry (blue) and corrected (green) trajectories
  /viz/landmarks            SceneUpdate             landmarks: 2-sigma ellipsoids coloured by semantic group, labels
  /viz/pose_corrected       PoseInFrame             latest corrected pose (world)
  /viz/pose_odometry        PoseInFrame             latest odometry pose (world)
  /tf                       FrameTransforms         map->world, world->body, world->body_odometry, body->camera/sonar/dvl
  /viz/warnings             Log                     the dashboard's warning events
  /location                 LocationFix             the corrected position as latitude/longitude (Map panel), from
                                                    the configured origin (output.origin_*; not sent while 0, 0)
  ========================= ======================= ==================================================

- ``/diagnostics`` (diagnostic_msgs/DiagnosticArray, CDR; Foxglove's Diagnostics panel): one status
  per unit from its ``health/<unit>`` (OK/DEGRADED/ERROR -> OK/WARN/ERROR, silent -> STALE) with its
  counts, latency and input rates as key/values, once per :meth:`FoxgloveBridge.tick`.

Frames: ``world`` is local NED and ``body`` FRD (docs/conventions.md). Foxglove's 3-D view is z-up, so a
static ``map`` frame (ENU: x east, y north, z up) is the parent of ``world``; the shipped layout
displays ``map`` so the vehicle is the right way up. Message log times are the bus stamps.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections import OrderedDict
from typing import Any

import numpy as np

from onboard.bus import types as msgs
from onboard.frames import RigidTransform, quat_from_rot
from onboard.monitor.overlay import PALETTE_BGR, draw_overlay, label, mask_outlines
from onboard.monitor.sonar_fan import encode_jpeg, fan_image
from onboard.monitor.state import health_stale_after

log = logging.getLogger("oasis.monitor.foxglove")

# ENU_R_NED: x_enu = y_ned (east), y_enu = x_ned (north), z_enu = -z_ned; as a quaternion (w,x,y,z)
MAP_R_WORLD_WXYZ = (0.0, math.sqrt(0.5), math.sqrt(0.5), 0.0)

# semantic-group colours (RGB 0..1), one per group id modulo the list; -1 (none) is grey
GROUP_COLORS = [
    (0.90, 0.10, 0.29),
    (0.24, 0.71, 0.29),
    (1.00, 0.88, 0.10),
    (0.00, 0.51, 0.78),
    (0.96, 0.51, 0.19),
    (0.57, 0.12, 0.71),
    (0.27, 0.94, 0.94),
    (0.94, 0.20, 0.90),
    (0.82, 0.96, 0.24),
    (0.98, 0.75, 0.83),
    (0.00, 0.50, 0.50),
    (0.86, 0.75, 1.00),
    (0.67, 0.43, 0.16),
    (1.00, 0.98, 0.78),
    (0.50, 0.00, 0.00),
    (0.67, 1.00, 0.76),
]
GREY = (0.6, 0.6, 0.6)
VIZ_TOPICS = (
    "/viz/camera_overlay",
    "/viz/masks",
    "/viz/sonar_fan",
    "/viz/trajectory",
    "/viz/landmarks",
    "/viz/pose_corrected",
    "/viz/pose_odometry",
    "/tf",
    "/viz/warnings",
    "/location",
    "/diagnostics",
)
DIAGNOSTICS_TYPE = "diagnostic_msgs/msg/DiagnosticArray"
# health state -> DiagnosticStatus level (OK 0, WARN 1, ERROR 2, STALE 3)
DIAGNOSTIC_LEVEL = {0: 0, 1: 1, 2: 2, 3: 1, 4: 1}
STALE_LEVEL = 3
WGS84_A, WGS84_E2 = 6378137.0, 6.69437999014e-3


def ned_to_geodetic(
    lat0_deg: float, lon0_deg: float, alt0_m: float, ned: tuple[float, float, float]
) -> tuple[float, float, float]:
    """(latitude deg, longitude deg, altitude m) of a local NED offset from an origin (tangent plane:
    metre-level over a dive's few hundred metres)."""
    lat0 = math.radians(lat0_deg)
    s = 1.0 - WGS84_E2 * math.sin(lat0) ** 2
    r_meridian = WGS84_A * (1.0 - WGS84_E2) / s**1.5
    r_normal = WGS84_A / math.sqrt(s)
    lat = lat0_deg + math.degrees(ned[0] / r_meridian)
    lon = lon0_deg + math.degrees(ned[1] / (r_normal * max(math.cos(lat0), 1e-9)))
    return lat, lon, alt0_m - ned[2]


def group_color(group: int) -> tuple[float, float, float]:
    return GREY if group < 0 else GROUP_COLORS[group % len(GROUP_COLORS)]


def covariance_ellipsoid(cov: np.ndarray, k: float = 2.0) -> tuple[tuple[float, float, float], np.ndarray]:
    """(full axis lengths, orientation quaternion w,x,y,z) of the ``k``-sigma ellipsoid of a 3x3 covariance."""
    c = np.asarray(cov, dtype=float).reshape(3, 3)
    c = 0.5 * (c + c.T)
    if not np.all(np.isfinite(c)):
        return (0.3, 0.3, 0.3), np.array([1.0, 0.0, 0.0, 0.0])
    vals, vecs = np.linalg.eigh(c)
    if np.linalg.det(vecs) < 0:
        vecs[:, 0] = -vecs[:, 0]
    axes = tuple(float(np.clip(2.0 * k * math.sqrt(max(v, 0.0)), 0.05, 50.0)) for v in vals)
    return axes, quat_from_rot(vecs)


class Trail:
    """A decimated, bounded trajectory (world NED points)."""

    def __init__(self, max_points: int, min_step_m: float = 0.05, min_dt_s: float = 0.2) -> None:
        self.max_points = max_points
        self.min_step_m = min_step_m
        self.min_dt_ns = int(min_dt_s * 1e9)
        self.points: list[tuple[float, float, float]] = []
        self._last_ns = -1
        self.changed = False

    def add(self, stamp_ns: int, p: tuple[float, float, float]) -> None:
        if not all(math.isfinite(v) for v in p):
            return
        if self.points:
            q = self.points[-1]
            if stamp_ns - self._last_ns < self.min_dt_ns and math.dist(p, q) < self.min_step_m:
                return
        self.points.append(p)
        self._last_ns = stamp_ns
        self.changed = True
        if len(self.points) > self.max_points:
            self.points = self.points[::2]  # thin the whole history, keep the shape


class FoxgloveBridge:
    """Turns decoded bus messages into Foxglove channels on one WebSocket server."""

    def __init__(self, config: Any, host: str, port: int, *, name: str = "oasis") -> None:
        import foxglove
        from foxglove import channels as ch

        self.fg = foxglove
        self.config = config
        self.ctx = foxglove.Context()
        self.server = foxglove.start_server(
            name=f"{name} ({config.vehicle.id})", host=host, port=port, context=self.ctx
        )
        c = self.ctx
        self.overlay = ch.CompressedImageChannel("/viz/camera_overlay", context=c)
        self.masks = ch.ImageAnnotationsChannel("/viz/masks", context=c)
        self.fan = ch.CompressedImageChannel("/viz/sonar_fan", context=c)
        self.trajectory = ch.SceneUpdateChannel("/viz/trajectory", context=c)
        self.landmarks = ch.SceneUpdateChannel("/viz/landmarks", context=c)
        self.pose_corrected = ch.PoseInFrameChannel("/viz/pose_corrected", context=c)
        self.pose_odometry = ch.PoseInFrameChannel("/viz/pose_odometry", context=c)
        self.tf = ch.FrameTransformsChannel("/tf", context=c)
        self.warnings = ch.LogChannel("/viz/warnings", context=c)
        self.location = ch.LocationFixChannel("/location", context=c)
        self.diagnostics = foxglove.Channel(
            "/diagnostics",
            message_encoding="cdr",
            context=c,
            schema=foxglove.Schema(
                name=DIAGNOSTICS_TYPE, encoding="ros2msg", data=msgs.msgdef(DIAGNOSTICS_TYPE).encode()
            ),
        )
        self._health: dict[str, tuple[Any, float]] = {}  # unit -> (Health, monotonic receive time)
        self._raw: dict[str, Any] = {}
        self._lock = threading.Lock()
        self.trails = {
            "odometry": Trail(config.monitor.trajectory_points),
            "corrected": Trail(config.monitor.trajectory_points),
        }
        self._frames: OrderedDict[int, bytes] = OrderedDict()  # camera stamp -> JPEG bytes
        self._last_body_tf = 0.0
        self._static = self._static_transforms()
        self.logged = 0
        self.failed = 0
        self.last_error = ""

    @property
    def port(self) -> int:
        return int(self.server.port)

    @property
    def url(self) -> str:
        return f"ws://{self.config.monitor.foxglove_host}:{self.port}"

    # --- time and geometry helpers -------------------------------------------------------------
    def _ts(self, stamp_ns: int) -> Any:
        from foxglove.messages import Timestamp

        sec, nsec = divmod(int(stamp_ns), 1_000_000_000)
        return Timestamp(sec=sec, nsec=nsec)

    def _pose(self, position: Any, q_wxyz: Any) -> Any:
        from foxglove.messages import Pose, Quaternion, Vector3

        w, x, y, z = (float(v) for v in q_wxyz)
        px, py, pz = (float(v) for v in position)
        return Pose(position=Vector3(x=px, y=py, z=pz), orientation=Quaternion(x=x, y=y, z=z, w=w))

    def _transform(self, stamp_ns: int, parent: str, child: str, t: Any, q_wxyz: Any) -> Any:
        from foxglove.messages import FrameTransform, Quaternion, Vector3

        w, x, y, z = (float(v) for v in q_wxyz)
        return FrameTransform(
            timestamp=self._ts(stamp_ns),
            parent_frame_id=parent,
            child_frame_id=child,
            translation=Vector3(x=float(t[0]), y=float(t[1]), z=float(t[2])),
            rotation=Quaternion(x=x, y=y, z=z, w=w),
        )

    def _static_transforms(self) -> list[tuple[str, str, np.ndarray, np.ndarray]]:
        fr = self.config.frames
        out = [("map", "world", np.zeros(3), np.array(MAP_R_WORLD_WXYZ))]
        for child, tf in (("camera", fr.body_T_camera), ("sonar", fr.body_T_sonar), ("dvl", fr.body_T_dvl)):
            rt = RigidTransform.from_config(tf)
            out.append(("body", child, rt.t, quat_from_rot(rt.R)))
        return out

    # --- raw pass-through ----------------------------------------------------------------------
    def raw(self, stream_name: str, msgtype: str, payload: bytes, log_time_ns: int) -> None:
        """Forward a bus payload on ``/<stream>`` (CDR, ros2msg schema)."""
        chan = self._raw.get(stream_name)
        if chan is None:
            with self._lock:
                chan = self._raw.get(stream_name)
                if chan is None:
                    schema = self.fg.Schema(name=msgtype, encoding="ros2msg", data=msgs.msgdef(msgtype).encode())
                    chan = self._raw[stream_name] = self.fg.Channel(
                        "/" + stream_name, schema=schema, message_encoding="cdr", context=self.ctx
                    )
        chan.log(payload, log_time=int(log_time_ns))

    # --- derived views -------------------------------------------------------------------------
    def handle(self, stream_name: str, msg: Any, stamp_ns: int) -> None:
        """A decoded bus message; never raises (counted instead)."""
        try:
            if stream_name == "camera/image":
                self._camera(msg, stamp_ns)
            elif stream_name == "perception/objects":
                self._objects(msg, stamp_ns)
            elif stream_name == "sonar/ping":
                self._sonar(msg, stamp_ns)
            elif stream_name in ("nav/odometry", "nav/corrected"):
                self._odometry(stream_name, msg, stamp_ns)
            elif stream_name == "map/landmarks":
                self._landmarks(msg, stamp_ns)
            elif stream_name.startswith("health/"):
                with self._lock:
                    self._health[str(msg.component)] = (msg, time.monotonic())
            else:
                return
            self.logged += 1
        except Exception as exc:  # a malformed message must not stop the view
            self.failed += 1
            if str(exc) != self.last_error:
                log.warning("foxglove view of %s failed: %s", stream_name, exc)
            self.last_error = str(exc)

    def _camera(self, msg: Any, stamp_ns: int) -> None:
        self._frames[stamp_ns] = bytes(np.asarray(msg.data, dtype=np.uint8).tobytes())
        while len(self._frames) > 30:
            self._frames.popitem(last=False)

    def _frame_for(self, stamp_ns: int, max_skew_ns: int = 60_000_000) -> bytes | None:
        if stamp_ns in self._frames:
            return self._frames[stamp_ns]
        best = min(self._frames, key=lambda s: abs(s - stamp_ns), default=None)
        if best is not None and abs(best - stamp_ns) <= max_skew_ns:
            return self._frames[best]
        return None

    def _objects(self, msg: Any, stamp_ns: int) -> None:
        import cv2
        from foxglove.messages import (
            Color,
            ImageAnnotations,
            Point2,
            PointsAnnotation,
            PointsAnnotationType,
            TextAnnotation,
        )

        w, h = int(msg.image_width), int(msg.image_height)
        ts = self._ts(stamp_ns)
        points, texts = [], []
        for obj in msg.objects:
            b, g, r = PALETTE_BGR[int(obj.index) % len(PALETTE_BGR)]
            color = Color(r=r / 255, g=g / 255, b=b / 255, a=1.0)
            for poly in mask_outlines(obj, w, h):
                points.append(
                    PointsAnnotation(
                        timestamp=ts,
                        type=PointsAnnotationType.LineLoop,
                        points=[Point2(x=float(x), y=float(y)) for x, y in poly],
                        outline_color=color,
                        thickness=2.0,
                    )
                )
            texts.append(
                TextAnnotation(
                    timestamp=ts,
                    position=Point2(x=float(obj.bbox_x), y=float(max(0, obj.bbox_y - 4))),
                    text=label(obj),
                    font_size=14.0,
                    text_color=color,
                    background_color=Color(r=0, g=0, b=0, a=0.5),
                )
            )
        self.masks.log(ImageAnnotations(points=points, texts=texts), log_time=stamp_ns)
        jpeg = self._frame_for(stamp_ns)
        if jpeg is None:
            return
        img = cv2.imdecode(np.frombuffer(jpeg, dtype=np.uint8), cv2.IMREAD_COLOR)
        if img is None:
            raise ValueError("camera frame does not decode as an image")
        drawn, _bad = draw_overlay(img, list(msg.objects))
        from foxglove.messages import CompressedImage

        self.overlay.log(
            CompressedImage(timestamp=ts, frame_id="camera", data=encode_jpeg(drawn), format="jpeg"), log_time=stamp_ns
        )

    def _sonar(self, msg: Any, stamp_ns: int) -> None:
        from foxglove.messages import CompressedImage

        self.fan.log(
            CompressedImage(
                timestamp=self._ts(stamp_ns), frame_id="sonar", data=encode_jpeg(fan_image(msg)), format="jpeg"
            ),
            log_time=stamp_ns,
        )

    def _odometry(self, stream_name: str, msg: Any, stamp_ns: int) -> None:
        from foxglove.messages import FrameTransforms, PoseInFrame

        p, q = msg.pose.pose.position, msg.pose.pose.orientation
        pos, quat = (float(p.x), float(p.y), float(p.z)), (float(q.w), float(q.x), float(q.y), float(q.z))
        if not all(math.isfinite(v) for v in pos + quat):
            raise ValueError(f"{stream_name}: non-finite pose")
        kind = "corrected" if stream_name == "nav/corrected" else "odometry"
        self.trails[kind].add(stamp_ns, pos)
        chan = self.pose_corrected if kind == "corrected" else self.pose_odometry
        chan.log(
            PoseInFrame(timestamp=self._ts(stamp_ns), frame_id="world", pose=self._pose(pos, quat)), log_time=stamp_ns
        )
        now = time.monotonic()
        child = "body" if kind == "corrected" else "body_odometry"
        tfs = [self._transform(stamp_ns, "world", child, pos, quat)]
        if kind == "odometry" and now - self._last_body_tf > 1.0:
            tfs.append(self._transform(stamp_ns, "world", "body", pos, quat))  # until a corrected pose comes
        if kind == "corrected":
            self._last_body_tf = now
        self.tf.log(FrameTransforms(transforms=tfs), log_time=stamp_ns)
        if kind == "corrected":
            self._location(msg, pos, stamp_ns)

    def _location(self, msg: Any, pos: tuple[float, float, float], stamp_ns: int) -> None:
        """The corrected position as a LocationFix (needs the origin of output.origin_*)."""
        from foxglove.messages import LocationFix, LocationFixPositionCovarianceType

        out = self.config.output
        if out.origin_lat_deg == 0.0 and out.origin_lon_deg == 0.0:
            return  # no origin configured: a position off West Africa would mislead
        lat, lon, alt = ned_to_geodetic(out.origin_lat_deg, out.origin_lon_deg, out.origin_alt_m, pos)
        cov = np.asarray(msg.pose.covariance, dtype=float).reshape(6, 6)[:3, :3]
        enu = cov[[1, 0, 2]][:, [1, 0, 2]]  # LocationFix's covariance is east, north, up (m^2)
        known = bool(np.all(np.isfinite(enu)))
        self.location.log(
            LocationFix(
                timestamp=self._ts(stamp_ns),
                frame_id="world",
                latitude=lat,
                longitude=lon,
                altitude=alt,
                position_covariance=[float(v) for v in enu.reshape(-1)] if known else [0.0] * 9,
                position_covariance_type=(
                    LocationFixPositionCovarianceType.Known if known else LocationFixPositionCovarianceType.Unknown
                ),
            ),
            log_time=stamp_ns,
        )

    def diagnostics_message(self, stamp_ns: int, now: float | None = None) -> Any:
        """The DiagnosticArray of every unit's latest health (STALE when it went silent)."""
        now = time.monotonic() if now is None else now
        ts = msgs.typestore().types
        status_cls, kv = ts["diagnostic_msgs/msg/DiagnosticStatus"], ts["diagnostic_msgs/msg/KeyValue"]
        with self._lock:
            health = sorted(self._health.items())
        statuses = []
        for name, (h, rx) in health:
            stale = now - rx > health_stale_after(h, self.config.monitor.stale_after_s)
            values = [
                kv(key="processed", value=str(int(h.processed))),
                kv(key="dropped", value=str(int(h.dropped))),
                kv(key="failed", value=str(int(h.failed))),
                kv(key="latency_ms", value=f"{float(h.latency_ms):.1f}"),
                kv(key="age_s", value=f"{now - rx:.1f}"),
            ]
            values += [kv(key=f"rate {i} Hz", value=f"{float(r):.2f}") for i, r in zip(h.input_names, h.input_rates_hz)]
            if h.last_error:
                values.append(kv(key="last_error", value=str(h.last_error)))
            statuses.append(
                status_cls(
                    level=STALE_LEVEL if stale else DIAGNOSTIC_LEVEL.get(int(h.state), 1),
                    name=f"oasis/{name}",
                    message=("no health for %.0f s" % (now - rx)) if stale else str(h.status),
                    hardware_id=self.config.vehicle.id,
                    values=values,
                )
            )
        return ts[DIAGNOSTICS_TYPE](header=msgs.header(stamp_ns), status=statuses)

    def _landmarks(self, msg: Any, stamp_ns: int) -> None:
        from foxglove.messages import (
            Color,
            SceneEntity,
            SceneEntityDeletion,
            SceneEntityDeletionType,
            SceneUpdate,
            SpherePrimitive,
            TextPrimitive,
            Vector3,
        )

        ts = self._ts(stamp_ns)
        entities = []
        for lm in msg.landmarks:
            pos = (float(lm.position.x), float(lm.position.y), float(lm.position.z))
            if not all(math.isfinite(v) for v in pos):
                continue
            r, g, b = group_color(int(lm.semantic_group))
            axes, q = covariance_ellipsoid(np.asarray(lm.covariance))
            alpha = 0.25 if lm.tentative else 0.45
            spheres = [
                SpherePrimitive(
                    pose=self._pose(pos, q),
                    size=Vector3(x=axes[0], y=axes[1], z=axes[2]),
                    color=Color(r=r, g=g, b=b, a=alpha),
                ),
                SpherePrimitive(
                    pose=self._pose(pos, (1, 0, 0, 0)),
                    size=Vector3(x=0.15, y=0.15, z=0.15),
                    color=Color(r=r, g=g, b=b, a=1.0),
                ),
            ]
            text = f"L{int(lm.id)} g{int(lm.semantic_group)} n={int(lm.observation_count)}" + (
                " ?" if lm.tentative else ""
            )
            label_pos = (pos[0], pos[1], pos[2] - max(axes) / 2 - 0.3)  # above it (NED: up is -z)
            texts = [
                TextPrimitive(
                    pose=self._pose(label_pos, (1, 0, 0, 0)),
                    billboard=True,
                    font_size=14.0,
                    scale_invariant=True,
                    color=Color(r=1, g=1, b=1, a=1),
                    text=text,
                )
            ]
            entities.append(
                SceneEntity(timestamp=ts, frame_id="world", id=f"landmark/{int(lm.id)}", spheres=spheres, texts=texts)
            )
        update = SceneUpdate(
            deletions=[SceneEntityDeletion(timestamp=ts, type=SceneEntityDeletionType.All)], entities=entities
        )
        self.landmarks.log(update, log_time=stamp_ns)

    # --- periodic ------------------------------------------------------------------------------
    def tick(self, stamp_ns: int) -> None:
        """Static transforms and the trajectories (called ~1-2 Hz)."""
        from foxglove.messages import (
            Color,
            FrameTransforms,
            LinePrimitive,
            LinePrimitiveLineType,
            Point3,
            SceneEntity,
            SceneUpdate,
        )

        try:
            self.tf.log(
                FrameTransforms(transforms=[self._transform(stamp_ns, p, c, t, q) for p, c, t, q in self._static]),
                log_time=stamp_ns,
            )
            entities = []
            for kind, color in (("odometry", (0.2, 0.5, 1.0)), ("corrected", (0.2, 1.0, 0.3))):
                trail = self.trails[kind]
                if len(trail.points) < 2:
                    continue
                trail.changed = False
                line = LinePrimitive(
                    type=LinePrimitiveLineType.LineStrip,
                    thickness=2.0,
                    scale_invariant=True,
                    points=[Point3(x=x, y=y, z=z) for x, y, z in trail.points],
                    color=Color(r=color[0], g=color[1], b=color[2], a=1.0),
                )
                entities.append(
                    SceneEntity(timestamp=self._ts(stamp_ns), frame_id="world", id=f"trajectory/{kind}", lines=[line])
                )
            if entities:
                self.trajectory.log(SceneUpdate(entities=entities), log_time=stamp_ns)
            if self._health:
                self.diagnostics.log(
                    msgs.encode(self.diagnostics_message(stamp_ns), DIAGNOSTICS_TYPE), log_time=stamp_ns
                )
        except Exception as exc:
            self.failed += 1
            self.last_error = str(exc)
            log.warning("foxglove tick failed: %s", exc)

    def warn(self, level: str, text: str, stamp_ns: int) -> None:
        from foxglove.messages import Log, LogLevel

        lv = {"error": LogLevel.Error, "warn": LogLevel.Warning}.get(level, LogLevel.Info)
        self.warnings.log(
            Log(timestamp=self._ts(stamp_ns), level=lv, message=text, name="oasis.monitor"), log_time=stamp_ns
        )

    def close(self) -> None:
        try:
            self.server.stop()
        except Exception as exc:
            log.warning("stopping the Foxglove server: %s", exc)
