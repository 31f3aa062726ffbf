"""The vehicle's web page: health, MAVLink output, live map and trajectory, camera with objects.

:class:`WebComponent` is the unit ``web`` of ``oasis run`` (enabled by ``[web] enabled``). As a
component it is fed decoded bus messages by its :class:`~onboard.runtime.BusNode`, keeps the
vehicle picture in the monitor's :class:`~onboard.monitor.state.MonitorState` (the same model
``oasis monitor`` draws) plus the trajectories, landmark positions and the latest camera frame,
and serves them over HTTP from a thread of its own:

- ``GET /``: the page (``<title>`` for BlueOS' helper); every URL in it is relative, so it also
  works behind BlueOS' ``/extensionv2/<name>/`` proxy;
- ``GET /register_service``: the BlueOS service description (name, description, icon, company,
  version, webpage, api);
- ``GET /api/state``: the whole picture as JSON; ``GET /events``: the same as server-sent events
  at ``[web] update_hz`` (trajectory points are sent once per page, then only the new ones);
- ``GET /camera.jpg``: the latest camera frame as received (JPEG).

The page is read-only: there is no request that changes anything on the vehicle, and every
method but GET/HEAD is refused (405).

Frames and units: positions are world NED metres; the map draws north up, east right.
"""

from __future__ import annotations

import json
import logging
import math
import threading
import time
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from importlib import metadata
from typing import Any
from urllib.parse import quote, urlsplit

from onboard.config import OasisConfig
from onboard.monitor.state import (
    STATE_NAMES,
    MonitorState,
    PoseView,
    health_stale_after,
)
from onboard.monitor.web_page import PAGE
from onboard.runtime import HEALTH_DEGRADED, HEALTH_OK

log = logging.getLogger("oasis.web")

SERVICE_NAME = "OASIS"
SERVICE_DESCRIPTION = "Opti-acoustic semantic SLAM: health, position output to ArduSub, live map and camera"
SERVICE_ICON = "mdi-map-search"
SERVICE_COMPANY = "The OASIS developers"
# fields BlueOS' helper requires in /register_service [bluerobotics/BlueOS: core/services/helper/main.py]
REQUIRED_SERVICE_FIELDS = ("name", "description", "icon", "company", "version", "webpage", "api")
INPUTS = (
    "nav/odometry",
    "nav/corrected",
    "map/landmarks",
    "autopilot/output",
    "perception/objects",
    "perception/measurements",
    "dvl/velocity",
    "camera/image",
    "nav/correction_status",
    "health/*",
)
CORRECTION_WHY = {
    "odometry": "the odometry alone (the map has no correction yet)",
    "correcting": "the odometry with the map's correction applied",
    "holding": "the odometry with the last trusted correction, held (the map is not trusted now)",
}


def package_version() -> str:
    """The installed OASIS version (``0.0.0`` when running from a tree that is not installed)."""
    try:
        return metadata.version("oasis-slam")
    except metadata.PackageNotFoundError:
        return "0.0.0"


def register_service(version: str | None = None) -> dict[str, Any]:
    """BlueOS' ``/register_service`` document [bluerobotics/BlueOS: core/services/helper]."""
    return {
        "name": SERVICE_NAME,
        "description": SERVICE_DESCRIPTION,
        "icon": SERVICE_ICON,
        "company": SERVICE_COMPANY,
        "version": version or package_version(),
        "webpage": "",
        "api": "/api/state",
        "works_in_relative_paths": True,
    }


def output_explanation(status: dict[str, Any] | None, correction: dict[str, Any] | None = None) -> str:
    """One sentence on what ArduSub receives and why, from ``autopilot/output`` (and ``nav/correction_status``)."""
    if status is None:
        return "no status from the MAVLink output yet (is autopilot_output running?)"
    state, kind = status["state"], status["message_type"] or "position"
    reason = status["last_reason"]
    if state == "sending":
        rate = status.get("rate_hz")
        at = f" at {rate:.1f} Hz" if rate is not None and math.isfinite(rate) else ""
        what = "the landmark-corrected position (nav/corrected)"
        if correction is not None and correction["state"] in CORRECTION_WHY:
            what = CORRECTION_WHY[correction["state"]]
            if correction["state"] != "odometry":
                what += (
                    f": {correction['applied_m']:.2f} m, {correction['applied_yaw_deg']:.1f} deg, "
                    f"{correction['resets']} declared reset(s)"
                )
        return f"ArduSub receives {kind}{at}, {what}; reset counter {status['reset_counter']}"
    if state == "holding":
        return f"ArduSub receives nothing: the position is held back ({reason or 'estimate stale or uncertain'})"
    if state == "disconnected":
        return f"ArduSub receives nothing: no MAVLink link to the autopilot ({reason or 'no heartbeat'})"
    return f"output state {state}" + (f": {reason}" if reason else "")


