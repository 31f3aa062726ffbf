"""The message types of the bus: ROS 2 standard types plus the OASIS definitions in ``msg/``.

Every payload on the bus is ROS 2 CDR (little-endian, with the 4-byte encapsulation header),
encoded by the rosbags typestore built here. The typestore is the ROS 2 Humble store with
``oasis_msgs/msg/*`` registered from the ``.msg`` files shipped beside this module, so any
recording opens in Foxglove and ROS 2 tooling.

The classes below are the typestore's own message dataclasses: constructing one of them and
publishing it is the whole typed API. Array fields (``float64[9]``, ``uint8[]`` ...) take numpy
arrays of the matching dtype.
"""

from __future__ import annotations

from functools import cache
from importlib import resources
from typing import Any, cast

import numpy as np
from rosbags.typesys import Stores, get_typestore, get_types_from_msg
from rosbags.typesys.store import Typestore

OASIS_PACKAGE = "oasis_msgs"


def _oasis_msg_texts() -> dict[str, str]:
    """Return {"oasis_msgs/msg/Name": definition text} for every shipped .msg file."""
    folder = resources.files("onboard.bus") / "msg"
    texts = {}
    for entry in sorted(folder.iterdir(), key=lambda e: e.name):
        if entry.name.endswith(".msg"):
            texts[f"{OASIS_PACKAGE}/msg/{entry.name[:-4]}"] = entry.read_text(encoding="utf-8")
    return texts


@cache
def typestore() -> Typestore:
    """The process-wide typestore: ROS 2 Humble + oasis_msgs."""
    store = get_typestore(Stores.ROS2_HUMBLE)
    types: dict[str, Any] = {}
    for name, text in _oasis_msg_texts().items():
        types.update(get_types_from_msg(text, name))
    store.register(types)
    return store


def msg_class(msgtype: str) -> type:
    """The dataclass of a ROS 2 message type name such as ``sensor_msgs/msg/Imu``."""
    return typestore().types[msgtype]


def msgdef(msgtype: str) -> str:
    """The ROS 2 message definition text (with dependencies) used as an MCAP ``ros2msg`` schema."""
    text, _digest = typestore().generate_msgdef(msgtype, ros_version=2)
    return text


def encode(msg: Any, msgtype: str | None = None) -> bytes:
    """Serialize a message to ROS 2 CDR bytes."""
    return bytes(typestore().serialize_cdr(msg, msgtype or msg.__msgtype__))


def decode(raw: bytes | bytearray | memoryview, msgtype: str) -> Any:
    """Deserialize ROS 2 CDR bytes into a message of ``msgtype``; raises on malformed input."""
    return typestore().deserialize_cdr(cast(bytes, raw), msgtype)  # rosbags reads any buffer


