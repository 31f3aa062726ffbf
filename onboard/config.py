"""The OASIS configuration: one TOML file, one typed schema, documented defaults with units.

Every tunable of the system lives here: vehicle id, bus endpoints, sensor addresses,
intrinsics and extrinsics, and every threshold and gate from the paper. Each field carries
``doc`` and ``unit`` metadata; ``oasis config show`` prints the effective configuration as
commented TOML and ``oasis config check FILE`` validates a file. A bad value fails at start-up
with a :class:`ConfigError` naming the key, the value and the expected form.

Angles are degrees in this file (keys end in ``_deg``) and radians in code; the helpers on the
sections convert. Extrinsics are ``parent_T_child`` (docs/conventions.md).
"""

from __future__ import annotations

import copy
import dataclasses
import functools
import math
import os
import tomllib
import typing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

DEFAULT_CONFIG_PATH = Path("/etc/oasis/oasis.toml")
CONFIG_ENV = "OASIS_CONFIG"


class ConfigError(ValueError):
    """A configuration value is missing, unknown or of the wrong form."""


def opt(
    default: Any,
    doc: str,
    unit: str = "",
    *,
    choices: tuple | None = None,
    min: float | None = None,
    max: float | None = None,
    length: int | None = None,
) -> Any:
    """A config field with its documentation, unit and constraints."""
    meta = {"doc": doc, "unit": unit, "choices": choices, "min": min, "max": max, "length": length}
    if isinstance(default, (list, dict)):
        return field(default_factory=functools.partial(copy.copy, default), metadata=meta)  # a fresh list/dict
    return field(default=default, metadata=meta)


def section(cls: type, doc: str) -> Any:
    return field(default_factory=cls, metadata={"doc": doc, "section": True})


# --- sections ---------------------------------------------------------------------------------


@dataclass
class VehicleConfig:
    id: str = opt("bluerov2", "vehicle id, the second chunk of every Zenoh key (oasis/<id>/...)")


@dataclass
class ZenohConfig:
    mode: str = opt("peer", "Zenoh session mode", choices=("peer", "client", "router"))
    listen: list[str] = opt(
        ["tcp/127.0.0.1:7448"],
        "endpoints to accept on; set the tether address for topside access. "
        "Always set: the Zenoh default listens on every interface",
    )
    connect: list[str] = opt([], "endpoints to dial (a router such as BlueOS' zenohd on tcp/<rov>:7447)")
    multicast_scouting: bool = opt(False, "UDP multicast discovery on the LAN (224.0.0.224:7446)")
    gossip_scouting: bool = opt(False, "gossip discovery through connected peers")
    shared_memory: bool = opt(True, "zero-copy shared-memory transport between processes on one host")
    tx_queue_batches: int = opt(
        16,
        "transmit queue per priority and link, in batches of up to 64 kB (allocated only when "
        "used): absorbs bursts before DROP streams drop; a stalled subscriber's link holds at most "
        "this much per priority (16: 1 MB; Zenoh's maximum)",
        min=1,
        max=16,
    )
    tls: bool = opt(
        False,
        "mutual TLS on every link (endpoints must then be tls/HOST:PORT): a session without a "
        "certificate signed by ca_certificate cannot connect. Needs the files of `oasis security init`, "
        "hence off by default",
    )
    ca_certificate: str = opt(
        "/var/lib/oasis/pki/ca.pem", "PEM CA certificate that signed every vehicle and topside certificate"
    )
    certificate: str = opt(
        "/var/lib/oasis/pki/vehicle.pem", "PEM certificate this process presents (vehicle or topside)"
    )
    private_key: str = opt("/var/lib/oasis/pki/vehicle.key", "PEM private key of `certificate` (mode 0600)")
    verify_name: bool = opt(
        True,
        "check that the router's certificate names the host dialled (IP/DNS subjectAltName); "
        "keep on: off would accept any publicly issued certificate",
    )
    access_control: bool = opt(
        True,
        "with tls on, a router (or listening peer) enforces the bus ACL: certificates named in "
        "vehicle_names may publish and subscribe everything, topside_names may only subscribe, "
        "anything else is denied",
    )
    vehicle_names: list[str] = opt(["oasis-vehicle"], "certificate common names of the vehicle's own processes")
    topside_names: list[str] = opt(
        ["oasis-topside"], "certificate common names of read-only topside tools (monitor, recorder)"
    )


@dataclass
class Transform:
    """parent_T_child: the child origin in the parent frame, and parent_R_child = Rz(yaw) Ry(pitch) Rx(roll)."""

    x: float = opt(0.0, "translation along parent x", "m")
    y: float = opt(0.0, "translation along parent y", "m")
    z: float = opt(0.0, "translation along parent z", "m")
    roll_deg: float = opt(0.0, "roll, about x (parent_R_child = Rz(yaw) Ry(pitch) Rx(roll))", "deg", min=-180, max=180)
    pitch_deg: float = opt(0.0, "pitch, about y", "deg", min=-90, max=90)
    yaw_deg: float = opt(0.0, "yaw, about z", "deg", min=-180, max=180)

    @property
    def translation(self) -> tuple[float, float, float]:
        return (self.x, self.y, self.z)

    @property
    def rpy_rad(self) -> tuple[float, float, float]:
        return (math.radians(self.roll_deg), math.radians(self.pitch_deg), math.radians(self.yaw_deg))


def _camera_mount() -> Transform:
    # Optical frame (x right, y down, z forward) looking forward from the BlueROV2 nose:
    # body_R_camera = Rz(90 deg) Rx(90 deg).
    return Transform(x=0.20, y=0.0, z=0.0, roll_deg=90.0, pitch_deg=0.0, yaw_deg=90.0)


def _sonar_mount() -> Transform:
    return Transform(x=0.25, y=0.0, z=-0.10, roll_deg=0.0, pitch_deg=0.0, yaw_deg=0.0)


def _dvl_mount() -> Transform:
    # BlueROV2 heavy: A50 under the frame, LED (x) forward -- docs/protocols.md 2.1
    return Transform(x=-0.05, y=0.0, z=0.15, roll_deg=0.0, pitch_deg=0.0, yaw_deg=0.0)


@dataclass
class FramesConfig:
    body_T_camera: Transform = field(
        default_factory=_camera_mount, metadata={"doc": "camera optical frame in body FRD", "section": True}
    )
    body_T_sonar: Transform = field(
        default_factory=_sonar_mount, metadata={"doc": "sonar acoustic centre in body FRD", "section": True}
    )
    body_T_dvl: Transform = field(
        default_factory=_dvl_mount, metadata={"doc": "DVL transducer centre in body FRD", "section": True}
    )


@dataclass
class CameraConfig:
    source: str = opt("", "capture source: device index ('0'), file path, SDP file, rtsp:// or http:// MJPEG URL")
    width: int = opt(640, "image width", "px", min=16, max=8192)
    height: int = opt(480, "image height", "px", min=16, max=8192)
    fx: float = opt(381.4, "focal length x (80 deg horizontal FOV at 640 px)", "px", min=1.0)
    fy: float = opt(384.1, "focal length y (64 deg vertical FOV at 480 px)", "px", min=1.0)
    cx: float = opt(320.0, "principal point x", "px")
    cy: float = opt(240.0, "principal point y", "px")
    distortion: list[float] = opt(
        [-0.05, 0.01, 0.0, 0.0, 0.0], "plumb-bob distortion k1, k2, p1, p2, k3 (OpenCV order)", length=5
    )
    rate_hz: float = opt(10.0, "frames published per second (capture is decimated to this)", "Hz", min=0.1, max=120)
    jpeg_quality: int = opt(85, "JPEG quality of published frames", min=10, max=100)
    queue_size: int = opt(
        4, "frames buffered between capture and publish; older ones are dropped and counted", min=1, max=256
    )
    rtp_sources: list[str] = opt(
        ["127.0.0.1", "192.168.2.2"],
        "RTP senders an SDP source accepts (the vehicle's own "
        "addresses: BlueOS' camera manager runs there); FFmpeg drops packets from any other "
        "host. It binds every interface for a unicast SDP, so this is what pins the input. "
        "[] = any sender",
    )
    timeout_s: float = opt(
        5.0, "no frame for this long (or a failed open) -> release and reopen the source", "s", min=0.5
    )
    latency_s: float = opt(
        0.0, "capture-to-read latency subtracted from frame stamps (calibrate per pipeline)", "s", min=0.0, max=5.0
    )
    reconnect_max_s: float = opt(
        10.0, "longest wait between reopen attempts (exponential backoff from 0.5 s)", "s", min=0.5
    )


@dataclass
class SonarConfig:
    model: str = opt("M750d", "Oculus model (sets apertures)", choices=("M750d", "M1200d"))
    address: str = opt("", "sonar IP; empty = discover from the UDP status broadcast")
    tcp_port: int = opt(52100, "sonar data/command TCP port", min=1, max=65535)
    status_port: int = opt(52102, "UDP status broadcast port", min=1, max=65535)
    fire_version: int = opt(2, "simple-fire message version", choices=(1, 2))
    frequency_mode: int = opt(1, "1 = low frequency (wide), 2 = high frequency (narrow)", choices=(1, 2))
    range_m: float = opt(10.0, "maximum range", "m", min=0.1, max=200.0)
    gain_percent: float = opt(50.0, "receiver gain", "%", min=0.0, max=100.0)
    gamma: int = opt(127, "gamma correction of the image (127 = linear-ish default)", min=0, max=255)
    ping_rate: int = opt(
        1,
        "Oculus ping rate code: 0 normal 10 Hz, 1 high 15 Hz, 2 highest 40 Hz, 3 low 5 Hz, 4 lowest 2 Hz, 5 standby",
        choices=(0, 1, 2, 3, 4, 5),
    )
    bits: int = opt(8, "sample width of the image", choices=(8, 16))
    gain_rows: bool = opt(False, "ask the sonar to prefix every image row with its gain")
    beams: int = opt(256, "number of beams", choices=(256, 512))
    speed_of_sound_mps: float = opt(
        0.0, "speed of sound; 0 = let the sonar compute it from salinity", "m/s", min=0.0, max=1700.0
    )
    salinity_ppt: float = opt(0.0, "water salinity (0 fresh, 35 sea)", "ppt", min=0.0, max=50.0)
    status_timeout_s: float = opt(5.0, "no status datagram for this long -> reconnect", "s", min=0.5)
    data_timeout_s: float = opt(10.0, "no TCP data for this long -> reconnect", "s", min=0.5)
    gain_assist: bool = opt(False, "let the sonar adjust the gain itself (fire flag 0x10)")
    reconnect_max_s: float = opt(
        10.0, "longest wait between reconnect attempts (exponential backoff from 0.5 s)", "s", min=0.5
    )


@dataclass
class DvlConfig:
    kind: str = opt("a50", "DVL protocol", choices=("a50", "pd0", "pd6", "none"))
    address: str = opt("192.168.194.95", "A50 IP address (TCP JSON API)")
    port: int = opt(16171, "A50 JSON API TCP port", min=1, max=65535)
    serial_port: str = opt("/dev/ttyUSB0", "serial device for Teledyne PD0/PD6 (pyserial URL also accepted)")
    baudrate: int = opt(115200, "serial baud rate", min=1200)
    velocity_sigma_mps: float = opt(0.01, "velocity 1-sigma when the device gives no covariance", "m/s", min=1e-5)
    lost_sigma_mps: float = opt(10.0, "velocity 1-sigma reported on lock loss", "m/s", min=0.1)
    pd6_axes: str = opt(
        "teledyne",
        "axes of PD6 :BI lines: teledyne (x beam1->beam2, y toward beam 3, z up) or "
        "waterlinked (the A50 vehicle frame, x forward, y right, z down)",
        choices=("teledyne", "waterlinked"),
    )
    data_timeout_s: float = opt(5.0, "no bytes from the DVL for this long -> reconnect", "s", min=0.5)
    reconnect_max_s: float = opt(
        10.0, "longest wait between reconnect attempts (exponential backoff from 0.5 s)", "s", min=0.5
    )


