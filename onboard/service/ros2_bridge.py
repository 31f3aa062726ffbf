"""The unit ``ros2``: every bus stream republished the rmw_zenoh way, so ROS 2 sees OASIS directly.

Started by ``oasis run`` when ``[ros2] enabled`` (or ``oasis driver ros2``). On the process's own
Zenoh session it subscribes to every registered stream (``oasis/<vehicle>/**`` minus
``ros2.exclude``) and publishes each sample on the key an ``rmw_zenoh_cpp`` subscriber of the
same topic listens to, with the 33-byte attachment, after declaring the liveliness tokens that
make ``ros2 topic list`` / ``ros2 node list`` show them (formats: onboard/bus/ros2.py). The
payload is the same CDR; only frame ids are renamed to REP-105-style names:

- ``world`` -> ``ros2.map_frame`` (``map_ned``), except on ``nav/odometry``, whose world frame is
  the odometry's: ``ros2.odom_frame`` (``odom_ned``);
- ``body`` -> ``ros2.body_frame`` (``base_link_frd``); other frames keep their names.

``/tf`` (tf2_msgs/TFMessage) carries ``odom_ned -> base_link_frd`` from ``nav/odometry`` and the
map's correction ``map_ned -> odom_ned`` = T(map, body) from ``nav/corrected`` composed with the
inverse of T(odom, body) from the ``nav/odometry`` sample of the same stamp (the corrected pose is
the odometry with the applied correction composed on it), at most ``ros2.tf_rate_hz``.

The map (``map/landmarks``) is offered ``transient_local`` with depth 1: rmw_zenoh's
transient-local subscribers ask for history with a query on the topic's key, which a queryable
here answers with the newest map, so ``ros2 topic echo`` started late still gets it.
"""

from __future__ import annotations

import argparse
import fnmatch
import logging
import struct
import threading
import time
from collections import OrderedDict
from dataclasses import replace
from typing import Any

import numpy as np
import zenoh

from onboard.bus import ros2
from onboard.bus import types as msgs
from onboard.bus.streams import KEY_ROOT, stream_of_key
from onboard.config import OasisConfig
from onboard.frames import quat_from_rot, rot_from_quat
from onboard.runtime import HEALTH_DEGRADED, HEALTH_OK, HealthPublisher

log = logging.getLogger("oasis.ros2")
HELP = "ROS 2 bridge: every bus stream on rmw_zenoh keys with liveliness tokens and attachments, + /tf"
COMPONENT = "driver_ros2"
NODE_ID = 0
TF_TOPIC, TF_TYPE = "tf", "tf2_msgs/msg/TFMessage"
RENAMED_CHILD = frozenset({"nav_msgs/msg/Odometry"})  # types with a child_frame_id to rename too


def add_arguments(p: argparse.ArgumentParser) -> None:
    return None


def qos_of(stream: str) -> ros2.Qos:
    """The QoS the bridge offers on ``stream`` (the map is latched for late joiners; /tf as a stream)."""
    return ros2.stream_qos(stream)


class FrameNames:
    """OASIS frame ids -> REP-105-style ids (see the module docstring)."""

    def __init__(self, config: OasisConfig) -> None:
        c = config.ros2
        self.map, self.odom, self.body = c.map_frame, c.odom_frame, c.body_frame

    def world_of(self, stream: str) -> str:
        return self.odom if stream == "nav/odometry" else self.map

    def rename(self, stream: str, frame: str) -> str:
        if frame == "world":
            return self.world_of(stream)
        if frame == "body":
            return self.body
        return frame

    def apply(self, stream: str, msg: Any) -> Any:
        """The message with its header (and Odometry child) frame ids renamed; the same object if none changes."""
        changes: dict[str, Any] = {}
        header = getattr(msg, "header", None)
        if header is not None and hasattr(header, "frame_id"):
            new = self.rename(stream, header.frame_id)
            if new != header.frame_id:
                changes["header"] = replace(header, frame_id=new)
        child = getattr(msg, "child_frame_id", None)
        if isinstance(child, str):
            new = self.rename(stream, child)
            if new != child:
                changes["child_frame_id"] = new
        return replace(msg, **changes) if changes else msg


_HEADER = struct.Struct("<iII")  # stamp sec, nanosec, frame_id length (with its NUL), after the 4-byte encapsulation


