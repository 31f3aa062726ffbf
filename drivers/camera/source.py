"""What ``camera.source`` names, and how OpenCV opens it.

| source | kind | OpenCV backend |
|---|---|---|
| ``0``, ``/dev/video2`` | device (V4L2; the camera must not be held by mavlink-camera-manager) | CAP_V4L2 |
| ``dive.mp4`` (any existing file but ``.sdp``) | file, played at its own frame rate, looped | CAP_FFMPEG |
| ``bluerov.sdp`` | RTP/H.264 on UDP (BlueOS streams to udp 5600; FFmpeg needs the SDP, docs/protocols.md 4.2) | CAP_FFMPEG |
| ``rtsp://192.168.2.2:8554/video_0`` | RTSP (over TCP) | CAP_FFMPEG |
| ``http://host:port/stream.mjpg`` | MJPEG over HTTP (multipart/x-mixed-replace) | CAP_FFMPEG |
| ``udpsrc ... ! appsink`` (contains ``!``) | GStreamer pipeline; needs a distribution OpenCV built with GStreamer | CAP_GSTREAMER |

A minimal SDP for the BlueOS stream is written by :func:`write_sdp`
(``m=video 5600 RTP/AVP 96`` + ``a=rtpmap:96 H264/90000``). FFmpeg refuses to read UDP/RTP from
an SDP file unless ``protocol_whitelist`` allows it; the options go through the
``OPENCV_FFMPEG_CAPTURE_OPTIONS`` environment variable (``key;value|key;value``), set here right
before opening.
"""

from __future__ import annotations

import os
import tempfile
from dataclasses import dataclass
from pathlib import Path

import cv2

FFMPEG_OPTIONS_ENV = "OPENCV_FFMPEG_CAPTURE_OPTIONS"
_FFMPEG_OPTIONS = {
    "sdp": "protocol_whitelist;file,udp,rtp|fflags;nobuffer|flags;low_delay",
    "rtsp": "rtsp_transport;tcp|fflags;nobuffer|flags;low_delay",
    "http": "fflags;nobuffer",
    "file": "",
}


class SourceError(RuntimeError):
    """The source could not be opened (absent device, unreachable stream, unreadable file)."""


@dataclass(frozen=True)
class CameraSource:
    kind: str  # "device", "file", "sdp", "rtsp", "http", "gstreamer"
    target: str | int

    @property
    def live(self) -> bool:
        """Frames arrive in real time (everything but a file)."""
        return self.kind != "file"

    def __str__(self) -> str:
        """A URL already names its scheme; devices, files and pipelines get their kind as a prefix."""
        if self.kind in ("rtsp", "http"):
            return str(self.target)
        return f"{self.kind}:{self.target}"


def parse_source(text: str) -> CameraSource:
    """Classify a ``camera.source`` string (see the module table)."""
    s = text.strip()
    if not s:
        raise SourceError("camera.source is empty: set a device index, file, SDP file or stream URL")
    if s.isdigit():
        return CameraSource("device", int(s))
    if s.startswith("/dev/video"):
        return CameraSource("device", s)
    if "!" in s:
        return CameraSource("gstreamer", s)
    low = s.lower()
    if low.startswith(("rtsp://", "rtsps://")):
        return CameraSource("rtsp", s)
    if low.startswith(("http://", "https://")):
        return CameraSource("http", s)
    if low.endswith(".sdp"):
        return CameraSource("sdp", s)
    return CameraSource("file", s)


def write_sdp(
    path: str | os.PathLike,
    port: int = 5600,
    payload: int = 96,
    address: str = "0.0.0.0",
    sources: list[str] | None = None,
) -> Path:
    """Write the SDP description of an RTP/H.264 stream arriving on UDP ``port`` (BlueOS default 5600),
    accepting packets only from ``sources`` when given (see :func:`with_source_filter`)."""
    text = "\n".join(
        [
            "v=0",
            f"o=- 0 0 IN IP4 {address}",
            "s=BlueROV2 camera",
            f"c=IN IP4 {address}",
            "t=0 0",
            f"m=video {port} RTP/AVP {payload}",
            f"a=rtpmap:{payload} H264/90000",
            "",
        ]
    )
    if sources:
        text = with_source_filter(text, sources)
    p = Path(path)
    p.write_text(text, encoding="ascii")
    return p