def _finite(x: float) -> float | None:
    return float(x) if math.isfinite(x) else None


def _pose_json(entry: tuple[PoseView, float] | None, now: float) -> dict[str, Any] | None:
    if entry is None:
        return None
    pose, rx = entry
    return {
        "ned": [_finite(v) for v in pose.ned],
        "rpy_deg": [_finite(v) for v in pose.rpy_deg],
        "sigma_ned": [_finite(v) for v in pose.sigma_ned],
        "speed_mps": _finite(pose.speed_mps),
        "age_s": round(now - rx, 2),
    }


class Trajectory:
    """Poses (north, east, down) in arrival order with a running sequence number; thinned when full.

    Thinning drops every other point of the older half, so the whole dive stays on the map with
    decreasing density back in time. Points keep their sequence numbers, so a page that has seen
    up to ``seq`` asks only for newer ones.
    """

    def __init__(self, max_points: int) -> None:
        self.max_points = max_points
        self.points: list[tuple[int, float, float, float]] = []
        self.seq = 0
        self.epoch = 0  # bumps when old points were thinned: pages then reload everything

    def add(self, ned: tuple[float, float, float]) -> None:
        if not all(math.isfinite(v) for v in ned):
            return
        self.seq += 1
        self.points.append((self.seq, ned[0], ned[1], ned[2]))
        if len(self.points) > self.max_points:
            half = len(self.points) // 2
            self.points = self.points[:half:2] + self.points[half:]
            self.epoch += 1

    def since(self, seq: int) -> list[list[float]]:
        return [[round(n, 3), round(e, 3), round(d, 3)] for s, n, e, d in self.points if s > seq]


