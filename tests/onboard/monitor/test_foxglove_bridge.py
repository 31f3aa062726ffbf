"""`oasis monitor --foxglove`: a websocket client speaking foxglove.sdk.v1 gets the advertised
channels and their messages, fed from a live replay on the bus. Protobuf payloads are decoded
with the schemas the server advertised; CDR pass-through payloads with the OASIS typestore."""

from __future__ import annotations

import asyncio
import base64
import json
import struct
import threading
import time

import cv2
import numpy as np
import pytest
import websockets
from google.protobuf import descriptor_pb2, descriptor_pool, message_factory

from onboard.bus import types as m
from onboard.config import OasisConfig
from onboard.monitor.app import MonitorApp
from onboard.monitor.foxglove_bridge import GROUP_COLORS, VIZ_TOPICS, covariance_ellipsoid
from onboard.frames import rot_from_quat

pytestmark = pytest.mark.slow

WANTED = [
    "/viz/landmarks",
    "/tf",
    "/viz/sonar_fan",
    "/viz/masks",
    "/viz/camera_overlay",
    "/viz/trajectory",
    "/viz/pose_corrected",
    "/health/ekf",
    "/camera/image",
]


def protobuf_class(channel: dict):
    fds = descriptor_pb2.FileDescriptorSet.FromString(base64.b64decode(channel["schema"]))
    pool = descriptor_pool.DescriptorPool()
    for f in fds.file:
        pool.Add(f)
    return message_factory.GetMessageClass(pool.FindMessageTypeByName(channel["schemaName"]))


async def session(port: int, seconds: float) -> tuple[str, dict, dict[str, list[bytes]]]:
    async with websockets.connect(f"ws://127.0.0.1:{port}", subprotocols=["foxglove.sdk.v1"], max_size=None) as ws:
        channels: dict[str, dict] = {}
        info: dict = {}
        deadline = time.monotonic() + 10
        while time.monotonic() < deadline and not set(WANTED) <= set(channels):
            msg = json.loads(await asyncio.wait_for(ws.recv(), 5))
            if msg["op"] == "serverInfo":
                info = msg
            elif msg["op"] == "advertise":
                channels.update({c["topic"]: c for c in msg["channels"]})
        missing = set(WANTED) - set(channels)
        assert not missing, f"not advertised: {missing}"
        subs: dict[int, str] = {}

        async def subscribe(topics: list[str]) -> None:
            first = max(subs, default=0) + 1
            new = {first + i: t for i, t in enumerate(topics)}
            subs.update(new)
            await ws.send(
                json.dumps(
                    {
                        "op": "subscribe",
                        "subscriptions": [{"id": i, "channelId": channels[t]["id"]} for i, t in new.items()],
                    }
                )
            )

        await subscribe(WANTED)
        got: dict[str, list[bytes]] = {t: [] for t in WANTED}
        start = time.monotonic()
        retried = False
        while time.monotonic() < start + 25 and (time.monotonic() < start + seconds or not all(got.values())):
            if not retried and time.monotonic() > start + 8 and not all(got.values()):
                # as a client would: a channel the SDK advertised while it was still registering it
                # ("attempted to subscribe to unknown channel" in the server log) is subscribed again
                retried = True
                await subscribe([t for t in WANTED if not got[t]])
            try:
                frame = await asyncio.wait_for(ws.recv(), 1.0)
            except TimeoutError:
                continue
            if isinstance(frame, bytes) and frame[0] == 0x01:  # MessageData
                sub_id, _log_time = struct.unpack_from("<IQ", frame, 1)
                got[subs[sub_id]].append(frame[13:])
            elif isinstance(frame, str):
                msg = json.loads(frame)
                if msg.get("op") == "advertise":  # (re-)advertised channels replace the old ids
                    channels.update({c["topic"]: c for c in msg["channels"]})
        return ws.subprotocol, {"info": info, "channels": channels}, got


