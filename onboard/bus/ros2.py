"""The rmw_zenoh wire format: what a ROS 2 node on ``rmw_zenoh_cpp`` expects on Zenoh.

Pure functions (no session) used by the ROS 2 bridge (onboard/service/ros2_bridge.py); the formats
are those of [ros2/rmw_zenoh: docs/design.md, rmw_zenoh_cpp/src/detail/liveliness_utils.cpp,
attachment_helpers.cpp, qos.cpp]:

- data key ``<domain>/<topic without leading or trailing '/'>/<pkg::msg::dds_::Type_>/<RIHS01_hash>``
  (:func:`topic_key`);
- payload: the CDR bytes with their 4-byte encapsulation header, as DDS would carry them (OASIS's
  payloads already are);
- attachment, 33 bytes (:func:`attachment`): sequence number int64 LE, source timestamp int64 LE
  (ns since the epoch), GID length (one byte, 16), GID (16 bytes): zenoh's serializer's layout of
  ``(int64, int64, std::array<uint8_t, 16>)``;
- liveliness tokens (:func:`node_token`, :func:`publisher_token`):
  ``@ros2_lv/<domain>/<zid>/<node id>/<entity id>/<NN|MP>/<enclave>/<namespace>/<node>[/<topic>/<type>/<hash>/<qos>]``
  with every ``/`` inside a field written ``%`` (so ``/`` alone is ``%``), and the QoS as
  ``reliability:durability:history,depth:deadline_s,deadline_ns:lifespan_s,lifespan_ns:liveliness,lease_s,lease_ns``
  where a value equal to rmw_zenoh's default (reliable, volatile, keep-last 42, infinite
  durations, automatic liveliness) is left empty (:func:`qos_field`).

Type hashes (REP-2011 RIHS01) come from rosbags' Jazzy type store with OASIS's own message
definitions registered (:func:`type_hash`). The GID of a publisher is 16 bytes derived from its
liveliness token (rmw_zenoh hashes the token with XXH3-128; any stable 16 bytes identify it).
"""

from __future__ import annotations

import functools
import hashlib
import struct
from dataclasses import dataclass
from typing import Any

from rosbags.typesys import Stores, get_types_from_msg, get_typestore

from onboard.bus.types import _oasis_msg_texts

ADMIN_SPACE = "@ros2_lv"
GID_SIZE = 16
_ATTACHMENT = struct.Struct("<qqB16s")
ATTACHMENT_SIZE = _ATTACHMENT.size  # 33

# rmw QoS enums (rmw/types.h)
RELIABLE, BEST_EFFORT = 1, 2
TRANSIENT_LOCAL, VOLATILE = 1, 2
KEEP_LAST, KEEP_ALL = 1, 2
DEFAULT_DEPTH = 42  # rmw_zenoh's default history depth (qos.cpp)


@dataclass(frozen=True)
class Qos:
    """The QoS a publisher offers (the fields rmw_zenoh puts in the token)."""

    reliability: int = RELIABLE
    durability: int = VOLATILE
    history: int = KEEP_LAST
    depth: int = DEFAULT_DEPTH


# The QoS OASIS offers per stream (ROS 2 bridge tokens and MCAP ``offered_qos_profiles``): the map is
# published on change, so a late subscriber (or ``ros2 bag play``) needs the last one: transient_local.
LATCHED_STREAMS = frozenset({"map/landmarks"})
STREAM_DEPTH = 10
INFINITE_S, INFINITE_NS = 9223372036, 854775807  # RMW_DURATION_INFINITE as rosbag2 writes it


def stream_qos(stream: str) -> Qos:
    """The QoS OASIS offers on concrete stream ``stream``."""
    if stream in LATCHED_STREAMS:
        return Qos(durability=TRANSIENT_LOCAL, depth=1)
    return Qos(depth=STREAM_DEPTH)


def offered_qos_profiles_yaml(qos: Qos) -> str:
    """MCAP ``ros2`` profile channel metadata ``offered_qos_profiles``: a YAML list of one profile with
    the enums as strings (rosbag2 metadata version >= 9) [foxglove/mcap: docs/specification/appendix.md;
    ros2/rosbag2: rosbag2_storage/src/rosbag2_storage/qos.cpp]."""
    history = {KEEP_LAST: "keep_last", KEEP_ALL: "keep_all"}[qos.history]
    reliability = {RELIABLE: "reliable", BEST_EFFORT: "best_effort"}[qos.reliability]
    durability = {TRANSIENT_LOCAL: "transient_local", VOLATILE: "volatile"}[qos.durability]
    infinite = f"\n    sec: {INFINITE_S}\n    nsec: {INFINITE_NS}"
    return (
        f"- history: {history}\n  depth: {qos.depth}\n  reliability: {reliability}\n  durability: {durability}\n"
        f"  deadline:{infinite}\n  lifespan:{infinite}\n  liveliness: automatic\n"
        f"  liveliness_lease_duration:{infinite}\n  avoid_ros_namespace_conventions: false\n"
    )