class WebView:
    """The picture the page shows, fed decoded messages (thread-safe)."""

    def __init__(self, config: OasisConfig) -> None:
        self.config = config
        self.state = MonitorState(config.monitor.stale_after_s)
        self._lock = threading.Lock()
        self.odometry = Trajectory(config.web.trajectory_points)
        self.corrected = Trajectory(config.web.trajectory_points)
        self.landmarks: list[dict[str, Any]] = []
        self.camera_jpeg: bytes | None = None
        self.camera_seq = 0
        self.camera_stamp_ns = 0
        self.objects: dict[str, Any] | None = None
        self.dvl_altitude_m: float | None = None
        self.correction: dict[str, Any] | None = None

    def update(self, stream: str, msg: Any, now: float | None = None) -> None:
        now = time.monotonic() if now is None else now
        self.state.update(stream, msg, now)
        with self._lock:
            if stream == "nav/odometry":
                p = msg.pose.pose.position
                self.odometry.add((float(p.x), float(p.y), float(p.z)))
            elif stream == "nav/corrected":
                p = msg.pose.pose.position
                self.corrected.add((float(p.x), float(p.y), float(p.z)))
            elif stream == "map/landmarks":
                self.landmarks = [
                    {
                        "id": int(lm.id),
                        "ned": [
                            round(float(lm.position.x), 3),
                            round(float(lm.position.y), 3),
                            round(float(lm.position.z), 3),
                        ],
                        "group": int(lm.semantic_group),
                        "tentative": bool(lm.tentative),
                        "observations": int(lm.observation_count),
                    }
                    for lm in msg.landmarks
                    if math.isfinite(lm.position.x) and math.isfinite(lm.position.y)
                ]
            elif stream == "camera/image" and self.config.web.camera:
                self.camera_jpeg = bytes(msg.data)
                self.camera_seq += 1
                self.camera_stamp_ns = int(msg.header.stamp.sec) * 1_000_000_000 + int(msg.header.stamp.nanosec)
            elif stream == "perception/objects":
                self.objects = {
                    "stamp_ns": int(msg.header.stamp.sec) * 1_000_000_000 + int(msg.header.stamp.nanosec),
                    "width": int(msg.image_width),
                    "height": int(msg.image_height),
                    "boxes": [
                        {
                            "x": int(o.bbox_x),
                            "y": int(o.bbox_y),
                            "w": int(o.bbox_width),
                            "h": int(o.bbox_height),
                            "score": round(float(o.score), 3),
                            "label": o.class_name or f"object {int(o.index)}",
                        }
                        for o in msg.objects
                    ],
                }
            elif stream == "nav/correction_status":
                t = msg.applied_translation
                self.correction = {
                    "state": str(msg.state),
                    "resets": int(msg.reset_count),
                    "applied_m": _finite(math.hypot(float(t.x), float(t.y))) or 0.0,
                    "applied_yaw_deg": _finite(math.degrees(float(msg.applied_yaw))) or 0.0,
                    "gap_m": _finite(float(msg.gap_m)),
                }
            elif stream == "dvl/velocity":
                alt = float(msg.altitude_m)
                self.dvl_altitude_m = alt if math.isfinite(alt) and alt > 0 else None

    def camera(self) -> tuple[bytes | None, int]:
        with self._lock:
            return self.camera_jpeg, self.camera_seq

    def snapshot(self, cursors: dict[str, tuple[int, int]] | None = None, now: float | None = None) -> dict[str, Any]:
        """The page's JSON. ``cursors``: {trajectory: (epoch, seq)} a page already has; updated in place."""
        now = time.monotonic() if now is None else now
        cursors = {} if cursors is None else cursors
        snap = self.state.snapshot()
        health = []
        for name, (msg, rx) in sorted(snap["health"].items()):
            stale = now - rx > health_stale_after(msg, self.state.stale_after_s)
            health.append(
                {
                    "name": name,
                    "state": "STALE" if stale else STATE_NAMES.get(int(msg.state), str(msg.state)),
                    "status": str(msg.status),
                    "last_error": str(msg.last_error),
                    "processed": int(msg.processed),
                    "dropped": int(msg.dropped),
                    "failed": int(msg.failed),
                    "age_s": round(now - rx, 1),
                }
            )
        output = None
        if snap["output"] is not None:
            msg, rx = snap["output"]
            output = {
                "state": str(msg.state),
                "message_type": str(msg.message_type),
                "sent": int(msg.sent_count),
                "suppressed": int(msg.suppressed_count),
                "reset_counter": int(msg.reset_counter),
                "last_sent_age_s": _finite(float(msg.last_sent_age_s)),
                "autopilot_version": str(msg.autopilot_version),
                "last_reason": str(msg.last_reason),
                "rate_hz": snap["output_rate_hz"],
                "age_s": round(now - rx, 1),
            }
        map_view = snap["map"][0] if snap["map"] is not None else None
        assoc = snap["association"]
        with self._lock:
            trajectories = {}
            for key, traj in (("odometry", self.odometry), ("corrected", self.corrected)):
                epoch, seq = cursors.get(key, (-1, 0))
                reset = epoch != traj.epoch
                trajectories[key] = {"reset": reset, "points": traj.since(0 if reset else seq)}
                cursors[key] = (traj.epoch, traj.seq)
            landmarks = list(self.landmarks)
            camera = {"seq": self.camera_seq, "stamp_ns": self.camera_stamp_ns} if self.camera_jpeg else None
            objects = self.objects
            altitude = self.dvl_altitude_m
            correction = self.correction
        worst = max((h for h in health), key=lambda h: _RANK.get(h["state"], 0), default=None)
        return {
            "vehicle": self.config.vehicle.id,
            "wall_time_s": time.time(),
            "overall": worst["state"] if worst else "NO DATA",
            "health": health,
            "output": output,
            "output_explanation": output_explanation(output, correction),
            "correction": correction,
            "odometry": _pose_json(snap["odometry"], now),
            "corrected": _pose_json(snap["corrected"], now),
            "map": None
            if map_view is None
            else {
                "keyframes": map_view.keyframes,
                "confirmed": map_view.confirmed,
                "tentative": map_view.tentative,
                "groups": map_view.groups,
            },
            "landmarks": landmarks,
            "trajectories": trajectories,
            "camera": camera,
            "objects": objects,
            "dvl_altitude_m": altitude,
            "association": {"frames": assoc.frames, "objects": assoc.objects, "ranged_fraction": assoc.ranged_fraction},
            "events": [{"wall_s": e.wall_s, "level": e.level, "text": e.text} for e in snap["events"][-12:]],
        }


_RANK = {"OK": 0, "STARTING": 1, "STOPPED": 2, "DEGRADED": 3, "STALE": 4, "ERROR": 5}


def foxglove_link(config: OasisConfig, host_header: str | None) -> str:
    """'Open in Foxglove': the configured URL, or the Foxglove app on ws://<host the page came from>:<port>."""
    if config.web.foxglove_url:
        return config.web.foxglove_url
    host = urlsplit(f"//{host_header}").hostname if host_header else None
    host = host or "127.0.0.1"
    if ":" in host:
        host = f"[{host}]"
    ws = f"ws://{host}:{config.monitor.foxglove_port}"
    return "https://app.foxglove.dev/?ds=foxglove-websocket&ds.url=" + quote(ws, safe="")


