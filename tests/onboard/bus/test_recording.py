"""MCAP recordings: bit-identical payloads, ROS 2 schemas that third-party readers decode."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory

from onboard.bus import types as t
from onboard.bus.recording import RecordingReader, RecordingWriter

from .sample_messages import sample


def _messages(rng: np.random.Generator) -> list[tuple[str, object]]:
    out = []
    for i in range(20):
        ping = sample("oasis_msgs/msg/SonarPing", rng)
        ping.header = t.header(1_000_000_000 + i * 100_000_000, "sonar")
        out.append(("sonar/ping", ping))
        health = sample("oasis_msgs/msg/Health", rng)
        health.header = t.header(1_000_000_000 + i * 100_000_000 + 50_000_000)
        out.append(("health/mapper", health))
    return out


def test_write_then_read_is_bit_identical(tmp_path: Path) -> None:
    rng = np.random.default_rng(1)
    written = _messages(rng)
    path = tmp_path / "dive.mcap"
    with RecordingWriter(path, vehicle="rov7", metadata={"scenario": "run3"}) as w:
        for name, msg in written:
            w.write(name, msg)
    with RecordingReader(path) as r:
        assert r.streams() == {
            "sonar/ping": ("oasis_msgs/msg/SonarPing", 20),
            "health/mapper": ("oasis_msgs/msg/Health", 20),
        }
        meta = r.metadata()
        assert meta["oasis"]["vehicle"] == "rov7" and meta["scenario"]["value"] == "run3"
        got = list(r.messages())
    assert [m.stream for m in got] == [n for n, _ in written]
    assert [m.payload for m in got] == [t.encode(m) for _, m in written]
    assert got[0].log_time_ns == 1_000_000_000


def test_third_party_decoder_reads_custom_types(tmp_path: Path) -> None:
    path = tmp_path / "dive.mcap"
    with RecordingWriter(path) as w:
        for name, msg in _messages(np.random.default_rng(2)):
            w.write(name, msg)
    with open(path, "rb") as f:
        decoded = list(make_reader(f, decoder_factories=[DecoderFactory()]).iter_decoded_messages())
    assert len(decoded) == 40
    assert {d.channel.topic for d in decoded} == {"/sonar/ping", "/health/mapper"}
    assert all(d.channel.message_encoding == "cdr" and d.schema.encoding == "ros2msg" for d in decoded)


def test_wrong_type_for_stream_is_refused(tmp_path: Path) -> None:
    with RecordingWriter(tmp_path / "x.mcap") as w:
        with pytest.raises(TypeError):
            w.write("sonar/ping", sample("oasis_msgs/msg/Health"))
        with pytest.raises(KeyError):
            w.write_raw("no/such/stream", b"", 0)