def header_of(payload: bytes) -> tuple[int, str] | None:
    """(stamp ns, frame_id) of a little-endian CDR payload that starts with a std_msgs/Header, read
    without decoding the rest (every OASIS stream type starts with one); None when it does not parse."""
    if len(payload) < 4 + _HEADER.size or payload[1] != 0x01:
        return None
    sec, nsec, n = _HEADER.unpack_from(payload, 4)
    start = 4 + _HEADER.size
    if n == 0 or start + n > len(payload) or payload[start + n - 1] != 0:
        return None
    return sec * 1_000_000_000 + nsec, payload[start : start + n - 1].decode("utf-8", "replace")


def _transform(stamp_ns: int, parent: str, child: str, rot: np.ndarray, trans: np.ndarray) -> Any:
    ts = msgs.typestore().types
    q = quat_from_rot(rot)  # (w, x, y, z)
    return ts["geometry_msgs/msg/TransformStamped"](
        header=msgs.header(stamp_ns, parent),
        child_frame_id=child,
        transform=ts["geometry_msgs/msg/Transform"](
            translation=ts["geometry_msgs/msg/Vector3"](x=float(trans[0]), y=float(trans[1]), z=float(trans[2])),
            rotation=msgs.Quaternion(x=float(q[1]), y=float(q[2]), z=float(q[3]), w=float(q[0])),
        ),
    )


def _pose(msg: Any) -> tuple[np.ndarray, np.ndarray]:
    p, q = msg.pose.pose.position, msg.pose.pose.orientation
    return rot_from_quat((q.w, q.x, q.y, q.z)), np.array([p.x, p.y, p.z], dtype=float)