@dataclass
class AutopilotConfig:
    endpoint: str = opt(
        "udpin:127.0.0.1:14770", "pymavlink connection string to ArduSub (BlueOS: a UDP endpoint of mavlink-router)"
    )
    source_system: int = opt(1, "our MAVLink system id (the vehicle's; never 255, the GCS id)", min=1, max=254)
    source_component: int = opt(197, "our MAVLink component id (197 = VIO, 191 = onboard computer)", min=1, max=255)
    target_system: int = opt(1, "autopilot system id", min=1, max=255)
    heartbeat_hz: float = opt(1.0, "heartbeat rate", "Hz", min=0.2, max=10)
    imu_rate_hz: float = opt(100.0, "requested IMU message rate", "Hz", min=1, max=400)
    attitude_rate_hz: float = opt(50.0, "requested ATTITUDE rate", "Hz", min=1, max=400)
    pressure_rate_hz: float = opt(10.0, "requested pressure rate", "Hz", min=1, max=100)
    pressure_message: str = opt(
        "SCALED_PRESSURE2",
        "message carrying the Bar30 (SCALED_PRESSURE3 on boards with two internal barometers)",
        choices=("SCALED_PRESSURE", "SCALED_PRESSURE2", "SCALED_PRESSURE3"),
    )
    imu_message: str = opt(
        "auto",
        "IMU message published on autopilot/imu; auto = the best one the vehicle sends "
        "(HIGHRES_IMU > RAW_IMU > SCALED_IMU > SCALED_IMU2 > SCALED_IMU3), requesting RAW_IMU",
        choices=("auto", "HIGHRES_IMU", "RAW_IMU", "SCALED_IMU", "SCALED_IMU2", "SCALED_IMU3"),
    )
    raw_imu_accel_scale_mps2: float = opt(
        9.80665e-3,
        "RAW_IMU accelerometer scale per count (ArduPilot fills RAW_IMU in mG: "
        "9.80665e-3; other autopilots send sensor counts)",
        "m/s^2",
        min=0.0,
    )
    raw_imu_gyro_scale_rps: float = opt(
        1e-3, "RAW_IMU gyro scale per count (ArduPilot: mrad/s = 1e-3)", "rad/s", min=0.0
    )
    heartbeat_timeout_s: float = opt(
        3.0, "no autopilot heartbeat for this long -> link lost (TCP/serial: reopen)", "s", min=0.5
    )
    interval_refresh_s: float = opt(
        10.0, "re-assert message intervals this often (QGroundControl changes them per link)", "s", min=1.0
    )
    timesync_hz: float = opt(
        1.0, "TIMESYNC round trips per second for the autopilot clock offset; 0 = passive only", "Hz", min=0.0, max=10
    )
    timesync_max_rtt_s: float = opt(0.25, "TIMESYNC round trips slower than this are discarded", "s", min=0.001)
    timesync_window_s: float = opt(
        60.0, "clock-offset evidence older than this is forgotten (bounds clock drift)", "s", min=1.0
    )
    reconnect_max_s: float = opt(
        5.0, "longest wait between reopen attempts (exponential backoff from 0.5 s)", "s", min=0.5
    )
    signing_key_file: str = opt(
        "",
        "MAVLink 2 signing key (32 raw bytes, mode 0600; `oasis autopilot signing --generate`): "
        "sign everything sent, reject and count unsigned or badly signed input. Empty = off "
        "(ArduSub must hold the same key: `oasis autopilot signing --provision`)",
    )
    signing_accept_unsigned: bool = opt(
        False,
        "with a signing key, still accept unsigned input (counted): for the transition before ArduSub has the key",
    )


@dataclass
class WaterConfig:
    fluid_density_kgm3: float = opt(
        997.0, "water density for depth from pressure (fresh 997, salt 1025)", "kg/m^3", min=900, max=1100
    )
    atmospheric_pressure_pa: float = opt(
        101325.0, "surface pressure subtracted before depth", "Pa", min=50000, max=120000
    )
    gravity_mps2: float = opt(9.80665, "gravitational acceleration", "m/s^2", min=9.7, max=9.9)