def dds_type_name(msgtype: str) -> str:
    """``nav_msgs/msg/Odometry`` -> ``nav_msgs::msg::dds_::Odometry_``."""
    pkg, kind, name = msgtype.split("/")
    return f"{pkg}::{kind}::dds_::{name}_"


@functools.cache
def _hash_store() -> Any:
    store = get_typestore(Stores.ROS2_JAZZY)
    types: dict = {}
    for name, text in _oasis_msg_texts().items():
        types.update(get_types_from_msg(text, name))
    store.register(types)
    return store


@functools.cache
def type_hash(msgtype: str) -> str:
    """The RIHS01 type hash of ``msgtype`` (``RIHS01_<64 hex>``), as ROS 2 Jazzy computes it."""
    return str(_hash_store().hash_rihs01(msgtype))


def topic_name(namespace: str, stream: str) -> str:
    """The ROS 2 topic of an OASIS stream: ``/<namespace>/<stream>`` (``/bluerov2/nav/odometry``)."""
    ns = namespace.strip("/")
    return "/" + "/".join(p for p in (ns, stream.strip("/")) if p)


def topic_key(domain_id: int, topic: str, msgtype: str) -> str:
    """The Zenoh key rmw_zenoh publishes ``topic`` on."""
    return f"{int(domain_id)}/{topic.strip('/')}/{dds_type_name(msgtype)}/{type_hash(msgtype)}"


def mangle(name: str) -> str:
    """A token field: ``/`` written ``%``; the empty field is ``%`` too."""
    return name.replace("/", "%") if name else "%"


def qos_field(qos: Qos) -> str:
    """The token's QoS field; values equal to rmw_zenoh's defaults are left empty."""
    d = Qos()

    def v(x: int, default: int) -> str:
        return "" if x == default else str(x)

    return (
        f"{v(qos.reliability, d.reliability)}:{v(qos.durability, d.durability)}:"
        f"{v(qos.history, d.history)},{v(qos.depth, d.depth)}:,:,:,,"
    )


def node_token(domain_id: int, zid: str, node_id: int, namespace: str, node: str, enclave: str = "/") -> str:
    """The ``NN`` token of a node (its entity id repeats the node id)."""
    ns = "/" + namespace.strip("/") if namespace.strip("/") else "/"
    return "/".join(
        [
            ADMIN_SPACE,
            str(int(domain_id)),
            zid,
            str(node_id),
            str(node_id),
            "NN",
            mangle(enclave),
            mangle(ns),
            mangle(node),
        ]
    )


def publisher_token(
    domain_id: int,
    zid: str,
    node_id: int,
    entity_id: int,
    namespace: str,
    node: str,
    topic: str,
    msgtype: str,
    qos: Qos,
    enclave: str = "/",
) -> str:
    """The ``MP`` token of a publisher of ``topic``."""
    ns = "/" + namespace.strip("/") if namespace.strip("/") else "/"
    return "/".join(
        [
            ADMIN_SPACE,
            str(int(domain_id)),
            zid,
            str(node_id),
            str(entity_id),
            "MP",
            mangle(enclave),
            mangle(ns),
            mangle(node),
            mangle(topic),
            mangle(dds_type_name(msgtype)),
            mangle(type_hash(msgtype)),
            qos_field(qos),
        ]
    )


def gid_of(token: str) -> bytes:
    """16 stable bytes identifying the entity of ``token``."""
    return hashlib.sha256(token.encode()).digest()[:GID_SIZE]


def attachment(sequence: int, source_timestamp_ns: int, gid: bytes) -> bytes:
    """The 33-byte attachment of one sample."""
    if len(gid) != GID_SIZE:
        raise ValueError(f"a GID has {GID_SIZE} bytes, got {len(gid)}")
    return _ATTACHMENT.pack(int(sequence), int(source_timestamp_ns), GID_SIZE, gid)


def parse_attachment(raw: bytes) -> tuple[int, int, bytes]:
    """(sequence, source timestamp ns, GID) of an attachment; ValueError when it is not the 33-byte layout."""
    if len(raw) != ATTACHMENT_SIZE:
        raise ValueError(f"an rmw_zenoh attachment has {ATTACHMENT_SIZE} bytes, got {len(raw)}")
    seq, ts, n, gid = _ATTACHMENT.unpack(raw)
    if n != GID_SIZE:
        raise ValueError(f"GID length byte is {n}, expected {GID_SIZE}")
    return seq, ts, gid