class _Handler(BaseHTTPRequestHandler):
    server: WebServer
    protocol_version = "HTTP/1.1"

    def log_message(self, fmt: str, *args: Any) -> None:  # requests at debug level, not stderr
        log.debug("%s " + fmt, self.address_string(), *args)

    def _send(self, code: int, body: bytes, ctype: str, extra: dict[str, str] | None = None) -> None:
        self.send_response(code)
        self.send_header("Content-Type", ctype)
        self.send_header("Content-Length", str(len(body)))
        self.send_header("Cache-Control", "no-store")
        for k, v in (extra or {}).items():
            self.send_header(k, v)
        self.end_headers()
        if self.command != "HEAD":
            self.wfile.write(body)

    def _json(self, obj: Any, code: int = 200) -> None:
        self._send(code, json.dumps(obj, allow_nan=False, default=str).encode(), "application/json")

    def do_HEAD(self) -> None:
        self.do_GET()

    def do_GET(self) -> None:
        srv = self.server
        srv.requests += 1
        path = urlsplit(self.path).path
        try:
            if path in ("/", "/index.html"):
                page = PAGE.replace("{{VEHICLE}}", srv.config.vehicle.id).replace(
                    "{{FOXGLOVE}}", foxglove_link(srv.config, self.headers.get("Host"))
                )
                self._send(200, page.encode(), "text/html; charset=utf-8")
            elif path == "/register_service":
                self._json(register_service())
            elif path == "/api/state":
                self._json(srv.view.snapshot())
            elif path == "/camera.jpg":
                jpeg, seq = srv.view.camera()
                if jpeg is None:
                    self._send(404, b"no camera frame yet\n", "text/plain")
                else:
                    self._send(200, jpeg, "image/jpeg", {"X-Frame-Seq": str(seq)})
            elif path == "/events":
                self._events()
            else:
                self._send(404, b"not found\n", "text/plain")
        except (BrokenPipeError, ConnectionResetError):
            pass

    def _refuse(self) -> None:
        self.server.refused += 1
        self._send(405, b"the OASIS page is read-only\n", "text/plain", {"Allow": "GET, HEAD"})

    do_POST = do_PUT = do_DELETE = do_PATCH = _refuse

    def _events(self) -> None:
        srv = self.server
        if not srv.enter_stream():
            self._send(503, b"too many pages open\n", "text/plain", {"Retry-After": "5"})
            return
        try:
            self.send_response(200)
            self.send_header("Content-Type", "text/event-stream")
            self.send_header("Cache-Control", "no-store")
            self.send_header("X-Accel-Buffering", "no")  # nginx (BlueOS proxy): do not buffer
            self.end_headers()
            cursors: dict[str, tuple[int, int]] = {}
            period = 1.0 / srv.config.web.update_hz
            while not srv.stopping.is_set():
                data = json.dumps(srv.view.snapshot(cursors), allow_nan=False, default=str)
                self.wfile.write(f"data: {data}\n\n".encode())
                self.wfile.flush()
                srv.stopping.wait(period)
        except (BrokenPipeError, ConnectionResetError, OSError):
            pass
        finally:
            srv.leave_stream()
            self.close_connection = True


class WebServer(ThreadingHTTPServer):
    """The HTTP server of the page; :meth:`start` serves from a daemon thread."""

    daemon_threads = True
    allow_reuse_address = True

    def __init__(self, config: OasisConfig, view: WebView) -> None:
        self.config = config
        self.view = view
        self.stopping = threading.Event()
        self.requests = 0
        self.refused = 0
        self.streams = 0
        self._streams_lock = threading.Lock()
        super().__init__((config.web.host, config.web.port), _Handler)
        self._thread = threading.Thread(
            target=self.serve_forever, kwargs={"poll_interval": 0.2}, name="oasis-web", daemon=True
        )

    @property
    def port(self) -> int:
        return int(self.server_address[1])

    def enter_stream(self) -> bool:
        with self._streams_lock:
            if self.streams >= self.config.web.max_clients:
                return False
            self.streams += 1
            return True

    def leave_stream(self) -> None:
        with self._streams_lock:
            self.streams -= 1

    def start(self) -> WebServer:
        self._thread.start()
        log.info("web page on http://%s:%d/", self.config.web.host, self.port)
        return self

    def stop(self) -> None:
        self.stopping.set()
        self.shutdown()
        self.server_close()
        self._thread.join(2.0)


class WebComponent:
    """The unit ``web``: a component fed by its BusNode, serving the page while it lives."""

    name = "web"
    inputs = INPUTS

    def __init__(self, config: OasisConfig) -> None:
        self.config = config
        self.view = WebView(config)
        self.server = WebServer(config, self.view).start()

    def handle(self, stream: str, msg: Any) -> list:
        self.view.update(stream, msg)
        return []

    def health_status(self) -> tuple[int, str]:
        srv = self.server
        state = HEALTH_OK if srv._thread.is_alive() else HEALTH_DEGRADED
        return state, (
            f"serving http://{self.config.web.host}:{srv.port}/, {srv.streams} page(s) open, {srv.requests} requests"
        )

    def close(self) -> None:
        self.server.stop()


def web_component(config: OasisConfig) -> WebComponent:
    """Registry factory of the unit ``web``."""
    return WebComponent(config)