@dataclass
class PerceptionConfig:
    model: str = opt(
        "models/build/dino_vits14_tokens_int8.onnx", "ONNX patch-token model (relative to the project root or absolute)"
    )
    input_width: int = opt(
        448,
        "network input width (multiple of the patch size). Fewer patches cost less but find less "
        "(measured 2026-12-19 against 448x336, same code): CPU per frame 0.89x at 420x308, 0.81x at "
        "392x294 (oasis bench perception --input, interleaved); robosub_transdec, all 487 frames: "
        "recall at box IoU 0.3 0.236 -> 0.219 / 0.203, on a labelled box 69 % -> 65 % / 64 %, re-ID "
        "AUC 0.907 -> 0.906 / 0.879; at 392x294 the simulator's Run 3 +Semantics APE 0.32 -> 0.35 m, "
        "map precision 0.90 -> 0.82, and 40 px objects 8/8 -> 6/8 found",
        "px",
        min=56,
        max=2048,
    )
    input_height: int = opt(336, "network input height (multiple of the patch size)", "px", min=56, max=2048)
    threads: int = opt(
        2,
        "onnxruntime intra-op threads (they never busy-wait: idle threads sleep and leave the cores to "
        "the rest of the stack). Measured 2026-12-20 on the 2-core machine (tokens_int8 448x336; the "
        "features are the same bit for bit at any count): 1 thread costs less CPU (oasis bench "
        "perception --threads 1,2 --overlap, load 12-16: CPU-ms per frame forward 351 vs 377, whole frame "
        "546 vs 576; 2 spinning threads 522 vs 366 for a forward alone) but gets half the CPU share "
        "when the cores are contended (oasis eval --quick at load 11-18: front end 1275 s wall / 124 "
        "CPU-s with 1 thread, 404 s / 131 CPU-s with 2; not the same load) and a lone forward on an idle "
        "CPU takes longer: 2 stays the default. 1 suits a process that runs the backbone of the next "
        "frame beside the cut (onboard/perception/overlap.py) or several perception processes on 2 cores",
        min=1,
        max=64,
    )
    providers: list[str] = opt(
        ["cpu"],
        "onnxruntime execution providers to try, in order; cpu is always the last fallback. "
        "A provider this onnxruntime build lacks is skipped with a logged, counted notice. cuda / "
        "tensorrt: a Jetson with NVIDIA's onnxruntime-gpu build (use the fp32 model: TensorRT takes "
        "plain ONNX whole); openvino: Intel x86 with onnxruntime-openvino; dnnl: oneDNN x86 builds; "
        "xnnpack / acl: arm64 builds that include them (the stock arm64 wheel has only cpu)",
        choices=("tensorrt", "cuda", "openvino", "dnnl", "xnnpack", "acl", "cpu"),
    )
    affinity_tau: float = opt(
        0.4,
        "MaskCut affinity threshold on patch cosine similarity (0.4 for DINOv2 final tokens, "
        "whose cosines within a frame are high; MaskCut's 0.15 is for DINO v1 keys)",
        min=-1.0,
        max=1.0,
    )
    max_objects: int = opt(
        3,
        "objects discovered per frame at most (accepted MaskCut components N; real pool "
        "frames hold up to 6 labelled props: 6 in the real-water settings, see "
        "affinity_tau_quantile)",
        min=1,
        max=20,
    )
    min_area_fraction: float = opt(
        0.0015,
        "masks smaller than this fraction of the image are dropped (0.0015 of "
        "640x480 = 460 px: one 14 px patch at 448x336 is 400 px, so 2 patches are needed)",
        min=0.0,
        max=1.0,
    )
    max_area_fraction: float = opt(
        0.5, "masks larger than this fraction of the image are dropped (background)", min=0.0, max=1.0
    )
    drop_border_masks: bool = opt(True, "drop masks touching the image border (object only partly seen)")
    border_fraction: float = opt(
        0.1,
        "a mask touching the border is dropped only if more than this fraction of its area "
        "lies within one patch of the border (0 = any contact drops it)",
        min=0.0,
        max=1.0,
    )
    duplicate_iou: float = opt(0.5, "a mask overlapping an earlier one above this IoU is a duplicate", min=0.0, max=1.0)
    embedding: str = opt(
        "pa",
        "per-object embedding: pa = mean of the mask's patch tokens (1x384), umap = 3x384 "
        "(needs the umap extra), crop = PA of the object's crop re-encoded alone (one forward per object). "
        "pa is the default by evidence: track re-identification ROC AUC on real pool frames, pairs >= 10 "
        "frames apart, held-out clips 2/11/12 of robosub_transdec (312 frames, 617 same-track / 25815 "
        "other pairs, default discovery): PA 0.81, crop 0.71 (crop +1 forward per object); earlier "
        "(every 8th frame) UMAP 0.37, chance 0.5, UMAP +1.1 s CPU per frame; crop does better on the "
        "simulator's objects",
        choices=("pa", "umap", "crop"),
    )
    rate_hz: float = opt(2.0, "frames processed per second at most (newest frame wins)", "Hz", min=0.05, max=60)
    features: str = opt(
        "tokens",
        "patch features the MaskCut affinity is built on: final tokens or last-block keys",
        choices=("tokens", "keys"),
    )
    centre_features: bool = opt(
        False,
        "subtract the frame's mean feature before the MaskCut cosine affinity (DINOv2 "
        "features share a large common component; without it tau must be near 0.9)",
    )
    min_eigenvalue: float = opt(
        0.25,
        "a cut whose second eigenvalue of D^-1/2 A D^-1/2 is below this found no cluster "
        "(the patch graph is nearly complete, the Fiedler vector is noise): its mask is dropped. "
        "Measured on the simulated Run 3 (80 masks vs the true masks): masks on an object have "
        "0.3-0.98 (43 of 45), background patches of floor and wall 0.02-0.19 (33 of 35)",
        min=-1.0,
        max=1.0,
    )
    max_span_fraction: float = opt(
        0.75,
        "masks whose bounding box spans more than this fraction of the image width or "
        "height are dropped: a band across the frame is structure (the floor/wall boundary, "
        "the far wall, a lane line), not a discrete object; an object that big is cut by the "
        "border anyway (1 = off)",
        min=0.0,
        max=1.0,
    )
    max_cuts: int = opt(
        6,
        "Normalized Cuts per frame at most (rejected masks, e.g. background, also use one; each "
        "cut is one 768-node ARPACK eigensolve at 448x336)",
        min=1,
        max=50,
    )
    saliency_prior: bool = opt(
        True, "use the model's saliency output (if it has one) to pick the foreground side of a cut"
    )
    min_saliency: float = opt(
        0.0, "masks whose mean saliency is below this are dropped (0 = off; needs a saliency model)", min=0.0, max=1.0
    )
    artefact_z: float = opt(
        6.0,
        "tokens whose residual norm is this many robust sigmas above the median are DINOv2 "
        "high-norm artefacts and get their neighbours' features (0 = off)",
        min=0.0,
    )
    crop_size: int = opt(
        224, "input size of the crop embedding's re-encoding (multiple of the patch size)", "px", min=56, max=1024
    )
    crop_margin: float = opt(
        0.15,
        "crop embedding: margin added around the bounding box on each side, fraction of its size",
        min=0.0,
        max=2.0,
    )
    umap_random_state: int = opt(42, "UMAP embedding random_state (fixed for repeatable embeddings)", min=0)
    affinity_tau_quantile: float = opt(
        0.0,
        "per-frame adaptive MaskCut threshold: tau = max(affinity_tau, this quantile "
        "of the frame's pairwise patch cosines) (0 = fixed affinity_tau). With the fixed tau "
        "on real pool frames most cuts split the frame into water/floor regions that hold "
        "the objects (tuning clips 1/5/8 of robosub_transdec: of 517 labelled boxes 198 were "
        "inside such a too-loose, no-cluster cut, 144 never cut, 71 found); 0.5 keeps the "
        "same share of strong edges in every frame, so cuts isolate props. Its extra "
        "background pieces are what min_colour_contrast and min_feature_contrast drop. "
        "Real-water settings (affinity_tau_quantile 0.5, max_objects 6, max_cuts 12, "
        "min_colour_contrast 8, min_feature_contrast 0.05; chosen on clips 1/5/8): "
        "robosub_transdec held-out clips 2/11/12 recall @0.3 0.34 -> 0.51, on a labelled "
        "box 64 % -> 38 %, re-ID AUC >= 10 frames 0.87 -> 0.81; simulator Run 3 on a true "
        "object 92 % -> 89 % (362 objects, 231 ranged, vs 286 / 153), and oasis eval --quick "
        "fails its map floors (precision 0.54, recall 0.58): off by default",
        min=0.0,
        max=0.999,
    )
    refine_masks: bool = opt(
        True,
        "refine each kept mask at pixel level with a colour graph cut (GrabCut) in a window "
        "around it (onboard/perception/refine.py): patch masks are 20 px squares at 448x336. "
        "Measured (oasis bench perception --dataset robosub_transdec, all 487 frames): recall at box "
        "IoU 0.5 0.17 -> 0.20, at 0.3 0.23 -> 0.24, on a labelled box 68 % -> 69 %, ~10 ms CPU per "
        "frame; oasis eval --quick (same recording): front end 94 % -> 93 % on a true object, map "
        "0.90 / 0.75 either way, +Semantics APE 0.30 -> 0.26 m",
    )
    refine_iterations: int = opt(3, "GrabCut iterations of the mask refinement", min=1, max=10)
    duplicate_cover: float = opt(
        0.5,
        "with refine_masks: a refined mask whose pixels lie more than this fraction in "
        "earlier objects' masks is a part of one of them and is dropped",
        min=0.0,
        max=1.0,
    )
    min_colour_contrast: float = opt(
        0.0,
        "masks whose mean colour differs from the ring one patch wide around them by "
        "less than this are dropped (a piece of water or floor has no colour of its own; 0 = "
        "off); distance in CIE Lab with lightness weighted by colour_contrast_lightness. "
        "Chosen with min_feature_contrast on tuning clips 1/5/8 of robosub_transdec and "
        "simulator Run 3 frames: kept components on a labelled box / on a true object, "
        "chroma only at 6 dropped 4 of 19 true simulator objects (their hue is the water's); "
        "with lightness 0.25 at 8 none (8 in the real-water settings, see affinity_tau_quantile)",
        "CIE Lab",
        min=0.0,
        max=100.0,
    )
    colour_contrast_lightness: float = opt(
        0.25,
        "weight of the lightness difference in the colour contrast of "
        "min_colour_contrast (0 = chroma a*b* only, 1 = full CIE Lab distance)",
        min=0.0,
        max=1.0,
    )
    min_feature_contrast: float = opt(
        0.0,
        "masks whose mean DINO token differs from the ring one patch wide around them by "
        "less than this (1 - cosine of the mean normalised tokens) are dropped: a piece of "
        "water or floor the cut split off is the same stuff as around it (0 = off). Tuning "
        "clips 1/5/8 (every 2nd frame): 0.03 / 0.05 / 0.08 give recall @0.3 0.21 / 0.20 / "
        "0.17 and on a labelled box 64 / 69 / 70 %; ~1 ms per component (0.05 in the real-water "
        "settings, see affinity_tau_quantile)",
        min=0.0,
        max=2.0,
    )
    rare_patch_neighbours: int = opt(
        0,
        "rare-patch proposals after the MaskCut cuts (0 = off): a patch whose cosine to its "
        "N-th most similar patch of the frame is low has few look-alikes (the water column, floor and "
        "surface have hundreds), so connected groups of such patches are small objects, offered to the "
        "same filters as the cuts (not the eigenvalue test) until max_objects. Why: oasis bench "
        "perception --diagnose on robosub_transdec tuning clips 1/5/8 (defaults, 517 boxes): 71 found, "
        "168 inside a too-large cut together with another prop, 168 with no cut there and the cut "
        "budget used up (props are 1-3 patches). Measured (all frames, 16 neighbours, rare_patch_z 4, "
        "else defaults; z 4-6 chosen on the tuning clips, equal within a box or two): tuning clips "
        "recall @0.3 0.14 -> 0.44, @0.5 0.10 -> 0.30, on a labelled box 82 % -> 59 %; held-out clips "
        "2/11/12 recall @0.3 0.34 -> 0.56, @0.5 0.31 -> 0.48, on a box 64 % -> 37 %, re-ID AUC >= 10 "
        "frames 0.87 -> 0.82; SUIM mask IoU 0.27 -> 0.28; cut stage CPU 63 -> 121 ms (tuning) / 64 "
        "-> 105 ms (held-out) per frame (more masks refined); simulator oasis eval --quick: 46 % of "
        "544 objects on a true object (defaults 93 %), map precision 0.13: fails. Off by default; "
        "see rare_patch_fallback",
        "patches",
        min=0,
        max=4096,
    )
    rare_patch_z: float = opt(
        3.0,
        "rare-patch proposals: a patch is rare this many robust sigmas (1.4826 MAD) above the frame's median rarity",
        min=0.0,
        max=50.0,
    )
    max_rare_proposals: int = opt(6, "rare-patch proposals offered to the filters per frame at most", min=0, max=50)
    rare_patch_fallback: bool = opt(
        False,
        "rare-patch proposals only in a frame where the cuts found no object (every cut rejected: "
        "typically a graph of look-alike patches, the eigenvalue test's no cluster). Measured as "
        "rare_patch_neighbours (all frames, 16 neighbours, z 4): tuning clips 1/5/8 recall @0.3 0.14 "
        "-> 0.39, @0.5 0.10 -> 0.26, on a box 82 % -> 60 %; held-out clips 2/11/12 recall @0.3 0.34 -> "
        "0.51, @0.5 0.31 -> 0.44, on a box 64 % -> 46 %, re-ID AUC >= 10 frames 0.87 -> 0.87; SUIM "
        "unchanged (0.27); cut stage CPU 63 -> 107 / 64 -> 86 ms per frame; simulator oasis eval "
        "--quick: 63 % of 351 objects on a true object (defaults 93 %), +Semantics APE 0.26 m vs "
        "odometry 0.37 m, map precision 0.53 < 0.8: fails. Off by default",
    )


@dataclass
class FusionConfig:
    max_skew_s: float = opt(0.15, "largest camera/sonar stamp difference that may be paired", "s", min=0.0, max=5.0)
    intensity_threshold: float = opt(0.35, "sonar return threshold tau, fraction of full scale", min=0.0, max=1.0)
    range_pick: str = opt(
        "contrast",
        "which return on the beam: the strongest (max) or the first above threshold, or "
        "(contrast) the one standing out most above the median of its range row across all beams: the "
        "seabed fills whole rows of a level sonar's image (one range per elevation, whatever the bearing) "
        "and often returns stronger than the object the camera sees, an object only a few beams",
        choices=("max", "first", "contrast"),
    )
    min_contrast: float = opt(
        0.05,
        "range_pick = contrast: a return must exceed its row's median by at least this, fraction of full scale",
        min=0.0,
        max=1.0,
    )
    seabed_check: bool = opt(
        True,
        "use the DVL altitude (dvl/velocity altitude_m): ranges that would put the object below "
        "the seabed are not considered (the camera cannot see there; such returns are the seabed "
        "behind the object, a wall or a multipath ghost)",
    )
    seabed_margin_m: float = opt(
        0.3,
        "how far below the DVL's seabed a point may still lie: seabed slope and relief, and the "
        "vehicle's roll/pitch (taken as level: 2 deg at 8 m is 0.3 m)",
        "m",
        min=0.0,
    )
    altitude_max_age_s: float = opt(
        2.0, "a DVL altitude older than this (bottom lock lost) is not used: no seabed check", "s", min=0.0
    )
    range_min_m: float = opt(0.5, "returns nearer than this are ignored (ringdown, vehicle)", "m", min=0.0)
    range_max_m: float = opt(20.0, "returns farther than this are ignored", "m", min=0.1)
    sigma_bearing_deg: float = opt(1.0, "1-sigma camera bearing noise", "deg", min=0.001)
    sigma_elevation_deg: float = opt(1.0, "1-sigma camera elevation noise", "deg", min=0.001)
    sigma_range_m: float = opt(0.10, "1-sigma sonar range noise", "m", min=0.001)
    ping_buffer_size: int = opt(16, "sonar pings kept for pairing (newest win)", min=1, max=1000)
    max_pending_frames: int = opt(
        8, "object frames held while waiting for a later ping; oldest resolved first", min=1, max=1000
    )
    check_vertical_aperture: bool = opt(
        True, "search returns only where the camera ray lies inside the sonar's vertical aperture"
    )
    default_vertical_aperture_deg: float = opt(
        20.0, "vertical aperture used when a ping does not state one", "deg", min=0.1, max=180.0
    )
    vertical_aperture_factor: float = opt(
        1.0,
        "check_vertical_aperture: returns are searched where the ray's elevation in the sonar frame lies within "
        "this times half the stated vertical aperture (1.0: the stated aperture, the default). The stated aperture "
        "is the beam pattern's -3 dB width: "
        "a target beyond its edge still echoes (the main lobe's skirt; 1.5 x the -3 dB half width of a Gaussian "
        "lobe is -7 dB one way), and the camera, not the sonar, fixes the elevation, so reading the range there "
        "is sound; intensity_threshold, the seabed check and the consensus over the mask reject what is only "
        "noise. Chosen from the beam pattern, not swept; measured with oasis eval --runs 1,3 --methods "
        "odometry,semantic-pa (M1200d, 12 deg; seeds 1 and 3), 1.0 -> 1.5: measurements 110 -> 158 (Run 1) and "
        "141 -> 196 (Run 3); objects ranged 7 -> 9 / 12 and 10 -> 10 / 12; +Semantics (PA) P/R 0.60/0.50 -> "
        "0.78/0.58 (Run 1) and 0.80/0.67 -> 0.75/0.75 (Run 3, held out); map-estimate APE 0.26 -> 0.27 and "
        "0.26 -> 0.25 m, sent APE 0.24 -> 0.23 and 0.30 -> 0.34 m (the applied correction, not the map, got worse "
        "on Run 3, to worse than the odometry's 0.33 m). 1.5 is not the default: two runs and one seed each, "
        "one of them worse where it matters to the autopilot, and beyond the -3 dB edge a return at the mask's "
        "bearing may come from something else inside the fan (the sonar cannot tell elevation)",
        min=0.1,
        max=5.0,
    )
    consensus_samples: int = opt(
        24,
        "range an object on this many rays through its mask (spread evenly over it) besides "
        "the centroid ray, and take the median range: one ray may catch the seabed or a wall "
        "behind the object or, through a net, its far side; the object's own pixels agree (0 = "
        "off: the centroid ray, then extent_samples when it misses the fan). Measured on the simulated Run 3 (M1200d, "
        "error of the fused point given the true pose, truth-labelled observations): 0 -> "
        "152 measurements, error rms 0.71 m, median 0.26 m, 23 % beyond 1 m (range error mean "
        "+0.34 m: the first ranged mask pixel of the extent fallback caught the seabed behind "
        "the object); 24 -> 124, rms 0.28 m, median 0.10 m, 2 % beyond 1 m; 12 -> 102, rms "
        "0.24 m",
        min=0,
        max=1000,
    )
    consensus_min_rays: int = opt(
        3, "consensus_samples: fewer rays with a return than this give no measurement", min=1, max=1000
    )
    consensus_max_spread_m: float = opt(
        0.5,
        "consensus_samples: a robust spread (1.4826 x median absolute deviation) of "
        "the rays' ranges above this gives no measurement (the rays disagree: not one "
        "object); the spread squared is added to the measurement's variance",
        "m",
        min=0.0,
        max=20.0,
    )
    extent_samples: int = opt(
        24,
        "when an object's centroid ray misses the sonar's fan (the M1200d's 12 deg vertical "
        "aperture misses half of what the camera sees), up to this many pixels of its mask, nearest "
        "the centroid first, are tried for a return; the range found is put on the centroid ray with "
        "the offset as extra uncertainty (0 = centroid only)",
        min=0,
        max=1000,
    )