class Ros2Bridge:
    """Republishes a bus session's streams on rmw_zenoh keys (see the module docstring)."""

    def __init__(self, config: OasisConfig, session: zenoh.Session, vehicle: str) -> None:
        self.config = config
        self.cfg = config.ros2
        self.session = session
        self.vehicle = vehicle
        self.namespace = self.cfg.namespace.strip("/") or vehicle
        self.frames = FrameNames(config)
        self.zid = str(session.zid())
        self._lock = threading.Lock()
        self._pubs: dict[str, tuple[Any, Any, bytes, list[int]]] = {}  # topic -> (publisher, token, gid, [seq])
        self._next_entity = NODE_ID + 1
        self._odometry: OrderedDict[int, Any] = OrderedDict()  # stamp -> nav/odometry (recent)
        self._last_tf = 0.0
        self._latest_map: tuple[str, bytes, bytes] | None = None  # key, payload, attachment
        self._queryable: Any = None
        self.forwarded = 0
        self.failed = 0
        self.last_error = ""
        self.node_token = session.liveliness().declare_token(
            ros2.node_token(self.cfg.domain_id, self.zid, NODE_ID, self.namespace, self.cfg.node_name)
        )
        self._sub = session.declare_subscriber(f"{KEY_ROOT}/{vehicle}/**", self._on_sample)

    # --- publication --------------------------------------------------------------------------
    def _publisher(self, topic: str, msgtype: str, qos: ros2.Qos) -> tuple[Any, Any, bytes, list[int]]:
        with self._lock:
            entry = self._pubs.get(topic)
            if entry is None:
                entity = self._next_entity
                self._next_entity += 1
                token_key = ros2.publisher_token(
                    self.cfg.domain_id,
                    self.zid,
                    NODE_ID,
                    entity,
                    self.namespace,
                    self.cfg.node_name,
                    topic,
                    msgtype,
                    qos,
                )
                key = ros2.topic_key(self.cfg.domain_id, topic, msgtype)
                pub = self.session.declare_publisher(key, encoding=zenoh.Encoding.APPLICATION_CDR)
                token = self.session.liveliness().declare_token(token_key)
                entry = self._pubs[topic] = (pub, token, ros2.gid_of(token_key), [0])
                if qos.durability == ros2.TRANSIENT_LOCAL and self._queryable is None:
                    self._queryable = self.session.declare_queryable(key, self._on_query)
                log.info("ROS 2 topic %s on %s", topic, key)
            return entry

    def publish(self, stream: str, msgtype: str, payload: bytes, stamp_ns: int) -> None:
        """Publish one CDR payload of OASIS stream ``stream`` on its ROS 2 topic."""
        topic = ros2.topic_name(self.namespace, stream)
        qos = qos_of(stream)
        pub, _token, gid, seq = self._publisher(topic, msgtype, qos)
        with self._lock:
            seq[0] += 1
            n = seq[0]
        att = ros2.attachment(n, stamp_ns, gid)
        pub.put(payload, attachment=att)
        if qos.durability == ros2.TRANSIENT_LOCAL:
            self._latest_map = (ros2.topic_key(self.cfg.domain_id, topic, msgtype), payload, att)
        self.forwarded += 1

    def _on_query(self, query: Any) -> None:
        latest = self._latest_map
        if latest is not None:
            key, payload, att = latest
            query.reply(key, payload, encoding=zenoh.Encoding.APPLICATION_CDR, attachment=att)

    # --- input --------------------------------------------------------------------------------
    def _on_sample(self, sample: zenoh.Sample) -> None:
        try:
            found = stream_of_key(str(sample.key_expr))
            if found is None:
                return
            spec, _vehicle, name = found
            if any(fnmatch.fnmatch(name, pat) for pat in self.cfg.exclude):
                return
            raw = sample.payload.to_bytes()
            head = header_of(raw)
            if head is not None and head[1] not in ("world", "body") and spec.msgtype not in RENAMED_CHILD:
                self.publish(name, spec.msgtype, raw, head[0])  # no frame to rename: the bytes as they came
                return
            msg = msgs.decode(raw, spec.msgtype)
            renamed = self.frames.apply(name, msg)
            payload = raw if renamed is msg else msgs.encode(renamed, spec.msgtype)
            stamp = msgs.stamp_ns(msg) if hasattr(msg, "header") else time.time_ns()
            self.publish(name, spec.msgtype, payload, stamp)
            if name in ("nav/odometry", "nav/corrected"):
                self._tf(name, msg, stamp)
        except Exception as exc:  # noqa: BLE001 - a bad sample is counted, never raised into Zenoh's thread
            self.failed += 1
            self.last_error = f"{exc.__class__.__name__}: {exc}"
            log.debug("ros2 bridge: %s", self.last_error)

    def _tf(self, stream: str, msg: Any, stamp: int) -> None:
        if stream == "nav/odometry":
            with self._lock:
                self._odometry[stamp] = msg
                while len(self._odometry) > 200:
                    self._odometry.popitem(last=False)
            return
        with self._lock:
            odom = self._odometry.get(stamp)
        now = time.monotonic()
        if odom is None or now - self._last_tf < 1.0 / self.cfg.tf_rate_hz:
            return
        self._last_tf = now
        r_ob, t_ob = _pose(odom)  # odom -> body
        r_mb, t_mb = _pose(msg)  # map -> body
        r_mo = r_mb @ r_ob.T  # map -> odom = T(map, body) T(odom, body)^-1
        t_mo = t_mb - r_mo @ t_ob
        tf = msgs.typestore().types[TF_TYPE](
            transforms=[
                _transform(stamp, self.frames.map, self.frames.odom, r_mo, t_mo),
                _transform(stamp, self.frames.odom, self.frames.body, r_ob, t_ob),
            ]
        )
        self.publish(TF_TOPIC, TF_TYPE, msgs.encode(tf, TF_TYPE), stamp)

    def status(self) -> tuple[int, str]:
        state = HEALTH_DEGRADED if self.failed and not self.forwarded else HEALTH_OK
        return state, (
            f"{len(self._pubs)} ROS 2 topics under /{self.namespace}, {self.forwarded} samples, "
            f"{self.failed} failed" + (f" ({self.last_error})" if self.last_error else "")
        )

    def close(self) -> None:
        for undeclare in [self._sub.undeclare, self.node_token.undeclare]:
            try:
                undeclare()
            except zenoh.ZError:
                pass
        with self._lock:
            pubs, self._pubs = list(self._pubs.values()), {}
        for pub, token, _gid, _seq in pubs:
            for ent in (token, pub):
                try:
                    ent.undeclare()
                except zenoh.ZError:
                    pass
        if self._queryable is not None:
            try:
                self._queryable.undeclare()
            except zenoh.ZError:
                pass


def run_driver(config: OasisConfig, bus: Any, stop: threading.Event, args: argparse.Namespace | None = None) -> int:
    bridge = Ros2Bridge(config, bus.session, bus.vehicle)
    with HealthPublisher(bus, COMPONENT, status=bridge.status) as health:
        try:
            while not stop.wait(0.5):
                health.beat()
        finally:
            bridge.close()
    return 0