# --- typed message classes -------------------------------------------------------------------
_ts = typestore()
Time = _ts.types["builtin_interfaces/msg/Time"]
Header = _ts.types["std_msgs/msg/Header"]
Point = _ts.types["geometry_msgs/msg/Point"]
Vector3 = _ts.types["geometry_msgs/msg/Vector3"]
Quaternion = _ts.types["geometry_msgs/msg/Quaternion"]
Pose = _ts.types["geometry_msgs/msg/Pose"]
PoseWithCovariance = _ts.types["geometry_msgs/msg/PoseWithCovariance"]
PoseWithCovarianceStamped = _ts.types["geometry_msgs/msg/PoseWithCovarianceStamped"]
QuaternionStamped = _ts.types["geometry_msgs/msg/QuaternionStamped"]
Twist = _ts.types["geometry_msgs/msg/Twist"]
TwistWithCovariance = _ts.types["geometry_msgs/msg/TwistWithCovariance"]
Imu = _ts.types["sensor_msgs/msg/Imu"]
FluidPressure = _ts.types["sensor_msgs/msg/FluidPressure"]
CompressedImage = _ts.types["sensor_msgs/msg/CompressedImage"]
CameraInfo = _ts.types["sensor_msgs/msg/CameraInfo"]
RegionOfInterest = _ts.types["sensor_msgs/msg/RegionOfInterest"]
Odometry = _ts.types["nav_msgs/msg/Odometry"]
SonarPing = _ts.types["oasis_msgs/msg/SonarPing"]
DvlVelocity = _ts.types["oasis_msgs/msg/DvlVelocity"]
ObjectObservation = _ts.types["oasis_msgs/msg/ObjectObservation"]
ObjectObservations = _ts.types["oasis_msgs/msg/ObjectObservations"]
ObjectMeasurement = _ts.types["oasis_msgs/msg/ObjectMeasurement"]
ObjectMeasurements = _ts.types["oasis_msgs/msg/ObjectMeasurements"]
Landmark = _ts.types["oasis_msgs/msg/Landmark"]
LandmarkMap = _ts.types["oasis_msgs/msg/LandmarkMap"]
Health = _ts.types["oasis_msgs/msg/Health"]
NavOutputStatus = _ts.types["oasis_msgs/msg/NavOutputStatus"]
MapCorrection = _ts.types["oasis_msgs/msg/MapCorrection"]
NavCorrectionStatus = _ts.types["oasis_msgs/msg/NavCorrectionStatus"]
TruthObject = _ts.types["oasis_msgs/msg/TruthObject"]
TruthObjects = _ts.types["oasis_msgs/msg/TruthObjects"]
del _ts


# --- small constructors used everywhere ------------------------------------------------------
NS_PER_S = 1_000_000_000


def time_from_ns(stamp_ns: int) -> Any:
    """builtin_interfaces/Time from integer nanoseconds of the run clock."""
    sec, nanosec = divmod(int(stamp_ns), NS_PER_S)
    return Time(sec=sec, nanosec=nanosec)


def ns_from_time(stamp: Any) -> int:
    """Integer nanoseconds from a builtin_interfaces/Time."""
    return int(stamp.sec) * NS_PER_S + int(stamp.nanosec)


def header(stamp_ns: int, frame_id: str = "") -> Any:
    """std_msgs/Header with a measurement stamp in run-clock nanoseconds and a frame name."""
    return Header(stamp=time_from_ns(stamp_ns), frame_id=frame_id)


def stamp_ns(msg: Any) -> int:
    """The header stamp of a message, in nanoseconds."""
    return ns_from_time(msg.header.stamp)


def point(xyz: Any) -> Any:
    x, y, z = (float(v) for v in xyz)
    return Point(x=x, y=y, z=z)


def vector3(xyz: Any) -> Any:
    x, y, z = (float(v) for v in xyz)
    return Vector3(x=x, y=y, z=z)


def quaternion(wxyz: Any) -> Any:
    """geometry_msgs/Quaternion from (w, x, y, z) (the ROS field order is x, y, z, w)."""
    w, x, y, z = (float(v) for v in wxyz)
    return Quaternion(x=x, y=y, z=z, w=w)


def f64(values: Any, n: int | None = None) -> np.ndarray:
    """A float64 array for covariance fields; checks the length when ``n`` is given."""
    arr = np.ascontiguousarray(values, dtype=np.float64).reshape(-1)
    if n is not None and arr.size != n:
        raise ValueError(f"expected {n} values, got {arr.size}")
    return arr


def f32(values: Any) -> np.ndarray:
    return np.ascontiguousarray(values, dtype=np.float32).reshape(-1)


def u8(values: Any) -> np.ndarray:
    if isinstance(values, (bytes, bytearray, memoryview)):
        return np.frombuffer(values, dtype=np.uint8).copy()
    return np.ascontiguousarray(values, dtype=np.uint8).reshape(-1)


def u32(values: Any) -> np.ndarray:
    return np.ascontiguousarray(values, dtype=np.uint32).reshape(-1)
