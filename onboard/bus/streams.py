"""The stream registry: the single definition of every stream on the OASIS bus.

A stream is named by what it carries (``sonar/ping``); its Zenoh key is
``oasis/<vehicle>/<stream>``. Nobody writes a key string anywhere else: code asks
``STREAMS["sonar/ping"].key(vehicle)``. Streams with a ``{placeholder}`` in the name
(``health/{component}``) take it as a keyword argument; ``*`` subscribes to all of them.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

KEY_ROOT = "oasis"
_PLACEHOLDER = re.compile(r"\{(\w+)\}")
_CHUNK = re.compile(r"^[A-Za-z0-9_\-.]+$")


@dataclass(frozen=True)
class Stream:
    """One registered stream.

    name: stream name, ``/``-separated, may hold ``{param}`` chunks.
    msgtype: ROS 2 message type of the payload (CDR).
    rate_hz: nominal publish rate; 0 means "on change".
    producer: component that publishes it.
    description: what it carries, with frame and units.
    congestion: ``drop`` or ``block`` when a link's transmit queue is full. Everything a topside
      may subscribe to is ``drop``: with ``block`` one stalled subscriber stalls the publisher
      (and a router's dispatch to every other subscriber), then the link is closed
      (security-ecosystem.md 3). Lossless paths (max-speed replay) ask for ``block`` explicitly.
    priority: Zenoh priority (``real_time`` .. ``background``); each has its own transmit queue,
      so bulky streams at ``data_low`` never queue ahead of control streams.
    express: send at once instead of batching. Batching costs at most ~1 ms here and lets a burst
      of small messages share one 64 kB batch, so only ``nav/corrected`` (what the autopilot
      steers by) is express; a burst of express messages fills the queue message by message.
    """

    name: str
    msgtype: str
    rate_hz: float
    producer: str
    description: str
    congestion: str = "drop"
    priority: str = "data"
    express: bool = False

    @property
    def params(self) -> tuple[str, ...]:
        return tuple(_PLACEHOLDER.findall(self.name))

    def resolve(self, **params: str) -> str:
        """The concrete stream name with every ``{param}`` filled in (``*`` allowed)."""
        missing = set(self.params) - set(params)
        extra = set(params) - set(self.params)
        if missing or extra:
            raise KeyError(f"stream {self.name!r} takes parameters {self.params}, got {sorted(params)}")
        for key, value in params.items():
            if value != "*" and not _CHUNK.match(value):
                raise ValueError(f"stream parameter {key}={value!r} is not a valid key chunk")
        return _PLACEHOLDER.sub(lambda m: params[m.group(1)], self.name)

    def key(self, vehicle: str, **params: str) -> str:
        """The Zenoh key expression ``oasis/<vehicle>/<stream>``."""
        if not _CHUNK.match(vehicle):
            raise ValueError(f"vehicle id {vehicle!r} is not a valid key chunk")
        return f"{KEY_ROOT}/{vehicle}/{self.resolve(**params)}"

    def matches(self, stream_name: str) -> bool:
        """Whether a concrete stream name (as found in a key) belongs to this stream."""
        pattern = "^" + _PLACEHOLDER.sub(r"[^/]+", re.escape(self.name).replace(r"\{", "{").replace(r"\}", "}")) + "$"
        return re.match(pattern, stream_name) is not None


CONGESTION = ("drop", "block")
PRIORITIES = ("real_time", "interactive_high", "interactive_low", "data_high", "data", "data_low", "background")
BULKY = {"priority": "data_low", "express": False}  # images, pings, masks: droppable, batched, behind control
CONTROL = {"priority": "interactive_high"}  # small navigation inputs, ahead of bulk data


def _s(name: str, msgtype: str, rate_hz: float, producer: str, description: str, **qos: object) -> Stream:
    spec = Stream(name, msgtype, rate_hz, producer, description, **qos)  # type: ignore[arg-type]
    if spec.congestion not in CONGESTION or spec.priority not in PRIORITIES:
        raise ValueError(f"stream {name}: congestion {spec.congestion!r} / priority {spec.priority!r} unknown")
    return spec


_REGISTRY: tuple[Stream, ...] = (
    # drivers -------------------------------------------------------------------------------
    _s(
        "camera/image",
        "sensor_msgs/msg/CompressedImage",
        10.0,
        "driver_camera",
        "JPEG frames as captured (distorted), stamp = capture time, frame camera",
        **BULKY,
    ),
    _s(
        "camera/info",
        "sensor_msgs/msg/CameraInfo",
        1.0,
        "driver_camera",
        "camera intrinsics and distortion (plumb_bob) from config, frame camera",
    ),
    _s(
        "sonar/ping",
        "oasis_msgs/msg/SonarPing",
        10.0,
        "driver_oculus",
        "multibeam ping: bearing table (rad, + starboard) and range-major intensity image, frame sonar",
        **BULKY,
    ),
    _s(
        "dvl/velocity",
        "oasis_msgs/msg/DvlVelocity",
        10.0,
        "driver_dvl",
        "bottom-track velocity m/s with covariance, validity and figure of merit, frame body (FRD)",
        **CONTROL,
    ),
    _s(
        "dvl/dead_reckoning",
        "geometry_msgs/msg/PoseWithCovarianceStamped",
        5.0,
        "driver_dvl",
        "the DVL's own dead-reckoning pose (A50 position_local), frame dvl_odom",
    ),
    _s(
        "autopilot/imu",
        "sensor_msgs/msg/Imu",
        100.0,
        "driver_ardusub",
        "gyro rad/s and specific force m/s^2 in body FRD; orientation_covariance[0] = -1",
        **CONTROL,
    ),
    _s(
        "autopilot/attitude",
        "geometry_msgs/msg/QuaternionStamped",
        20.0,
        "driver_ardusub",
        "autopilot attitude, body FRD relative to world NED",
        **CONTROL,
    ),
    _s(
        "autopilot/pressure",
        "sensor_msgs/msg/FluidPressure",
        10.0,
        "driver_ardusub",
        "external (Bar30) absolute pressure in Pa",
        **CONTROL,
    ),
    _s(
        "nav/fix",
        "geometry_msgs/msg/PoseWithCovarianceStamped",
        1.0,
        "driver_fix",
        "absolute position fixes (USBL / iLBL) in world NED; orientation covariance -1 (unknown)",
    ),
    # navigation and perception ---------------------------------------------------------------
    _s(
        "nav/odometry",
        "nav_msgs/msg/Odometry",
        50.0,
        "ekf",
        "EKF dead-reckoning: pose of body in world NED, twist in body FRD, with covariance",
        **CONTROL,
    ),
    _s(
        "perception/objects",
        "oasis_msgs/msg/ObjectObservations",
        2.0,
        "perception",
        "objects discovered in a frame: masks, centroids (px), embeddings; stamp = image time",
        **BULKY,
    ),
    _s(
        "perception/measurements",
        "oasis_msgs/msg/ObjectMeasurements",
        2.0,
        "fusion",
        "opti-acoustic 3-D object measurements in body FRD with covariance",
    ),
    # mapping and output ----------------------------------------------------------------------
    _s(
        "map/landmarks",
        "oasis_msgs/msg/LandmarkMap",
        0.0,
        "mapper",
        "landmark map in world NED: positions, covariances, embeddings, semantic groups; on change",
        **BULKY,
    ),
    _s(
        "nav/map_estimate",
        "nav_msgs/msg/Odometry",
        10.0,
        "mapper",
        "the map's estimate of the pose of body in world NED (newest keyframe composed with the odometry since), "
        "with covariance; what the map says, not what is sent",
    ),
    _s(
        "nav/map_correction",
        "oasis_msgs/msg/MapCorrection",
        1.0,
        "mapper",
        "the map->odom correction (translation m world NED, yaw rad) the map implies, per keyframe update",
    ),
    _s(
        "nav/corrected",
        "nav_msgs/msg/Odometry",
        50.0,
        "correction",
        "the position sent to the autopilot: the applied map->odom correction composed with each odometry sample, "
        "pose of body in world NED with covariance (odometry + applied correction)",
        priority="real_time",
        express=True,
    ),
    _s(
        "nav/correction_status",
        "oasis_msgs/msg/NavCorrectionStatus",
        1.0,
        "correction",
        "state of the applied correction: odometry/correcting/holding, declared resets, consistency gate; on change",
    ),
    _s(
        "autopilot/output",
        "oasis_msgs/msg/NavOutputStatus",
        1.0,
        "autopilot_output",
        "state of the MAVLink position output to ArduSub",
    ),
    _s(
        "health/{component}",
        "oasis_msgs/msg/Health",
        1.0,
        "every component",
        "component health: state, input rates, latency, counts, last error",
    ),
    # simulator ground truth (sim and recordings of it only) --------------------------------
    _s(
        "sim/truth_pose",
        "nav_msgs/msg/Odometry",
        50.0,
        "sim",
        "ground-truth pose of body in world NED and twist in body FRD",
    ),
    _s("sim/truth_objects", "oasis_msgs/msg/TruthObjects", 0.2, "sim", "ground-truth object list in world NED"),
    _s(
        "sim/truth_masks",
        "oasis_msgs/msg/ObjectObservations",
        10.0,
        "sim",
        "ground-truth instance masks of each camera frame (truth_id, class), no embeddings",
        **BULKY,
    ),
)

STREAMS: dict[str, Stream] = {s.name: s for s in _REGISTRY}


def stream(name: str) -> Stream:
    """Look a stream up by name, with a helpful error."""
    try:
        return STREAMS[name]
    except KeyError:
        raise KeyError(f"unknown stream {name!r}; known: {', '.join(STREAMS)}") from None


def stream_of_key(key: str) -> tuple[Stream, str, str] | None:
    """Map a concrete Zenoh key back to (stream, vehicle, concrete stream name), or None."""
    parts = key.split("/", 2)
    if len(parts) != 3 or parts[0] != KEY_ROOT:
        return None
    _, vehicle, name = parts
    for s in _REGISTRY:
        if s.matches(name):
            return s, vehicle, name
    return None


# --- admin (control-plane) keys ---------------------------------------------------------------
# Not data streams: small control messages between OASIS tools. Their first chunk starts with
# "@", a Zenoh verbatim chunk that wildcards never match, so ``oasis/<vehicle>/**`` (recorders,
# ``subscribe_all``, ``oasis bus echo all``) never sees them. Key: ``oasis/<vehicle>/@<name>``.
ADMIN_KEYS: dict[str, str] = {
    "lockstep/node/{node}": "liveliness token of a BusNode running in lockstep mode (onboard/bus/lockstep.py)",
    "lockstep/ack/{node}": "JSON counters of a lockstep node: messages handled per input, published per output",
    "lockstep/probe": "replayer asks every lockstep node to answer with an ack now",
    "lockstep/clock": "replay clock, int64 little-endian nanoseconds of the recording's clock",
}


def admin_key(vehicle: str, name: str, **params: str) -> str:
    """The Zenoh key of an admin channel, e.g. ``admin_key(v, "lockstep/ack/{node}", node="*")``."""
    if name not in ADMIN_KEYS:
        raise KeyError(f"unknown admin key {name!r}; known: {', '.join(ADMIN_KEYS)}")
    return Stream(name, "", 0.0, "", "").key(vehicle, **params).replace(f"/{vehicle}/", f"/{vehicle}/@", 1)