def with_source_filter(sdp: str, sources: list[str]) -> str:
    """``sdp`` with an RFC 4570 ``a=source-filter: incl`` for ``sources`` in every media section.

    FFmpeg binds every interface for a unicast SDP (it has no option to bind one), but it drops RTP
    packets whose sender is not in a source filter: so only the configured senders (the camera
    manager on the vehicle itself) can feed the decoder, not any host on the tether. Filters the
    file already has are replaced.
    """
    lines = [ln for ln in sdp.splitlines() if not ln.startswith("a=source-filter:")]
    conn = next((ln.split()[-1] for ln in lines if ln.startswith("c=IN IP4")), "*")
    out: list[str] = []
    for ln in lines:
        out.append(ln)
        if ln.startswith("m="):
            out.append(f"a=source-filter: incl IN IP4 {conn} {' '.join(sources)}")
    return "\n".join(out).rstrip("\n") + "\n"


def pinned_sdp(source: CameraSource, sources: list[str]) -> CameraSource:
    """An SDP source whose senders are limited to ``sources`` (a filtered copy in the temporary directory)."""
    original = Path(str(source.target))
    if source.kind != "sdp" or not sources or not original.is_file():
        return source
    text = original.read_text(encoding="utf-8", errors="replace")
    fd, name = tempfile.mkstemp(prefix=f"oasis-{original.stem}-", suffix=".sdp")
    with os.fdopen(fd, "w", encoding="utf-8") as f:
        f.write(with_source_filter(text, sources))
    return CameraSource("sdp", name)


def open_capture(source: CameraSource, *, timeout_s: float, width: int = 0, height: int = 0) -> cv2.VideoCapture:
    """An opened ``cv2.VideoCapture`` for ``source``; raises SourceError when it does not open.

    Open and read timeouts are ``timeout_s`` for the FFmpeg backend, so a vanished stream makes
    ``read()`` fail instead of blocking the capture thread for FFmpeg's default 30 s.
    """
    ms = int(timeout_s * 1000)
    params = [cv2.CAP_PROP_OPEN_TIMEOUT_MSEC, ms, cv2.CAP_PROP_READ_TIMEOUT_MSEC, ms]
    if source.kind == "device":
        cap = cv2.VideoCapture(source.target, cv2.CAP_V4L2)
        if cap.isOpened():
            if width and height:  # ask for the calibrated size; the device keeps its own frame rate
                cap.set(cv2.CAP_PROP_FRAME_WIDTH, width)
                cap.set(cv2.CAP_PROP_FRAME_HEIGHT, height)
            cap.set(cv2.CAP_PROP_BUFFERSIZE, 1)  # newest frame, not a queue of stale ones
    elif source.kind == "gstreamer":
        cap = cv2.VideoCapture(str(source.target), cv2.CAP_GSTREAMER)
    else:
        if source.kind in ("file", "sdp") and not Path(str(source.target)).is_file():
            raise SourceError(f"{source}: no such file")
        options = _FFMPEG_OPTIONS.get(source.kind, "")
        # OpenCV reads the FFmpeg options from the environment at open time only: set them for
        # this open and restore the caller's environment afterwards.
        previous = os.environ.get(FFMPEG_OPTIONS_ENV)
        if options:
            os.environ[FFMPEG_OPTIONS_ENV] = options
        else:
            os.environ.pop(FFMPEG_OPTIONS_ENV, None)
        try:
            cap = cv2.VideoCapture(str(source.target), cv2.CAP_FFMPEG, params)
        finally:
            if previous is None:
                os.environ.pop(FFMPEG_OPTIONS_ENV, None)
            else:
                os.environ[FFMPEG_OPTIONS_ENV] = previous
    if not cap.isOpened():
        cap.release()
        raise SourceError(f"{source}: OpenCV could not open it")
    return cap
