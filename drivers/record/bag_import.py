"""``oasis import BAG OUT.mcap``: ROS 1 / ROS 2 bags with common underwater types -> OASIS recordings.

Reads any bag rosbags' AnyReader opens (ROS 1 ``.bag``; ROS 2 bag folders, ``.db3``/``.mcap``),
picks a converter by message type, maps each topic to an OASIS stream (by type, or as given
with ``--map TOPIC=STREAM``; ``TOPIC=none`` drops one) and writes an OASIS MCAP recording.

| ROS type | OASIS stream (default) | notes |
|---|---|---|
| sensor_msgs/Image | camera/image | re-encoded as JPEG (mono8/16, rgb8, bgr8, rgba8, bgra8, bayer_*, yuv422) |
| sensor_msgs/CompressedImage | camera/image | JPEG passed through byte for byte; PNG etc. re-encoded |
| sensor_msgs/CameraInfo | camera/info | ROS 1 (D, K, R, P) and ROS 2 (d, k, r, p) |
| sensor_msgs/Imu | autopilot/imu | FLU -> FRD, ENU -> NED orientation |
| sensor_msgs/FluidPressure | autopilot/pressure | Pa |
| nav_msgs/Odometry | nav/odometry | pose ENU -> NED, twist FLU -> FRD, covariances rotated |
| geometry_msgs/PoseWithCovarianceStamped, PoseStamped | nav/fix | ENU -> NED (PoseStamped: orientation unknown) |
| marine_acoustic_msgs/ProjectedSonarImage (and acoustic_msgs/) | sonar/ping | bearing = atan2(-y, z) |
| sonar_oculus/OculusPing (and OculusPingUncompressed) | sonar/ping | bearings 1/100 deg, image rows = ranges |
| waterlinked_a50_ros_driver/DVL, dvl_msgs/DVL, marine_acoustic_msgs/Dvl, */DVL with velocity | dvl/velocity | device frame -> body with frames.body_T_dvl |

When several topics map to one stream by type, the one with the most messages wins (a
CompressedImage before an Image on a tie; topics with "sonar" in the name never become
camera/image by default) and the others are reported; ``--map`` decides explicitly. Topics of
other types are reported and skipped. Stamps: the header stamp (``--stamp bag``: the bag's
record time, written into the header too); MCAP log time = that stamp.
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from drivers.record import bag_convert as bc
from drivers.record.bag_types import import_typestore
from drivers.record.recorder import registry_stream
from onboard.bus.recording import RecordingWriter
from onboard.bus.streams import STREAMS
from onboard.config import OasisConfig

log = logging.getLogger("oasis.import")

Converter = Callable[[Any, bc.Context], Any]


@dataclass(frozen=True)
class Conversion:
    default_stream: str | None
    convert: Converter
    output_type: str


_BY_TYPE: dict[str, Conversion] = {
    "sensor_msgs/msg/Image": Conversion("camera/image", bc.from_image, "sensor_msgs/msg/CompressedImage"),
    "sensor_msgs/msg/CompressedImage": Conversion(
        "camera/image", bc.from_compressed_image, "sensor_msgs/msg/CompressedImage"
    ),
    "sensor_msgs/msg/CameraInfo": Conversion("camera/info", bc.from_camera_info, "sensor_msgs/msg/CameraInfo"),
    "sensor_msgs/msg/Imu": Conversion("autopilot/imu", bc.from_imu, "sensor_msgs/msg/Imu"),
    "sensor_msgs/msg/FluidPressure": Conversion(
        "autopilot/pressure", bc.from_fluid_pressure, "sensor_msgs/msg/FluidPressure"
    ),
    "nav_msgs/msg/Odometry": Conversion("nav/odometry", bc.from_odometry, "nav_msgs/msg/Odometry"),
    "geometry_msgs/msg/PoseWithCovarianceStamped": Conversion(
        "nav/fix", bc.from_pose_with_covariance_stamped, "geometry_msgs/msg/PoseWithCovarianceStamped"
    ),
    "geometry_msgs/msg/PoseStamped": Conversion(
        "nav/fix", bc.from_pose_stamped, "geometry_msgs/msg/PoseWithCovarianceStamped"
    ),
    "marine_acoustic_msgs/msg/ProjectedSonarImage": Conversion(
        "sonar/ping", bc.from_projected_sonar_image, "oasis_msgs/msg/SonarPing"
    ),
    "acoustic_msgs/msg/ProjectedSonarImage": Conversion(
        "sonar/ping", bc.from_projected_sonar_image, "oasis_msgs/msg/SonarPing"
    ),
    "marine_acoustic_msgs/msg/Dvl": Conversion("dvl/velocity", bc.from_dvl, "oasis_msgs/msg/DvlVelocity"),
    "acoustic_msgs/msg/Dvl": Conversion("dvl/velocity", bc.from_dvl, "oasis_msgs/msg/DvlVelocity"),
}
_BY_NAME: dict[str, Conversion] = {  # matched on the type's last name, any package
    "OculusPing": Conversion("sonar/ping", bc.from_oculus_ping, "oasis_msgs/msg/SonarPing"),
    "OculusPingUncompressed": Conversion("sonar/ping", bc.from_oculus_ping, "oasis_msgs/msg/SonarPing"),
    "DVL": Conversion("dvl/velocity", bc.from_dvl, "oasis_msgs/msg/DvlVelocity"),
}
SKIP = ("none", "skip", "-", "")


def conversion_for(msgtype: str) -> Conversion | None:
    if msgtype in _BY_TYPE:
        return _BY_TYPE[msgtype]
    return _BY_NAME.get(msgtype.rsplit("/", 1)[-1])


def supported_types() -> list[str]:
    return sorted(_BY_TYPE) + [f"*/{n}" for n in _BY_NAME]


@dataclass
class TopicPlan:
    topic: str
    msgtype: str
    count: int
    stream: str | None = None
    conversion: Conversion | None = None
    note: str = ""
    converted: int = 0
    failed: int = 0
    first_error: str = ""


@dataclass
class ImportReport:
    topics: list[TopicPlan] = field(default_factory=list)
    written: int = 0
    output: str = ""

    @property
    def failed(self) -> int:
        return sum(t.failed for t in self.topics)

    def lines(self) -> list[str]:
        out = []
        for t in sorted(self.topics, key=lambda t: t.topic):
            where = t.stream or "-"
            done = f"{t.converted}/{t.count}" if t.stream else f"0/{t.count}"
            extra = f"  [{t.note}]" if t.note else ""
            if t.failed:
                extra += f"  {t.failed} failed: {t.first_error}"
            out.append(f"{t.topic:40s} {t.msgtype:45s} -> {where:20s} {done}{extra}")
        return out


def parse_mapping(items: Sequence[str]) -> dict[str, str | None]:
    """``TOPIC=STREAM`` options -> {topic: stream or None (skip)}; streams are checked against the registry."""
    out: dict[str, str | None] = {}
    for item in items:
        if "=" not in item:
            raise ValueError(f"--map {item!r}: expected TOPIC=STREAM")
        topic, stream = (s.strip() for s in item.split("=", 1))
        if stream.lower() in SKIP:
            out[topic] = None
            continue
        try:
            registry_stream(stream)
        except KeyError:
            raise ValueError(f"--map {item!r}: {stream!r} is not a stream; known: {', '.join(STREAMS)}") from None
        out[topic] = stream
    return out


def plan_topics(connections: Iterable[Any], mapping: dict[str, str | None]) -> list[TopicPlan]:
    """Decide the stream of every topic (explicit mapping first, then by type, ambiguities resolved)."""
    by_topic: dict[str, TopicPlan] = {}
    for c in connections:
        p = by_topic.get(c.topic)
        if p is None:
            by_topic[c.topic] = TopicPlan(c.topic, c.msgtype, int(c.msgcount), conversion=conversion_for(c.msgtype))
        else:
            p.count += int(c.msgcount)
    taken: dict[str, str] = {}
    for p in by_topic.values():
        if p.topic in mapping:
            stream = mapping[p.topic]
            if stream is None:
                p.note = "skipped (--map)"
                continue
            if p.conversion is None:
                p.note = f"no converter for {p.msgtype}"
                continue
            if registry_stream(stream).msgtype != p.conversion.output_type:
                p.note = (
                    f"{stream} carries {registry_stream(stream).msgtype}, this converts to {p.conversion.output_type}"
                )
                continue
            p.stream = stream
            taken[stream] = p.topic
    candidates: dict[str, list[TopicPlan]] = {}
    for p in by_topic.values():
        if p.stream or p.note or p.topic in mapping:
            continue
        if p.conversion is None:
            p.note = "unknown type: skipped"
            continue
        stream = p.conversion.default_stream
        if stream == "camera/image" and "sonar" in p.topic.lower():
            p.note = "sonar rendering, not a camera: skipped (use --map)"
            continue
        if stream in taken:
            p.note = f"{stream} already from {taken[stream]} (use --map)"
            continue
        candidates.setdefault(stream, []).append(p)
    for stream, group in candidates.items():
        group.sort(key=lambda p: (p.count, p.msgtype.endswith("CompressedImage")), reverse=True)
        group[0].stream = stream
        for other in group[1:]:
            other.note = f"{stream} already from {group[0].topic} (use --map)"
    return list(by_topic.values())


def import_bag(
    bags: Sequence[str | Path],
    output: str | Path,
    *,
    mapping: dict[str, str | None] | None = None,
    frames: str = "ros",
    stamp: str = "header",
    config: OasisConfig | None = None,
    vehicle: str | None = None,
) -> ImportReport:
    """Convert ``bags`` into the OASIS recording ``output`` (see module docstring)."""
    from rosbags.highlevel import AnyReader

    if frames not in ("ros", "oasis"):
        raise ValueError("frames must be 'ros' or 'oasis'")
    if stamp not in ("header", "bag"):
        raise ValueError("stamp must be 'header' or 'bag'")
    cfg = config or OasisConfig()
    report = ImportReport(output=str(output))
    paths = [Path(b) for b in bags]
    with AnyReader(paths, default_typestore=import_typestore()) as reader:
        report.topics = plan_topics(reader.connections, mapping or {})
        plans = {p.topic: p for p in report.topics if p.stream}
        conns = [c for c in reader.connections if c.topic in plans]
        meta = {
            "source": ", ".join(str(p) for p in paths),
            "frames": frames,
            "stamp": stamp,
            "topics": "; ".join(f"{p.topic}={p.stream}" for p in plans.values()),
        }
        with RecordingWriter(output, vehicle=vehicle or cfg.vehicle.id, metadata={"import": meta}) as writer:
            ctx = bc.Context(cfg, frames)
            for conn, bag_ns, raw in reader.messages(connections=conns):
                plan = plans[conn.topic]
                try:
                    msg = reader.deserialize(raw, conn.msgtype)
                    header = getattr(msg, "header", None)
                    t = bag_ns
                    if stamp == "header" and header is not None:
                        ht = int(header.stamp.sec) * 1_000_000_000 + int(header.stamp.nanosec)
                        t = ht if ht > 0 else bag_ns
                    ctx.stamp_ns = int(t)
                    out = plan.conversion.convert(msg, ctx)  # type: ignore[union-attr]
                    writer.write(plan.stream, out, ctx.stamp_ns)  # type: ignore[arg-type]
                except Exception as exc:  # a malformed message: counted, reported, skipped
                    plan.failed += 1
                    if not plan.first_error:
                        plan.first_error = f"{exc.__class__.__name__}: {exc}"
                    continue
                plan.converted += 1
                report.written += 1
    return report


def list_topics(bags: Sequence[str | Path], mapping: dict[str, str | None] | None = None) -> list[TopicPlan]:
    """The plan ``import_bag`` would follow, without converting anything."""
    from rosbags.highlevel import AnyReader

    with AnyReader([Path(b) for b in bags], default_typestore=import_typestore()) as reader:
        return plan_topics(reader.connections, mapping or {})