def test_a_foxglove_sdk_v1_client_receives_every_view(vehicle):
    cfg = OasisConfig()
    app = MonitorApp(
        cfg, connect=[f"tcp/127.0.0.1:{vehicle.port}"], foxglove=True, foxglove_host="127.0.0.1", foxglove_port=0
    ).start()
    stop = threading.Event()
    ticker = threading.Thread(target=lambda: [app.poll() for _ in iter(lambda: stop.wait(0.3), True)], daemon=True)
    ticker.start()
    try:
        proto, meta, got = asyncio.run(session(app.bridge.port, 4.0))
    finally:
        stop.set()
        ticker.join(2)
        app.close()
    assert proto == "foxglove.sdk.v1"
    assert meta["info"]["name"] == "oasis (bluerov2)"
    ch = meta["channels"]
    assert set(VIZ_TOPICS) <= set(ch)
    assert ch["/health/ekf"]["encoding"] == "cdr" and ch["/health/ekf"]["schemaName"] == "oasis_msgs/msg/Health"
    assert ch["/viz/landmarks"]["schemaName"] == "foxglove.SceneUpdate"
    for topic in WANTED:
        assert got[topic], f"no message on {topic}"

    # landmarks: all old entities deleted, then one entity per landmark, coloured by semantic group
    SceneUpdate = protobuf_class(ch["/viz/landmarks"])
    upd = SceneUpdate.FromString(got["/viz/landmarks"][-1])
    assert upd.deletions[0].type == 1  # ALL
    ids = [e.id for e in upd.entities]
    assert ids[:2] == ["landmark/1", "landmark/2"] and len(ids) >= 2
    first = upd.entities[0]
    assert first.frame_id == "world"
    r, g, b = GROUP_COLORS[0]
    assert first.spheres[1].color.r == pytest.approx(r) and first.spheres[1].color.b == pytest.approx(b)
    assert first.texts[0].text == "L1 g0 n=3"
    size = first.spheres[0].size  # 2-sigma diameters of the covariance diag(0.04, 0.03, 0.02) m^2
    assert (size.x, size.y, size.z) == pytest.approx(tuple(4 * np.sqrt([0.02, 0.03, 0.04])), rel=1e-6)
    assert (first.spheres[0].pose.position.x, first.spheres[0].pose.position.z) == pytest.approx((6.0, 9.5))

    # frame tree: map -> world (ENU over NED), world -> body, body -> sensors
    FrameTransforms = protobuf_class(ch["/tf"])
    pairs = {
        (t.parent_frame_id, t.child_frame_id) for raw in got["/tf"] for t in FrameTransforms.FromString(raw).transforms
    }
    assert {("map", "world"), ("world", "body"), ("body", "camera"), ("body", "sonar"), ("body", "dvl")} <= pairs

    # trajectories, images, annotations
    traj = protobuf_class(ch["/viz/trajectory"]).FromString(got["/viz/trajectory"][-1])
    kinds = {e.id: len(e.lines[0].points) for e in traj.entities}
    assert kinds.get("trajectory/corrected", 0) >= 2 and kinds.get("trajectory/odometry", 0) >= 2
    img = protobuf_class(ch["/viz/sonar_fan"]).FromString(got["/viz/sonar_fan"][-1])
    fan = cv2.imdecode(np.frombuffer(img.data, np.uint8), cv2.IMREAD_COLOR)
    assert img.format == "jpeg" and fan.shape[0] == 400 and img.frame_id == "sonar"
    over = protobuf_class(ch["/viz/camera_overlay"]).FromString(got["/viz/camera_overlay"][-1])
    assert cv2.imdecode(np.frombuffer(over.data, np.uint8), cv2.IMREAD_COLOR).shape == (480, 640, 3)
    ann = protobuf_class(ch["/viz/masks"]).FromString(got["/viz/masks"][-1])
    assert len(ann.points) == 2 and all(p.type == 2 for p in ann.points)  # LINE_LOOP outlines
    xs = [pt.x for pt in ann.points[1].points]
    assert min(xs) == pytest.approx(400, abs=4) and max(xs) == pytest.approx(520, abs=4)  # the 2nd object's ellipse
    assert ann.texts[0].text == "#0 0.80"

    # CDR pass-through: the bus payload, unchanged
    h = m.decode(got["/health/ekf"][-1], "oasis_msgs/msg/Health")
    assert h.component == "ekf"


def test_a_client_offering_only_the_old_subprotocol_is_refused(vehicle):
    app = MonitorApp(OasisConfig(), connect=[f"tcp/127.0.0.1:{vehicle.port}"], foxglove=True, foxglove_port=0).start()

    async def old_client() -> None:
        async with websockets.connect(f"ws://127.0.0.1:{app.bridge.port}", subprotocols=["foxglove.websocket.v1"]):
            pass

    try:
        with pytest.raises(websockets.exceptions.InvalidStatus):
            asyncio.run(old_client())
    finally:
        app.close()


def test_covariance_ellipsoid_axes_and_orientation():
    cov = np.diag([4.0, 1.0, 0.25])  # sigma 2, 1, 0.5 m along x, y, z
    axes, q = covariance_ellipsoid(cov, k=2.0)
    R = rot_from_quat(q)
    # eigh sorts ascending: the axes are z, y, x; the rotation maps the ellipsoid axes onto them
    assert axes == pytest.approx((2.0, 4.0, 8.0))
    assert abs(R[:, 2] @ np.array([1.0, 0, 0])) == pytest.approx(1.0)
    assert np.linalg.det(R) == pytest.approx(1.0)