@dataclass
class EkfConfig:
    mode: str = opt(
        "dvl",
        "dead-reckoning source: DVL velocity, or absolute position fixes (iLBL/USBL)",
        choices=("dvl", "absolute"),
    )
    gyro_noise_rps: float = opt(0.002, "gyro white noise density", "rad/s/sqrt(Hz)", min=0.0)
    accel_noise_mps2: float = opt(0.02, "accelerometer white noise density", "m/s^2/sqrt(Hz)", min=0.0)
    gyro_bias_walk: float = opt(1e-5, "gyro bias random walk", "rad/s^2/sqrt(Hz)", min=0.0)
    accel_bias_walk: float = opt(1e-4, "accelerometer bias random walk", "m/s^3/sqrt(Hz)", min=0.0)
    depth_sigma_m: float = opt(0.02, "depth measurement 1-sigma", "m", min=1e-4)
    attitude_sigma_deg: float = opt(1.0, "autopilot roll/pitch 1-sigma", "deg", min=0.01)
    heading_sigma_deg: float = opt(3.0, "autopilot heading 1-sigma", "deg", min=0.01)
    heading_bias_sigma_deg: float = opt(
        3.5,
        "1-sigma of the slowly varying error of the autopilot heading (compass: offset, "
        "magnetic disturbance of steel and rebar, DVL mounting yaw); a filter state, "
        "unobservable with the DVL alone, so position uncertainty grows with distance "
        "as it really does; estimated when absolute fixes arrive",
        "deg",
        min=0.0,
    )
    heading_bias_correlation_s: float = opt(
        200.0,
        "correlation time of that heading error (first-order Gauss-Markov): how long "
        "the compass stays off by the same amount; 0 = a constant error",
        "s",
        min=0.0,
        max=1e6,
    )
    dvl_max_fom_mps: float = opt(0.05, "DVL solutions with a figure of merit above this are rejected", "m/s", min=0.0)
    fix_sigma_m: float = opt(0.3, "absolute fix 1-sigma when the fix carries none", "m", min=0.001)
    fix_gate_confidence: float = opt(
        0.999,
        "absolute fixes whose Mahalanobis distance exceeds this chi-square(3) quantile are rejected as outliers",
        min=0.5,
        max=0.999999,
    )
    gate_confidence: float = opt(
        0.9999,
        "DVL and depth updates beyond this chi-square quantile of their innovation are rejected",
        min=0.5,
        max=0.999999,
    )
    max_consecutive_rejections: int = opt(
        5,
        "after this many gated-out updates in a row of one sensor the next is forced in "
        "(covariance inflated to cover it) so the filter cannot lock itself out",
        min=1,
        max=1000,
    )
    dvl_sigma_floor_mps: float = opt(
        0.003, "lower bound on the DVL velocity 1-sigma whatever the device reports", "m/s", min=0.0
    )
    smooth_position: bool = opt(
        True,
        "horizontal position changes only by integrating velocity (and by absolute fixes): DVL, "
        "attitude and depth updates do not move x, y, so the odometry never jumps (like a REP-105 "
        "odom frame), also when DVL lock returns; the covariance stays consistent (Joseph-form "
        "update with that gain). Off = the full EKF gain",
    )
    dvl_rate_smoothing_s: float = opt(
        0.05,
        "time constant of the low-passed gyro rate used for the DVL lever-arm term omega x r "
        "(its remaining noise is added to the DVL covariance)",
        "s",
        min=0.0,
        max=1.0,
    )
    use_heading: bool = opt(True, "fuse the autopilot heading (off: heading from the gyros only, it drifts)")
    max_euler_pitch_deg: float = opt(
        80.0,
        "attitude updates are skipped beyond this pitch (Euler roll/yaw singular at 90 deg)",
        "deg",
        min=10.0,
        max=89.0,
    )
    odometry_decimation: int = opt(2, "publish nav/odometry every N-th IMU step (1 = IMU rate)", min=1, max=100)
    imu_max_gap_s: float = opt(
        0.25,
        "IMU intervals longer than this are coasted (not integrated from one sample); a measurement "
        "this far ahead of the last IMU sample means the IMU is silent and the filter coasts to it",
        "s",
        min=0.005,
        max=10.0,
    )
    coast_accel_sigma_mps2: float = opt(
        0.5, "velocity random walk while coasting without IMU", "m/s^2/sqrt(Hz)", min=0.0
    )
    coast_rate_sigma_rps: float = opt(
        0.05, "attitude random walk while coasting without IMU", "rad/s/sqrt(Hz)", min=0.0
    )
    max_lag_s: float = opt(
        0.2,
        "measurements stamped this much before the filter time are stale and skipped (counted)",
        "s",
        min=0.0,
        max=10.0,
    )
    measurement_buffer: int = opt(
        64, "measurements held until the IMU reaches their stamp; oldest dropped (counted)", min=4, max=10000
    )
    sensor_timeout_s: float = opt(
        2.0, "a sensor silent (or rejected) this long makes the EKF report DEGRADED", "s", min=0.1
    )
    init_wait_s: float = opt(
        0.5,
        "without an attitude message, initialise roll/pitch from the accelerometer after this much IMU",
        "s",
        min=0.0,
        max=60.0,
    )
    init_velocity_sigma_mps: float = opt(0.5, "initial velocity 1-sigma", "m/s", min=1e-4)
    init_attitude_sigma_deg: float = opt(5.0, "initial roll/pitch 1-sigma", "deg", min=0.01)
    init_heading_sigma_deg: float = opt(
        10.0, "initial heading 1-sigma from an autopilot attitude (180 when none)", "deg", min=0.01
    )
    init_position_sigma_m: float = opt(
        1000.0, "initial horizontal position 1-sigma in absolute mode (before the first fix)", "m", min=0.01
    )
    init_depth_sigma_m: float = opt(10.0, "initial depth 1-sigma when no pressure has arrived yet", "m", min=0.01)
    init_gyro_bias_sigma_rps: float = opt(0.005, "initial gyro bias 1-sigma", "rad/s", min=1e-7)
    init_accel_bias_sigma_mps2: float = opt(0.1, "initial accelerometer bias 1-sigma", "m/s^2", min=1e-6)


@dataclass
class AssociationConfig:
    method: str = opt(
        "semantic",
        "data association (ablation switch)",
        choices=("odometry", "geometric", "uncertainty", "semantic", "oracle"),
    )
    cosine_min: float = opt(
        0.8,
        "minimum embedding cosine similarity s_min to a landmark. DINOv2 patch averages share a "
        "large common component, so the paper-like 0.6 hardly discriminates. Measured on the simulated "
        "Run 3 (PA, a measurement against the mean embedding of an object's other observations, as a "
        "landmark keeps it): 0.6 passes all same-object pairs and ~85 % of the others (the cause of wrong "
        "associations), 0.8 passes 98 % of same-object and 27 % of other-object pairs",
        min=-1.0,
        max=1.0,
    )
    uncertain_cosine_min: float = opt(
        0.8,
        "a measurement that fails the cosine test (cosine_min) but passes the "
        "Mahalanobis gate of a landmark it is at least this similar to is discarded as "
        "uncertain, not made a new landmark (appearance changes with view and light, and "
        "such re-observations can split one object into several landmarks); below it, it "
        "is another object next to the landmark. Off at cosine_min or above (the default): "
        "measured on the quick subset of Run 3 with the M1200d (backend-only, same front "
        "end), 0.6 lowered +Semantics recall from 0.50 to 0.25 and precision from 0.75 to "
        "0.60 (measurements of neighbouring objects discarded) and removed no duplicate",
        min=-1.0,
        max=1.0,
    )
    chi2_dof: int = opt(
        3, "degrees of freedom of the Mahalanobis gate (3 = the 3-D innovation; the paper states 6)", choices=(3, 6)
    )
    chi2_confidence: float = opt(0.95, "gate confidence (chi-square quantile)", min=0.5, max=0.99999)
    geometric_radius_m: float = opt(1.0, "nearest-neighbour radius of the geometric baseline", "m", min=0.01)
    promote_after: int = opt(
        3, "consistent observations before a tentative landmark becomes a landmark (k)", min=1, max=100
    )
    promote_min_baseline_m: float = opt(
        0.0,
        "a tentative landmark is promoted only once the vehicle positions it was observed "
        "from span at least this much (diagonal of their bounding box): multi-view "
        "consistency, so a phantom that persists while the vehicle holds station (a wrong "
        "range, a background patch) never becomes a landmark (0 = off)",
        "m",
        min=0.0,
    )
    merge_on_promotion: bool = opt(
        True,
        "a tentative landmark earning promotion is first tested as a whole against the confirmed landmarks with the "
        "method's own test (Mahalanobis gate on the position difference; the cosine of its mean embedding for "
        "semantic, the class for oracle) and, when one passes, its observations join that landmark instead of "
        "making a duplicate (Mahalanobis methods only; the Euclidean baselines keep their plain rule)",
    )
    object_min_separation_m: float = opt(
        0.5,
        "two distinct objects' centres are at least this far apart (about the half-sum of their sizes; the "
        "paper's objects are 0.3-2 m across, the simulated Runs 1-5 place them 1.3-3.1 m apart). A tentative "
        "landmark earning promotion that fails the appearance test of merge_on_promotion but passes the "
        "geometric gate of a confirmed landmark within this distance is the same object seen from another side "
        "(the same PA-embedded object from two views can have cosine 0.5-0.8) and joins it (semantic and oracle; "
        "0 = off)",
        "m",
        min=0.0,
        max=5.0,
    )
    new_landmark_confidence: float = opt(
        0.999,
        "a measurement failing every gate starts a new landmark only if it is also outside this "
        "(looser) chi-square quantile of every compatible landmark; between the two it is discarded",
        min=0.5,
        max=0.9999999,
    )
    tentative_max_age_s: float = opt(
        20.0, "a tentative landmark not re-observed for this long is discarded (a phantom)", "s", min=0.1
    )
    max_candidates: int = opt(
        8,
        "landmarks per measurement screened into the exact joint-marginal gate (nearest by block-diagonal d^2)",
        min=1,
        max=100,
    )
    group_cosine_min: float = opt(
        0.93,
        "landmarks whose embeddings have at least this cosine share a semantic group (map colour; "
        "connected components, so a low value chains everything into one group). Measured on the "
        "simulated Runs 3/4 (PA): different objects median 0.78, p90 0.88; at 0.93 the two round "
        "cages, the tires and the seaweed patches each form a group, at 0.85 all merge",
        min=-1.0,
        max=1.0,
    )


