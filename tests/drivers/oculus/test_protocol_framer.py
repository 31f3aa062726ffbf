"""OculusFramer over the real capture: whole, in random chunks, with garbage and hostile headers."""

from __future__ import annotations

import struct
from pathlib import Path

import numpy as np
import pytest

from drivers.oculus import protocol as P

from . import wire


@pytest.fixture(scope="module")
def capture(shared_data: Path) -> list[bytes]:
    return wire.capture_messages(shared_data)


def _feed_chunked(framer: P.OculusFramer, data: bytes, rng: np.random.Generator, max_chunk: int) -> list[P.Frame]:
    frames = []
    pos = 0
    t = 0
    while pos < len(data):
        n = int(rng.integers(1, max_chunk + 1))
        frames += framer.feed(data[pos : pos + n], t)
        pos += n
        t += 1
    return frames


def _accounted(framer: P.OculusFramer, frames: list[P.Frame]) -> bool:
    c = framer.counters
    return c.bytes_in == sum(len(f.data) for f in frames) + c.bytes_skipped + framer.pending_bytes


def test_concatenated_capture_frames_exactly(shared_data: Path, capture: list[bytes]) -> None:
    raw = (shared_data / wire.CAPTURE_DIR / "three_pings_8bit.raw").read_bytes()
    framer = P.OculusFramer()
    frames = framer.feed(raw, 42)
    assert [f.data for f in frames] == capture
    assert [P.decode_simple_ping(f.data).ping_id for f in frames] == [415323, 415324, 415325]
    assert all(f.t_ns == 42 for f in frames)
    c = framer.counters
    assert (c.frames, c.bytes_skipped, c.resyncs, framer.pending_bytes) == (3, 0, 0, 0)


@pytest.mark.parametrize("seed,max_chunk", [(1, 7), (2, 1500), (3, 70_000), (4, 300_000)])
def test_capture_split_at_random_chunk_sizes(capture: list[bytes], seed: int, max_chunk: int) -> None:
    rng = np.random.default_rng(seed)
    copies = 1 if max_chunk < 100 else 2  # byte-sized chunks: one pass is enough and keeps it quick
    stream = b"".join(capture * copies)
    framer = P.OculusFramer()
    frames = _feed_chunked(framer, stream, rng, max_chunk)
    assert [f.data for f in frames] == capture * copies
    assert framer.counters.bytes_skipped == 0 and framer.pending_bytes == 0 and _accounted(framer, frames)


def _hostile_pieces(rng: np.random.Generator) -> list[bytes]:
    """Garbage a broken link or a hostile peer could produce between messages."""
    bad_ping = bytearray(wire.simple_ping(version=2)[0][:202])
    struct.pack_into("<I", bad_ping, 198, 123)  # messageSize contradicts payloadSize
    return [
        rng.integers(0, 256, 333).astype(np.uint8).tobytes(),
        b"SO" * 9 + b"S",  # magics with nothing valid after them
        wire.header(0x99, 0, 10) + b"x" * 10,  # unknown msgId
        wire.header(0x23, 2, 0xFFFFFFF0),  # oversize
        bytes(bad_ping),  # a ping whose layout is inconsistent
        wire.header(0x23, 0, 40) + bytes(40),  # shorter than a ping's fixed part
        b"\x53",  # half a magic right before a message
    ]


@pytest.mark.parametrize("seed", [11, 12, 13])
def test_garbage_between_messages_is_skipped_and_counted(capture: list[bytes], seed: int) -> None:
    rng = np.random.default_rng(seed)
    pieces = _hostile_pieces(rng)
    order = rng.permutation(len(pieces))
    stream = b""
    garbage = 0
    for i, msg in enumerate(capture * 2):
        g = pieces[order[i % len(pieces)]] + pieces[order[(i + 3) % len(pieces)]]
        stream += g + msg + wire.dummy()
        garbage += len(g)
    framer = P.OculusFramer()
    frames = _feed_chunked(framer, stream, rng, 9000)
    pings = [f for f in frames if f.header.msg_id == P.MessageId.SIMPLE_PING_RESULT]
    assert [f.data for f in pings] == capture * 2
    assert sum(f.header.msg_id == P.MessageId.DUMMY for f in frames) == 6
    c = framer.counters
    assert c.bytes_skipped == garbage and _accounted(framer, frames)
    assert c.bad_headers > 0 and c.oversize > 0 and c.invalid > 0 and c.resyncs >= 6


def test_oversize_payload_is_rejected_with_bounded_memory(capture: list[bytes]) -> None:
    framer = P.OculusFramer(max_payload=100_000)
    frames = _feed_chunked(framer, b"".join(capture), np.random.default_rng(5), 4096)
    assert frames == []
    assert framer.counters.oversize == 3 and framer.pending_bytes <= 16 + 100_000
    assert _accounted(framer, frames)


def test_a_message_hidden_behind_a_false_header_is_recovered(capture: list[bytes]) -> None:
    fake = wire.header(0x23, 0, len(capture[0]) + 500)  # claims to be a ping and swallow the next one
    framer = P.OculusFramer()
    frames = framer.feed(fake + capture[0])
    assert [f.data for f in frames] == [capture[0]]
    assert framer.counters.invalid == 1 and framer.counters.bytes_skipped == 16


def test_frame_time_is_the_time_of_its_first_byte(capture: list[bytes]) -> None:
    framer = P.OculusFramer()
    msg = capture[0]
    assert framer.feed(msg[:1000], 100) == []
    assert framer.feed(msg[1000:150_000], 200) == []
    frames = framer.feed(msg[150_000:] + capture[1][:10], 300)
    assert [f.t_ns for f in frames] == [100]
    frames = framer.feed(capture[1][10:], 400)
    assert [f.t_ns for f in frames] == [300]


def test_reset_drops_a_partial_message(capture: list[bytes]) -> None:
    framer = P.OculusFramer()
    framer.feed(capture[0][:5000])
    assert framer.pending_bytes == 5000
    framer.reset()
    assert framer.pending_bytes == 0
    assert [f.data for f in framer.feed(capture[1])] == [capture[1]]
