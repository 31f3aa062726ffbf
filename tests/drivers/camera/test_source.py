"""camera.source classification and the SDP file for the BlueOS RTP stream."""

from __future__ import annotations

import pytest

from drivers.camera.source import CameraSource, SourceError, open_capture, parse_source, write_sdp


@pytest.mark.parametrize(
    "text, kind, target",
    [
        ("0", "device", 0),
        ("/dev/video2", "device", "/dev/video2"),
        ("rtsp://192.168.2.2:8554/video_0", "rtsp", "rtsp://192.168.2.2:8554/video_0"),
        ("http://127.0.0.1:8080/stream.mjpg", "http", "http://127.0.0.1:8080/stream.mjpg"),
        ("/tmp/bluerov.sdp", "sdp", "/tmp/bluerov.sdp"),
        ("dive.mp4", "file", "dive.mp4"),
        (
            "udpsrc port=5600 ! rtph264depay ! avdec_h264 ! appsink",
            "gstreamer",
            "udpsrc port=5600 ! rtph264depay ! avdec_h264 ! appsink",
        ),
    ],
)
def test_parse_source(text: str, kind: str, target: object) -> None:
    s = parse_source(text)
    assert (s.kind, s.target) == (kind, target)
    assert s.live == (kind != "file")


@pytest.mark.parametrize(
    "text, shown",
    [
        ("http://127.0.0.1:8080/stream.mjpg", "http://127.0.0.1:8080/stream.mjpg"),  # a URL names its own scheme
        ("rtsp://192.168.2.2:8554/video_0", "rtsp://192.168.2.2:8554/video_0"),
        ("0", "device:0"),
        ("/tmp/bluerov.sdp", "sdp:/tmp/bluerov.sdp"),
    ],
)
def test_source_as_shown_in_status(text: str, shown: str) -> None:
    assert str(parse_source(text)) == shown


def test_empty_source_is_a_clear_error() -> None:
    with pytest.raises(SourceError, match="camera.source is empty"):
        parse_source("  ")


def test_sdp_describes_rtp_h264_on_5600(tmp_path) -> None:
    text = write_sdp(tmp_path / "cam.sdp").read_text()
    assert "m=video 5600 RTP/AVP 96" in text and "a=rtpmap:96 H264/90000" in text


def test_missing_file_raises_source_error(tmp_path) -> None:
    with pytest.raises(SourceError, match="no such file"):
        open_capture(CameraSource("file", str(tmp_path / "absent.mp4")), timeout_s=1.0)