@dataclass
class MapperConfig:
    keyframe_interval_s: float = opt(1.0, "a keyframe at least this often", "s", min=0.01)
    keyframe_distance_m: float = opt(0.5, "a keyframe after this much travel", "m", min=0.01)
    robust_kernel: str = opt("huber", "robust kernel on landmark factors", choices=("none", "huber", "cauchy"))
    robust_k: float = opt(1.345, "robust kernel parameter (whitened units)", min=0.01)
    relinearize_threshold: float = opt(
        0.1, "iSAM2 relinearization threshold (tangent-space delta that triggers it)", min=1e-6
    )
    relinearize_skip: int = opt(
        10,
        "iSAM2 relinearize every N updates (10 = gtsam's default: p95 keyframe update ~2x "
        "lower than 1 with the same APE on `oasis bench mapper`)",
        min=1,
    )
    partial_relinearization_check: bool = opt(
        True,
        "iSAM2 checks the relinearization threshold only in the cliques an update "
        "touches (lowers the p95 keyframe update on `oasis bench mapper`, same APE)",
    )
    object_extent_sigma_m: float = opt(
        0.2,
        "isotropic 1-sigma added to every object measurement: the sonar return and the mask "
        "centroid are not one fixed point of an extended object (the paper's objects are "
        "0.3-2 m across, and a narrow sonar fan ranges whichever part it crosses; 0 = trust "
        "the fusion covariance). Measured on the quick subset of Run 3 with the M1200d "
        "(backend-only on two front ends of the same dive, made by two perception versions; "
        "+Semantics precision / recall): 0 -> 0.58 / 0.58 and 0.54 / 0.58 (objects split "
        "into duplicates and misplaced landmarks); 0.2 -> 0.80 / 0.67 and 0.70 / 0.58; 0.3 -> "
        "0.90 / 0.75 and 0.70 / 0.58; 0.4 -> 0.90 / 0.75 on both; APE 0.24-0.30 m throughout "
        "(odometry 0.37 m). That was with the centroid-ray range (error rms 0.71 m given the "
        "true pose). With fusion.consensus_samples the fusion covariance alone holds 97 % "
        "of the errors inside the 95 % gate on Run 3 and 93 % on the held-out Run 4; the "
        "smallest value reaching 95 % on both is 0.2 (Run 4: 0 -> 0.93, 0.1 -> 0.94, 0.2 "
        "-> 0.98, 0.4 -> 0.99). Full Runs 3 / 4, +Semantics (PA) APE and precision / "
        "recall: 0.4 -> 0.35 m 1.00 / 0.58, 0.36 m 0.90 / 0.75; 0.2 -> 0.33 m 0.89 / "
        "0.67, 0.30 m 0.90 / 0.75 (odometry 0.33, 0.55 m); +Uncertainty is worse than "
        "odometry at both (wrong-object merges without appearance)",
        "m",
        min=0.0,
        max=5.0,
    )
    depth_prior_sigma_m: float = opt(0.05, "unary depth factor 1-sigma at each keyframe", "m", min=1e-4)
    absolute_prior: str = opt(
        "auto",
        "with absolute odometry (position fixes and a compass: ekf.mode = absolute, the "
        "paper's Run 5) the EKF pose also enters as a prior on the keyframe, with its own "
        "covariance, at most once per keyframe_interval_s; without it the graph keeps only the "
        "relative motion of a fix-driven trajectory and forgets where the fixes put it: on the "
        "simulated Run 5 the first keyframe's prior is the EKF's pre-fix position (1-sigma 1000 m), "
        "every iSAM2 update was indeterminate and dropped its landmarks (1 landmark in 120 s; with "
        "the priors 3-5 and no failed update). auto = on in absolute mode",
        choices=("auto", "on", "off"),
    )
    roll_pitch_prior_sigma_deg: float = opt(2.0, "unary roll/pitch factor 1-sigma at each keyframe", "deg", min=0.01)
    corrected_rate_hz: float = opt(10.0, "corrected pose publish rate", "Hz", min=1.0, max=100)
    keyframe_min_interval_s: float = opt(
        0.2,
        "an object frame starts its own keyframe only this long after the last one; "
        "otherwise it is attached to the nearest keyframe by odometry composition",
        "s",
        min=0.0,
    )
    odometry_buffer_s: float = opt(
        60.0, "EKF odometry kept for interpolation; object frames older than this are dropped", "s", min=1.0
    )
    odometry_floor_sigma_m: float = opt(0.005, "lower bound on the between-keyframe translation 1-sigma", "m", min=1e-6)
    odometry_floor_fraction: float = opt(
        0.005, "lower bound on the between-keyframe translation 1-sigma per metre travelled", min=0.0
    )
    odometry_floor_sigma_deg: float = opt(0.05, "lower bound on the between-keyframe rotation 1-sigma", "deg", min=1e-5)
    map_min_interval_s: float = opt(0.5, "map/landmarks is published on change, at most this often", "s", min=0.0)
    min_landmarks_for_correction: int = opt(
        3,
        "the map's correction (nav/map_correction) is marked valid, and so can reach "
        "the position sent to the autopilot, only once the map holds this many "
        "(promoted) landmarks: fewer points do not fix the "
        "pose (one leaves the heading about it free, two a rotation about their line), and "
        "on the live demo the corrections of 1-2 landmark maps made the position worse than "
        "odometry; 0 = correct from the first landmark factor",
        min=0,
        max=1000,
    )
    landmark_factor_reject_confidence: float = opt(
        0.99999,
        "a landmark factor the updated estimate still leaves beyond this "
        "chi-square(3) quantile of its measurement covariance is removed from the "
        "graph with the next update (a wrong association or range past the gates; "
        "the robust kernel alone lets a look-alike confused frame after frame bend "
        "the map); 1 = keep every factor",
        min=0.5,
        max=1.0,
    )
    loop_closure_gap_s: float = opt(
        30.0, "re-observing a landmark unseen this long counts as a loop closure (extra iSAM2 iterations)", "s", min=0.0
    )
    loop_closure_iterations: int = opt(1, "extra iSAM2 update() iterations after a loop closure", min=0, max=20)
    smoother_window_s: float = opt(
        300.0,
        "fixed-lag smoothing: keyframe poses older than this behind the newest keyframe are "
        "marginalised into one linear summary factor on the oldest live pose and the landmarks "
        "(onboard/mapping/summary.py), so the live graph, the update cost and the memory stay bounded "
        "on long dives; landmarks are never marginalised (re-seeing one from an hour ago still "
        "corrects the live trajectory), older poses stay as estimated when they left; must exceed "
        "odometry_buffer_s (object frames older than the window are dropped, counted in "
        "frames_behind_window). Measured: `oasis bench mapper --keyframes 7200` p95 3.7 ms flat (13 ms at 5,000 keyframes "
        "unbounded); on the simulated Runs 3/4 (190 s / 390 s, so 300 s marginalises only Run 4's "
        "tail) the eval is unchanged, but windows of 90-150 s, which marginalise laps before they are "
        "revisited, made APE and map precision/recall worse (Run 4 +Uncertainty APE 0.36 -> 0.40-0.47 m): "
        "the summary is linearised once; 0 = keep every keyframe in the graph (unbounded)",
        "s",
        min=0.0,
        max=86400.0,
    )
    smoother_batch_keyframes: int = opt(
        100,
        "keyframes marginalised at once: each batch costs one batch rebuild of the live "
        "window (tens of ms), so larger batches make that rarer but let the graph grow by this "
        "many keyframes beyond the window",
        min=1,
        max=100000,
    )
    prior_map: str = opt(
        "",
        "start a new dive from this map file (`oasis map save`; onboard/mapping/prior_map.py): its landmarks "
        "enter the graph with their saved covariances; empty = the one `oasis map load` installed, if any",
    )
    prior_map_start_sigma_m: float = opt(
        3.0,
        "with a prior map: north/east 1-sigma of the first keyframe's prior (how far this "
        "dive's start may lie from where the map's frame puts it)",
        "m",
        min=0.01,
        max=1000.0,
    )
    prior_map_start_yaw_sigma_deg: float = opt(
        15.0, "with a prior map: heading 1-sigma of the first keyframe's prior", "deg", min=0.01, max=180.0
    )


