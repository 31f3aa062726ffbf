"""The SDP / RTP-over-UDP path (how BlueOS streams the camera, docs/protocols.md 4.2), end to end.

The PyPI OpenCV has no H.264 encoder, so the test streams MPEG-4 Part 2 instead: frames written
with cv2.VideoWriter('mp4v'), cut at VOP start codes and sent as RTP (RFC 3016, payload type
96, 90 kHz clock, marker on each frame's last packet) to a UDP port described by an SDP file.
The receive side is exactly the H.264 one: FFmpeg reads the SDP, which only works with the
``protocol_whitelist`` option the driver sets.
"""

from __future__ import annotations

import socket
import struct
import threading
import time

import cv2
import numpy as np
import pytest

from drivers.camera.driver import CameraDriver
from onboard.clock import WallClock
from onboard.config import CameraConfig, OasisConfig
from tests.drivers.camera.test_driver import Collector, wait_until

VOP = b"\x00\x00\x01\xb6"


def _mpeg4_elementary_stream(tmp_path, box=(0, 0, 255)) -> tuple[bytes, list[bytes]]:
    path = tmp_path / f"clip{box[0]}_{box[1]}_{box[2]}.mp4"
    w = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), 25.0, (320, 240))
    if not w.isOpened():
        pytest.skip("OpenCV has no MPEG-4 encoder here")
    for i in range(50):
        f = np.zeros((240, 320, 3), np.uint8)
        f[:, :] = (40 + i) % 255
        f[100:140, 100:200] = box
        w.write(f)
    w.release()
    data = path.read_bytes()
    # the decoder configuration (VOS/VO/VOL headers) sits in the mp4 'esds' box as the
    # DecoderSpecificInfo: a length byte, then the headers starting with a start code
    vos = data.find(b"\x00\x00\x01\xb0")
    if vos < 0:
        pytest.skip("no MPEG-4 decoder configuration found in the written file")
    config = data[vos : vos + data[vos - 1]]
    starts = []
    i = data.find(VOP)
    while i >= 0:
        starts.append(i)
        i = data.find(VOP, i + 4)
    moov = data.find(b"moov", starts[-1])
    end = moov - 4 if moov > starts[-1] else len(data)
    frames = [data[s : starts[k + 1] if k + 1 < len(starts) else end] for k, s in enumerate(starts)]
    return config, frames


class RtpSender:
    def __init__(self, port: int, config: bytes, frames: list[bytes], source: str = "") -> None:
        self.port, self.config, self.frames, self.source = port, config, frames, source
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self._loop, daemon=True)
        self.thread.start()

    def _loop(self) -> None:
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        if self.source:
            s.bind((self.source, 0))  # another sender address on loopback (127.0.0.0/8)
        seq = k = 0
        while not self.stop.is_set():
            frame = self.frames[k % len(self.frames)]
            if k % len(self.frames) == 0:
                frame = self.config + frame  # VOL header in band at every loop start
            ts = (k * 3600) & 0xFFFFFFFF  # 90 kHz / 25 fps
            for off in range(0, len(frame), 1200):
                last = off + 1200 >= len(frame)
                hdr = struct.pack("!BBHII", 0x80, (0x80 if last else 0) | 96, seq & 0xFFFF, ts, 0x0A5A0A5A)
                s.sendto(hdr + frame[off : off + 1200], ("127.0.0.1", self.port))
                seq += 1
            k += 1
            time.sleep(0.04)
        s.close()


def test_camera_from_sdp_rtp_stream(tmp_path) -> None:
    config, frames = _mpeg4_elementary_stream(tmp_path)
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    sdp = tmp_path / "camera.sdp"
    sdp.write_text(
        "\n".join(
            [
                "v=0",
                "o=- 0 0 IN IP4 127.0.0.1",
                "s=test",
                "c=IN IP4 127.0.0.1",
                "t=0 0",
                f"m=video {port} RTP/AVP 96",
                "a=rtpmap:96 MP4V-ES/90000",
                f"a=fmtp:96 profile-level-id=1; config={config.hex()}",
                "",
            ]
        )
    )
    sender = RtpSender(port, config, frames)
    out = Collector()
    cam = CameraDriver(
        OasisConfig(camera=CameraConfig(source=str(sdp), rate_hz=10.0, timeout_s=8.0)), out, WallClock()
    ).start()
    try:
        assert wait_until(lambda: len(out.get("camera/image")) >= 5, 40.0), cam.counters
    finally:
        cam.stop()
        sender.stop.set()
        sender.thread.join(2.0)
    img = cv2.imdecode(np.asarray(out.get("camera/image")[-1].data), cv2.IMREAD_COLOR)
    assert img.shape == (480, 640, 3)
    b, g, r = img[240, 300]  # the red box, scaled x2
    assert r > 180 and g < 80 and b < 80


def test_sdp_source_accepts_only_the_configured_senders(tmp_path) -> None:
    """FFmpeg binds every interface for a unicast SDP; camera.rtp_sources makes it drop other senders' packets.

    The configured sender (127.0.0.1) streams a red box, an intruder (127.0.0.2) a blue one to the same port:
    every published frame shows the red box.
    """
    config, frames = _mpeg4_elementary_stream(tmp_path)
    _config2, intruder_frames = _mpeg4_elementary_stream(tmp_path, box=(255, 0, 0))
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    sdp = tmp_path / "camera.sdp"
    sdp.write_text(
        "\n".join(
            [
                "v=0",
                "o=- 0 0 IN IP4 127.0.0.1",
                "s=test",
                "c=IN IP4 127.0.0.1",
                "t=0 0",
                f"m=video {port} RTP/AVP 96",
                "a=rtpmap:96 MP4V-ES/90000",
                f"a=fmtp:96 profile-level-id=1; config={config.hex()}",
                "",
            ]
        )
    )
    intruder = RtpSender(port, config, intruder_frames, source="127.0.0.2")
    sender = RtpSender(port, config, frames, source="127.0.0.1")
    out = Collector()
    cam = CameraDriver(
        OasisConfig(camera=CameraConfig(source=str(sdp), rate_hz=10.0, timeout_s=8.0, rtp_sources=["127.0.0.1"])),
        out,
        WallClock(),
    ).start()
    try:
        assert wait_until(lambda: len(out.get("camera/image")) >= 5, 40.0), cam.counters
    finally:
        cam.stop()
        for x in (sender, intruder):
            x.stop.set()
            x.thread.join(2.0)
    boxes = [cv2.imdecode(np.asarray(m.data), cv2.IMREAD_COLOR)[240, 300].astype(int) for m in out.get("camera/image")]
    # decoding may start on a frame that is no keyframe (a washed-out box), but never shows the intruder's blue
    assert not any(b > 150 and b > r + 60 for b, _g, r in boxes), boxes
    b, _g, r = boxes[-1]
    assert r > 180 and b < 80, boxes
    assert sdp.read_text().count("source-filter") == 0  # the user's file is left as it was


def test_write_sdp_carries_the_source_filter(tmp_path) -> None:
    from drivers.camera.source import with_source_filter, write_sdp

    text = write_sdp(tmp_path / "c.sdp", sources=["127.0.0.1", "192.168.2.2"]).read_text()
    assert "a=source-filter: incl IN IP4 0.0.0.0 127.0.0.1 192.168.2.2" in text.splitlines()
    again = with_source_filter(text, ["10.0.0.1"])
    assert again.count("a=source-filter:") == 1 and "10.0.0.1" in again