@dataclass
class CorrectionConfig:
    max_translation_rate_mps: float = opt(
        0.05,
        "the applied map->odom correction moves toward the map's estimate by at most this "
        "much per second at the vehicle's position (what the autopilot sees on top of the "
        "odometry's own motion)",
        "m/s",
        min=0.001,
        max=5.0,
    )
    translation_per_metre: float = opt(
        0.01,
        "and by at most this much per metre the vehicle travels (plus hold_translation_rate_mps): "
        "a correction spread over the motion adds at most this to the drift per metre (RPE)",
        "m/m",
        min=0.0,
        max=1.0,
    )
    hold_translation_rate_mps: float = opt(
        0.005,
        "the rate at which the correction still converges while the vehicle holds "
        "station (what a position hold sees as a slow drift toward the map's position)",
        "m/s",
        min=0.0,
        max=5.0,
    )
    odometry_growth_factor: float = opt(
        0.0,
        "and by this many times the growth of the odometry's own 1-sigma (position, heading) "
        "over the step, so a fast-drifting odometry (a poor DVL) is followed faster. Off by "
        "default: with the EKF's covariance growth, 1 raised the sent RPE on the quick Run 3 "
        "from 1.3x to 1.6x the odometry's, 3 to 2x",
        min=0.0,
        max=100.0,
    )
    convergence_time_s: float = opt(
        20.0,
        "besides those budgets, the applied correction closes the part of the gap that the map's "
        "own uncertainty does not explain (beyond convergence_deadband_sigma of it) with this time "
        "constant, never faster than max_translation_rate_mps / max_yaw_rate_deg_s: a large, "
        "well-determined gap (the drift found when the map is first trusted, a loop closure) "
        "closes in about this long instead of over hundreds of metres, while a gap within the map's "
        "noise is followed only at the slow budgets. 0 = off (budgets only)",
        "s",
        min=0.0,
        max=3600.0,
    )
    convergence_distance_m: float = opt(
        0.0,
        "and, if larger, the part of the gap beyond the deadband closes over this distance travelled "
        "(a first-order convergence per metre: the correction is spread over the vehicle's own motion, "
        "where it costs least drift per metre). 0 = off",
        "m",
        min=0.0,
        max=10000.0,
    )
    convergence_deadband_m: float = opt(
        0.2,
        "the part of the gap within this distance closes only at the slow budgets: "
        "default ArduSub's VISO_POS_M_NSE, the least position noise EKF3 assumes for what it "
        "is sent (a gap below it is within the noise the autopilot already allows)",
        "m",
        min=0.0,
        max=100.0,
    )
    convergence_deadband_deg: float = opt(1.0, "the same for the heading gap", "deg", min=0.0, max=180.0)
    convergence_deadband_sigma: float = opt(
        1.0,
        "and within this many 1-sigma of the map's estimate (its keyframe "
        "covariance: root of the position trace, heading), if larger: a map that says it "
        "is uncertain is not chased (on the simulated Run 1, whose map correction jumps "
        "by 0.5 m at 1-2 m 1-sigma, 0 raised the sent RPE from 1.4x to 1.9x the "
        "odometry's for no APE gain)",
        min=0.0,
        max=100.0,
    )
    max_yaw_rate_deg_s: float = opt(
        0.5, "its heading moves by at most this much per second", "deg/s", min=0.001, max=90.0
    )
    filter_map_noise_m: float = opt(
        0.0,
        "the applied correction converges on a Kalman filter of the map's corrections (the map->odom "
        "offset at the vehicle) instead of the newest one; this is the filter's measurement 1-sigma "
        "for the position: how much the map's correction jitters from keyframe to keyframe (its "
        "marginal covariance is dominated by the unobservable global heading and cannot say). "
        "0 = no filter (the newest trusted estimate)",
        "m",
        min=0.0,
        max=100.0,
    )
    filter_map_noise_deg: float = opt(
        2.0, "the filter's measurement 1-sigma for the heading", "deg", min=0.01, max=180.0
    )
    filter_step_false_alarm_updates: float = opt(
        0.0,
        "the filter also tests its innovation sequence for a persistent step (a loop closure the map "
        "keeps saying): a two-sided CUSUM per axis (x, y, z, heading) of the innovations normalised by "
        "their predicted 1-sigma. This is the mean number of filter updates between false alarms while "
        "the map only jitters as filter_map_noise_m / _deg say (all 8 one-sided tests together); the "
        "alarm threshold follows from it (Siegmund's approximation of the CUSUM's run length). On an "
        "alarm the filter takes the newest estimate (its gain rises to one) and the applied correction "
        "closes the gap without the sigma deadband (convergence_deadband_sigma), still at most at the "
        "maximum rates, until it is within convergence_deadband_m / _deg; alternating flips cancel in "
        "the sums and keep the gain low. 0 = off (measured on the correction replay at 3600: no alarm on "
        "Runs 1-3 and 5; Run 4's sent APE over the map's +32 % -> +22.5 % as a detector only, still above "
        "+10 %: see onboard/mapping/correction.py)",
        "updates",
        min=0.0,
        max=1e9,
    )
    filter_as_target: bool = opt(
        True,
        "with the filter on, the applied correction converges on its estimate; False = on the newest "
        "trusted estimate as without the filter, the filter then only watches for persistent steps "
        "(filter_step_false_alarm_updates)",
    )
    filter_step_shift_sigma: float = opt(
        1.0,
        "the smallest persistent step the CUSUM is designed to detect quickly, in 1-sigma of the "
        "innovation (its reference value is half of it: a bias below that never accumulates)",
        "sigma",
        min=0.1,
        max=10.0,
    )
    filter_drift_m_per_sqrt_m: float = opt(
        0.05,
        "the filter's process noise: the odometry's position drift as a random walk per "
        "square root of the distance travelled (how fast the true offset can change)",
        "m/sqrt(m)",
        min=0.0,
        max=10.0,
    )
    filter_drift_m_per_sqrt_s: float = opt(
        0.005, "and per square root of time (drift while holding station)", "m/sqrt(s)", min=0.0, max=10.0
    )
    filter_drift_deg_per_sqrt_m: float = opt(
        0.3, "the odometry's heading drift per square root of the distance travelled", "deg/sqrt(m)", min=0.0, max=90.0
    )
    filter_drift_deg_per_sqrt_s: float = opt(0.02, "and per square root of time", "deg/sqrt(s)", min=0.0, max=90.0)
    yaw_per_metre_deg: float = opt(
        0.3,
        "and by at most this much per metre travelled (plus hold_yaw_rate_deg_s): a heading "
        "change bends the path, 1 deg per metre is 1.7 cm of drift per metre",
        "deg/m",
        min=0.0,
        max=90.0,
    )
    hold_yaw_rate_deg_s: float = opt(0.02, "heading convergence while holding station", "deg/s", min=0.0, max=90.0)
    reset_gap_m: float = opt(
        3.0,
        "a gap between the applied and the estimated correction larger than this (at the vehicle's "
        "position) is closed at once as a declared reset (MAVLink reset_counter += 1) instead of at the "
        "bounded rate",
        "m",
        min=0.1,
        max=1000.0,
    )
    reset_gap_deg: float = opt(20.0, "the same for the heading gap", "deg", min=1.0, max=180.0)
    reset_confirm_s: float = opt(
        20.0,
        "the gap must stay beyond those thresholds this long before it is a reset (meanwhile it "
        "closes at the bounded rate): a map that jumped for a few keyframes is not followed by a "
        "step",
        "s",
        min=0.0,
        max=3600.0,
    )
    reset_min_interval_s: float = opt(
        300.0,
        "at most one declared reset this often; a larger gap before then keeps closing at the bounded rate",
        "s",
        min=0.0,
        max=86400.0,
    )
    gate_enter_confidence: float = opt(
        0.999,
        "the map becomes trusted again (the applied correction follows it) when its pose "
        "lies within this chi-square(3) quantile of the odometry's and the map's position "
        "covariance (plus gate_floor_m)",
        min=0.5,
        max=1.0,
    )
    gate_leave_confidence: float = opt(
        0.99999,
        "the map stops being trusted (the applied correction is held, not dropped) when "
        "its pose lies beyond this quantile: above gate_enter_confidence (hysteresis); 1 = never",
        min=0.5,
        max=1.0,
    )
    gate_floor_m: float = opt(
        0.5,
        "isotropic 1-sigma added to the covariances in the gate's test (the EKF's covariance is small "
        "at the start of a dive and over-confident on long ones)",
        "m",
        min=0.0,
        max=100.0,
    )
    gate_min_dwell_s: float = opt(
        30.0,
        "after the gate left the map (holding), it trusts the map again only after this long, "
        "and only on an estimate within the enter quantile",
        "s",
        min=0.0,
        max=3600.0,
    )
    estimate_max_age_s: float = opt(
        30.0,
        "hold the applied correction when the map's newest estimate is older than this (mapper stopped or restarting)",
        "s",
        min=1.0,
        max=3600.0,
    )


@dataclass
class OutputConfig:
    enabled: bool = opt(True, "send the corrected position to ArduSub")
    rate_hz: float = opt(5.0, "VISION_POSITION_ESTIMATE rate", "Hz", min=1.0, max=50)
    message: str = opt(
        "auto",
        "external-navigation message (auto = ODOMETRY where the firmware has it)",
        choices=("auto", "vision_position_estimate", "odometry"),
    )
    max_age_s: float = opt(0.5, "never send a position older than this", "s", min=0.01)
    max_sigma_m: float = opt(5.0, "stop sending (and warn) when the position 1-sigma exceeds this", "m", min=0.01)
    send_velocity_delta: bool = opt(False, "also send body velocity as VISION_POSITION_DELTA at the DVL rate")
    set_origin: bool = opt(True, "send SET_GPS_GLOBAL_ORIGIN at start when the vehicle has no origin")
    origin_lat_deg: float = opt(0.0, "origin latitude for SET_GPS_GLOBAL_ORIGIN", "deg", min=-90, max=90)
    origin_lon_deg: float = opt(0.0, "origin longitude for SET_GPS_GLOBAL_ORIGIN", "deg", min=-180, max=180)
    origin_alt_m: float = opt(0.0, "origin altitude (AMSL) for SET_GPS_GLOBAL_ORIGIN", "m", min=-1000, max=10000)
    vis_verr_min_mps: float = opt(
        0.1, "the vehicle's EK3_VIS_VERR_MIN (VISION_POSITION_DELTA confidence is mapped through it)", "m/s", min=0.0
    )
    vis_verr_max_mps: float = opt(0.9, "the vehicle's EK3_VIS_VERR_MAX", "m/s", min=0.01)


@dataclass
class EvalConfig:
    match_radius_m: float = opt(
        1.0,
        "map precision/recall: an estimated landmark matches a ground-truth object within this distance",
        "m",
        min=0.01,
    )
    radii_m: list[float] = opt([0.25, 0.5, 0.75, 1.0, 1.5, 2.0, 3.0], "radii of the precision/recall curve", "m")
    misplaced_radius_m: float = opt(
        3.0, "an unmatched landmark with an object this near is 'misplaced' (else a false positive)", "m", min=0.01
    )
    planar: bool = opt(False, "match landmarks by horizontal (north, east) distance only")
    include_tentative: bool = opt(False, "count tentative (not yet promoted) landmarks as part of the map")
    sync: str = opt(
        "interpolate",
        "trajectory association: interpolate the ground truth at estimate stamps, or nearest stamp",
        choices=("interpolate", "nearest"),
    )
    max_time_diff_s: float = opt(
        0.05, "largest stamp difference (nearest) or ground-truth gap (interpolate) for associating poses", "s", min=0.0
    )
    align: str = opt(
        "se3",
        "trajectory alignment before APE: Umeyama SE(3) without scale, first-pose origin, or none",
        choices=("se3", "origin", "none"),
    )
    rpe_delta_m: float = opt(1.0, "RPE segment length, along the ground-truth path", "m", min=0.01)
    gate_flip_flop_s: float = opt(
        60.0,
        "the correction's consistency gate leaving the map and trusting it again within this "
        "long counts as a flip-flop (scored by oasis eval and oasis bench demo)",
        "s",
        min=0.0,
    )
    truth_label_min_iou: float = opt(
        0.3,
        "simulated runs: a discovered mask takes the class of the true mask it overlaps "
        "at least this much (the closed-set oracle's labels)",
        min=0.0,
        max=1.0,
    )


@dataclass
class VisualOdometryConfig:
    """The feature-based visual baseline (onboard/nav/visual_odometry.py): monocular ORB visual odometry
    whose translation is scaled by the metres travelled between frames (DVL, or smoothed position fixes)."""

    features: int = opt(1500, "ORB keypoints detected per frame (cv2.ORB.create nfeatures)", min=50, max=20000)
    scale_factor: float = opt(1.2, "ORB image pyramid scale step between levels", min=1.05, max=2.0)
    levels: int = opt(8, "ORB image pyramid levels", min=1, max=16)
    fast_threshold: int = opt(
        7,
        "FAST corner threshold of the ORB detector (grey levels, 8-bit); 7 is ORB-SLAM's "
        "fallback threshold for low-contrast image cells (OpenCV's default 20 finds almost no "
        "corners in turbid water)",
        min=1,
        max=100,
    )
    clahe_clip: float = opt(
        0.0,
        "contrast-limited histogram equalisation (cv2.createCLAHE clipLimit, 8x8 tiles) of the "
        "grey image before detection, common in underwater VO for low-contrast water; 0 = off "
        "(ORB-SLAM's behaviour)",
        min=0.0,
        max=40.0,
    )
    ratio: float = opt(
        0.8, "Lowe ratio test: the best Hamming match must be below this fraction of the second best", min=0.1, max=1.0
    )
    cross_check: bool = opt(True, "keep only mutual best matches (frame 1 -> 2 and 2 -> 1 agree)")
    ransac_threshold_px: float = opt(
        1.0,
        "RANSAC inlier threshold of the essential matrix: Sampson distance in "
        "pixels (converted to normalised coordinates with the focal length)",
        "px",
        min=0.05,
        max=20.0,
    )
    ransac_confidence: float = opt(0.999, "RANSAC confidence of the essential-matrix fit", min=0.5, max=0.999999)
    robust_fit: str = opt(
        "usac_accurate",
        "robust estimator of the essential matrix (cv2.findEssentialMat method): "
        "usac_accurate (RANSAC with local optimisation of the inlier set), ransac (plain; with a "
        "0.1-0.2 m baseline at 2-5 m it returns a model many degrees off the true translation "
        "direction that merely counts as many inliers), usac_magsac or lmeds",
        choices=("usac_accurate", "ransac", "usac_magsac", "lmeds"),
    )
    min_inliers: int = opt(
        30,
        "a frame pair with fewer essential-matrix inliers passing the cheirality check "
        "(recoverPose) is not tracked: tracking is declared lost and re-initialised on the next "
        "frame (30 is ORB-SLAM's test on the inlier matches of its local map)",
        min=5,
        max=5000,
    )
    min_matches: int = opt(
        30,
        "fewer ratio-test / cross-checked matches than this between a frame pair: lost, without "
        "fitting an essential matrix (below min_inliers the pair cannot pass anyway)",
        min=5,
        max=5000,
    )
    max_rotation_rate_dps: float = opt(
        45.0,
        "a frame-to-frame rotation faster than this is rejected as a wrong fit (lost): a BlueROV2 turns far slower",
        "deg/s",
        min=1.0,
        max=720.0,
    )
    min_baseline_m: float = opt(
        0.03,
        "metres travelled between frames below which the translation direction is not "
        "observable: the pose is held and the reference frame kept",
        "m",
        min=0.0,
        max=5.0,
    )
    scale_source: str = opt(
        "auto",
        "metres travelled between frames: dvl (|velocity| integrated over the frame "
        "interval), fix (distance between the smoothed absolute fixes at the two frames), auto "
        "(dvl when the recording has DVL velocities, else fix)",
        choices=("auto", "dvl", "fix"),
    )
    fix_window_s: float = opt(
        6.0,
        "scale from fixes: positions at a frame time from a straight-line least-squares fit "
        "of the fixes within +- half this window (a 1 Hz fix with 0.15 m noise is noisier than "
        "the 0.1-0.2 m travelled between 2 Hz frames)",
        "s",
        min=0.5,
        max=60.0,
    )
    max_scale_gap_s: float = opt(
        2.0,
        "a frame interval whose scale samples (DVL or fixes) are further apart than this has no scale: lost",
        "s",
        min=0.1,
        max=60.0,
    )


@dataclass
class RunConfig:
    drivers: list[str] = opt(
        ["oculus", "dvl", "camera", "ardusub"],
        "drivers `oasis run` starts (names of `oasis driver NAME`); [] against `oasis replay`, "
        "which publishes the sensor streams instead",
    )
    components: list[str] = opt(
        ["perception", "fusion", "ekf", "mapper", "correction", "autopilot_output"],
        "processing components `oasis run` starts (names in onboard/service/registry.py)",
    )
    colocate: list[str] = opt(
        ["ardusub+autopilot_output"],
        "units that share one process, '+'-joined; every other unit gets a process of its own. "
        "The ArduSub driver and the MAVLink output share one MAVLink connection, so they must stay together",
    )
    extra_components: list[str] = opt(
        [], "more components as NAME=module:factory, factory(config) -> Component (plugins, tests)"
    )
    bus: str = opt(
        "router",
        "router: the supervisor hosts the Zenoh router on [zenoh] listen and every worker process is "
        "its client; external: every process uses [zenoh] as configured (e.g. clients of BlueOS' zenohd)",
        choices=("router", "external"),
    )
    statustext: bool = opt(
        True, "send STATUSTEXT to the pilot when a sensor or component degrades and when it recovers"
    )
    clock: str = opt(
        "wall",
        "run clock of the workers: wall (live), or replay (follow the clock `oasis replay` publishes, "
        "so ticks and staleness checks run on recording time)",
        choices=("wall", "replay"),
    )
    health_timeout_s: float = opt(5.0, "a running unit whose health stops for this long is restarted", "s", min=0.5)
    startup_timeout_s: float = opt(
        60.0, "a unit that has not published health this long after its start is restarted", "s", min=1.0
    )
    stop_timeout_s: float = opt(5.0, "time a worker gets to exit after SIGTERM before SIGKILL", "s", min=0.1)
    restart_backoff_s: float = opt(
        1.0, "delay before the first restart; doubles on every consecutive failure", "s", min=0.0
    )
    restart_backoff_max_s: float = opt(30.0, "longest delay between restarts", "s", min=0.0)
    stable_after_s: float = opt(
        60.0, "a unit healthy this long since its start has its restart backoff reset", "s", min=1.0
    )
    tick_hz: float = opt(
        10.0, "rate of `tick` calls on components that have one (and no tick_hz of their own)", "Hz", min=0.1, max=1000
    )
    queue_size: int = opt(
        32, "input queue of each component; the oldest message is dropped (and counted) when full", min=1, max=100000
    )
    queue_sizes: list[str] = opt(
        ["perception=2"],
        "per-component input queues, NAME=N, overriding queue_size. A component "
        "slower than its input (perception: seconds per frame) keeps only the newest messages, "
        "so its latency stays one message instead of a whole queue",
    )
    nice: list[str] = opt(
        ["perception=10"],
        "per-unit CPU niceness, NAME=N (0..19; a worker process takes the highest of "
        "its units): perception's ONNX inference yields the CPU to the navigation path and to "
        "mavlink-router. Only raises niceness, which needs no privilege",
    )
    persist: bool = opt(
        True,
        "the EKF, the mapper and the MAVLink output checkpoint their state under state_dir and a "
        "restarted worker (or stack) resumes it within the same dive (onboard/state.py)",
    )
    state_dir: str = opt(
        "",
        "directory of the dive identity and the checkpoints; empty = $STATE_DIRECTORY (systemd "
        "StateDirectory=oasis: /var/lib/oasis on the vehicle), else ~/.local/state/oasis",
    )
    checkpoint_interval_s: float = opt(
        2.0,
        "a component checkpoints its state at most this often (a kill -9 loses at most this much)",
        "s",
        min=0.1,
        max=600.0,
    )
    resume_max_age_s: float = opt(
        30.0,
        "a checkpoint (and a dive) older than this is not resumed: the worker starts fresh and says why",
        "s",
        min=1.0,
        max=86400.0,
    )


@dataclass
class MonitorConfig:
    mode: str = opt(
        "client",
        "topside Zenoh mode: client dials the vehicle's endpoint; peer also works on the tether LAN",
        choices=("client", "peer"),
    )
    connect: list[str] = opt(
        ["tcp/192.168.2.2:7448"], "vehicle endpoints the topside dials (the vehicle's [zenoh] listen)"
    )
    listen: list[str] = opt(["tcp/127.0.0.1:0"], "where a peer-mode monitor listens (ignored in client mode)")
    refresh_hz: float = opt(2.0, "dashboard redraws per second", "Hz", min=0.1, max=30)
    stale_after_s: float = opt(3.0, "a stream or component silent this long is shown stale", "s", min=0.1)
    foxglove_host: str = opt("127.0.0.1", "interface the Foxglove WebSocket server binds (0.0.0.0 for every interface)")
    foxglove_port: int = opt(8765, "Foxglove WebSocket port", min=0, max=65535)
    trajectory_points: int = opt(
        20000, "most poses kept per trajectory in the Foxglove view (older ones thinned)", min=100, max=1000000
    )


@dataclass
class RangefinderConfig:
    distance_sensor: str = opt(
        "auto",
        "send the DVL altitude to ArduSub as DISTANCE_SENSOR (shown in QGroundControl/Cockpit; "
        "needs RNGFND1_TYPE = 10): on, off, or auto = on unless the Water Linked DVL extension "
        "answers at wl_extension_url (it sends its own)",
        choices=("auto", "on", "off"),
    )
    rate_hz: float = opt(
        5.0, "most DISTANCE_SENSOR messages per second (one per valid DVL altitude, thinned)", "Hz", min=0.1, max=50
    )
    min_distance_m: float = opt(
        0.05, "altitudes at or below this are not sent (no bottom lock); also the message's min_distance", "m", min=0.0
    )
    max_distance_m: float = opt(
        50.0, "the message's max_distance (A50: 50 m); larger altitudes are not sent", "m", min=0.1, max=655
    )
    wl_extension_url: str = opt(
        "http://127.0.0.1:9001/register_service",
        "where the BlueOS Water Linked DVL extension answers (checked once at start in auto mode)",
    )


@dataclass
class Ros2Config:
    enabled: bool = opt(
        False,
        "publish every bus stream the rmw_zenoh way too (ROS 2 key, attachment, liveliness), so ROS 2 "
        "nodes on rmw_zenoh_cpp see them: `oasis run` then starts the unit `ros2`",
    )
    domain_id: int = opt(0, "ROS_DOMAIN_ID of the publication", min=0, max=232)
    namespace: str = opt("", "ROS namespace of the topics (/<namespace>/<stream>); empty = the vehicle id")
    node_name: str = opt("oasis", "the ROS node name the streams appear under (ros2 node list)")
    exclude: list[str] = opt(["sim/*"], "streams (glob patterns) not published to ROS 2")
    map_frame: str = opt("map_ned", "frame id for OASIS's world frame where the map defines it (REP-105 map; NED)")
    odom_frame: str = opt("odom_ned", "frame id for the world frame of the odometry (nav/odometry: REP-105 odom; NED)")
    body_frame: str = opt("base_link_frd", "frame id for OASIS's body frame (FRD)")
    tf_rate_hz: float = opt(
        10.0, "most /tf messages per second for map->odom (the correction) and odom->body", "Hz", min=0.1, max=100
    )


@dataclass
class WebConfig:
    enabled: bool = opt(False, "serve the vehicle's web page (BlueOS sidebar): `oasis run` then starts the unit `web`")
    host: str = opt(
        "0.0.0.0",
        "interface the web page binds; BlueOS finds pages only on 0.0.0.0. The page is read-only: "
        "it changes nothing on the vehicle",
    )
    port: int = opt(9050, "web page TCP port (0 = any free port)", min=0, max=65535)
    update_hz: float = opt(2.0, "server-sent-event updates per second to each open page", "Hz", min=0.1, max=20)
    max_clients: int = opt(8, "most pages open at once (more get HTTP 503); each costs one thread", min=1, max=100)
    trajectory_points: int = opt(
        4000, "most poses kept per trajectory on the map (older ones thinned)", min=100, max=100000
    )
    camera: bool = opt(True, "show the latest camera frame (camera/image) with the objects perception discovered in it")
    foxglove_url: str = opt(
        "", "link target of 'Open in Foxglove'; empty: the Foxglove app on ws://<this host>:<monitor.foxglove_port>"
    )


@dataclass
class RecordConfig:
    fsync_interval_s: float = opt(
        1.0,
        "`oasis record` closes its chunk, flushes and fsyncs this often: a kill -9 or a "
        "power cut loses at most this much of a recording",
        "s",
        min=0.05,
        max=60,
    )


@dataclass
class OasisConfig:
    """The whole configuration. Sections map one-to-one to TOML tables."""

    vehicle: VehicleConfig = section(VehicleConfig, "identity")
    zenoh: ZenohConfig = section(ZenohConfig, "the bus (Eclipse Zenoh session)")
    frames: FramesConfig = section(FramesConfig, "extrinsics, parent_T_child")
    camera: CameraConfig = section(CameraConfig, "camera driver and intrinsics")
    sonar: SonarConfig = section(SonarConfig, "Oculus multibeam sonar driver")
    dvl: DvlConfig = section(DvlConfig, "DVL driver")
    autopilot: AutopilotConfig = section(AutopilotConfig, "ArduSub MAVLink link")
    water: WaterConfig = section(WaterConfig, "water properties for depth")
    perception: PerceptionConfig = section(PerceptionConfig, "DINO segmenter, MaskCut discovery, embeddings")
    fusion: FusionConfig = section(FusionConfig, "opti-acoustic fusion (camera bearing + sonar range)")
    ekf: EkfConfig = section(EkfConfig, "odometry EKF")
    association: AssociationConfig = section(AssociationConfig, "data association gates")
    mapper: MapperConfig = section(MapperConfig, "iSAM2 mapper")
    correction: CorrectionConfig = section(
        CorrectionConfig, "the applied map->odom correction: what reaches the autopilot"
    )
    output: OutputConfig = section(OutputConfig, "corrected position to ArduSub")
    eval: EvalConfig = section(EvalConfig, "evaluation against ground truth (oasis eval, oasis demo)")
    vo: VisualOdometryConfig = section(
        VisualOdometryConfig, "feature-based visual odometry baseline (ORB, oasis eval method orb-vo)"
    )
    run: RunConfig = section(RunConfig, "the onboard stack of `oasis run`: units, processes, supervision")
    monitor: MonitorConfig = section(MonitorConfig, "topside `oasis monitor`: vehicle endpoint, dashboard, Foxglove")
    record: RecordConfig = section(RecordConfig, "recordings (`oasis record`)")
    rangefinder: RangefinderConfig = section(RangefinderConfig, "DVL altitude to ArduSub as DISTANCE_SENSOR")
    ros2: Ros2Config = section(Ros2Config, "ROS 2 visibility: the bus streams on rmw_zenoh keys")
    web: WebConfig = section(WebConfig, "the vehicle's web page (BlueOS extension page): health, output, map, camera")


# --- loading and validation -------------------------------------------------------------------


def describe_type(tp: Any, meta: dict) -> str:
    """The expected form of a schema field, as error messages and ``oasis config show`` state it."""
    if meta.get("choices"):
        listed = ", ".join(repr(c) for c in meta["choices"])
        return f"a list of {listed}" if typing.get_origin(tp) is list else "one of " + listed
    base = {str: "a string", int: "an integer", float: "a number", bool: "true or false"}.get(tp)
    if base is None and typing.get_origin(tp) is list:
        inner = typing.get_args(tp)[0]
        n = meta.get("length")
        noun = {str: "strings", int: "integers", float: "numbers", bool: "booleans"}.get(inner, "tables")
        base = f"a list of {n} {noun}" if n else f"a list of {noun}"
    base = base or str(tp)
    lo, hi = meta.get("min"), meta.get("max")
    if lo is not None and hi is not None:
        base += f" in [{lo}, {hi}]"
    elif lo is not None:
        base += f" >= {lo}"
    elif hi is not None:
        base += f" <= {hi}"
    if meta.get("unit"):
        base += f" ({meta['unit']})"
    return base


def coerce_value(
    key: str, value: Any, tp: Any, meta: dict, *, error: type[ValueError] = ConfigError, noun: str = "config"
) -> Any:
    """``value`` checked against a schema field (type, finiteness, choices, bounds, list length).

    Raises ``error`` naming the ``noun`` key, the value and the expected form; shared by the
    OASIS config and the simulator's scenario files (``onboard/harness/sim/scenario.py``).
    """

    def bad() -> ValueError:
        return error(f"{noun} key '{key}': got {value!r}, expected {describe_type(tp, meta)}")

    if tp is bool:
        if not isinstance(value, bool):
            raise bad()
        out: Any = value
    elif tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise bad()
        out = value
    elif tp is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
            raise bad()
        out = float(value)
    elif tp is str:
        if not isinstance(value, str):
            raise bad()
        out = value
    elif typing.get_origin(tp) is list:
        if not isinstance(value, list):
            raise bad()
        inner = typing.get_args(tp)[0]
        inner_meta = {"choices": meta.get("choices")}  # a list field's choices apply to each element
        out = [coerce_value(f"{key}[{i}]", v, inner, inner_meta, error=error, noun=noun) for i, v in enumerate(value)]
        if meta.get("length") is not None and len(out) != meta["length"]:
            raise bad()
    else:  # pragma: no cover - schema error
        raise TypeError(f"unsupported {noun} type {tp} at {key}")
    if meta.get("choices") and not isinstance(out, list) and out not in meta["choices"]:
        raise bad()
    if isinstance(out, (int, float)) and not isinstance(out, bool):
        if meta.get("min") is not None and out < meta["min"]:
            raise bad()
        if meta.get("max") is not None and out > meta["max"]:
            raise bad()
    return out


def _fields(cls: type) -> dict[str, tuple[dataclasses.Field, Any]]:
    hints = typing.get_type_hints(cls)
    return {f.name: (f, hints[f.name]) for f in dataclasses.fields(cls)}


def _build(cls: type, data: Any, prefix: str) -> Any:
    if not isinstance(data, dict):
        raise ConfigError(f"config key '{prefix or '<root>'}': expected a table, got {data!r}")
    known = _fields(cls)
    for name in data:
        if name not in known:
            where = f"{prefix}.{name}" if prefix else name
            options = ", ".join(known)
            raise ConfigError(f"unknown config key '{where}'; known keys here: {options}")
    values = {}
    for name, (f, tp) in known.items():
        key = f"{prefix}.{name}" if prefix else name
        if isinstance(tp, type) and dataclasses.is_dataclass(tp):
            default = f.default_factory() if f.default_factory is not dataclasses.MISSING else tp()
            merged = _merge(asdict(default), data.get(name, {}), key)
            values[name] = _build(tp, merged, key)
        elif name in data:
            values[name] = coerce_value(key, data[name], tp, dict(f.metadata))
    return cls(**values)


def _merge(base: dict, override: Any, key: str) -> dict:
    if not isinstance(override, dict):
        raise ConfigError(f"config key '{key}': expected a table, got {override!r}")
    out = dict(base)
    for k, v in override.items():
        if isinstance(v, dict) and isinstance(out.get(k), dict):
            out[k] = _merge(out[k], v, f"{key}.{k}")
        else:
            out[k] = v
    return out


def asdict(cfg: Any) -> dict:
    """The configuration as plain nested dicts (TOML-shaped)."""
    return dataclasses.asdict(cfg)


def from_dict(data: dict) -> OasisConfig:
    """Validate a TOML-shaped dict into an :class:`OasisConfig` (missing keys take defaults)."""
    return _build(OasisConfig, data, "")


def parse_override(text: str) -> tuple[list[str], Any]:
    """Parse ``section.key=value`` (value in TOML syntax, bare words taken as strings)."""
    if "=" not in text:
        raise ConfigError(f"override {text!r}: expected section.key=value")
    key, raw = text.split("=", 1)
    path = [p for p in key.strip().split(".") if p]
    if not path:
        raise ConfigError(f"override {text!r}: empty key")
    try:
        value = tomllib.loads(f"v = {raw.strip()}")["v"]
    except tomllib.TOMLDecodeError:
        value = raw.strip()
    return path, value


def apply_overrides(data: dict, overrides: list[str]) -> dict:
    out = _merge({}, data, "")
    for text in overrides:
        path, value = parse_override(text)
        node = out
        for part in path[:-1]:
            node = node.setdefault(part, {})
            if not isinstance(node, dict):
                raise ConfigError(f"override {text!r}: {part} is not a table")
        node[path[-1]] = value
    return out


def read_toml(path: str | os.PathLike) -> dict:
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except OSError as exc:
        raise ConfigError(f"cannot read config file {p}: {exc.strerror or exc}") from None
    except UnicodeDecodeError as exc:  # found by `oasis bench fuzz`: a binary file was a traceback
        raise ConfigError(f"config file {p} is not UTF-8 text (byte {exc.start}): {exc.reason}") from None
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"config file {p} is not valid TOML: {exc}") from None


def resolve_path(path: str | os.PathLike | None) -> Path | None:
    """The config file to use: the explicit one, else $OASIS_CONFIG, else /etc/oasis/oasis.toml if present."""
    if path:
        return Path(path)
    env = os.environ.get(CONFIG_ENV)
    if env:
        return Path(env)
    if DEFAULT_CONFIG_PATH.is_file():
        return DEFAULT_CONFIG_PATH
    return None


def load(path: str | os.PathLike | None = None, overrides: list[str] | None = None) -> OasisConfig:
    """Load and validate the effective configuration (defaults <- file <- overrides)."""
    chosen = resolve_path(path)
    data = read_toml(chosen) if chosen else {}
    if overrides:
        data = apply_overrides(data, overrides)
    try:
        return from_dict(data)
    except ConfigError as exc:
        where = f" (in {chosen})" if chosen else ""
        raise ConfigError(f"{exc}{where}") from None


# --- printing ---------------------------------------------------------------------------------


def toml_value(v: Any) -> str:
    """A scalar or list in TOML syntax."""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, float)):
        return repr(v)
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(v, list):
        return "[" + ", ".join(toml_value(x) for x in v) + "]"
    raise TypeError(v)


def to_toml(cfg: Any, *, comments: bool = True) -> str:
    """Render a configuration as TOML, with each key's doc, unit and allowed values as comments."""
    lines: list[str] = []

    def emit(obj: Any, prefix: str, doc: str) -> None:
        scalars: list[tuple[str, Any, Any]] = []
        tables: list[tuple[str, Any, Any]] = []
        for name, (f, tp) in _fields(type(obj)).items():
            (tables if dataclasses.is_dataclass(tp) else scalars).append((name, f, tp))
        if prefix:
            if lines:
                lines.append("")
            lines.append(f"[{prefix}]" + (f"  # {doc}" if comments and doc else ""))
        for name, f, tp in scalars:
            meta = dict(f.metadata)
            if comments:
                lines.append(f"# {meta.get('doc', '')}; {describe_type(tp, meta)}")
            lines.append(f"{name} = {toml_value(getattr(obj, name))}")
        for name, f, _tp in tables:
            emit(getattr(obj, name), f"{prefix}.{name}" if prefix else name, f.metadata.get("doc", ""))

    emit(cfg, "", "")
    return "\n".join(lines) + "\n"


def describe_keys(cls: type = OasisConfig, prefix: str = "") -> list[tuple[str, str, str, str]]:
    """(key, default, unit, doc) for every leaf key, for documentation."""
    out = []
    default = cls()
    for name, (f, tp) in _fields(cls).items():
        key = f"{prefix}.{name}" if prefix else name
        if dataclasses.is_dataclass(tp):
            sub = getattr(default, name)
            for k, d, u, doc in describe_keys(type(sub), key):
                out.append((k, d, u, doc))
        else:
            meta = dict(f.metadata)
            out.append((key, toml_value(getattr(default, name)), meta.get("unit", ""), meta.get("doc", "")))
    return out
