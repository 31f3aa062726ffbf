"""Property tests: hostile bytes never escape the Oculus parsers, memory stays bounded, valid
messages embedded in garbage are recovered."""

from __future__ import annotations

import struct

from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from drivers.oculus import protocol as P

from . import wire

SETTINGS = settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
SMALL_CAP = 4096  # a small max_payload so hypothesis can reach the limits

PINGS = [
    wire.simple_ping(version=v, bits=b, gain_rows=g, n_beams=8, n_ranges=5, ping_id=i)[0]
    for i, (v, b, g) in enumerate([(1, 8, False), (2, 8, False), (2, 16, True), (1, 16, True)])
]

chunks = st.lists(st.binary(max_size=600), max_size=12)


def _magic_soup() -> st.SearchStrategy[bytes]:
    """Bytes rich in magics and plausible-looking headers (plain random bytes rarely hit them)."""
    piece = st.one_of(
        st.binary(max_size=64),
        st.just(b"SO"),
        st.builds(
            lambda mid, ver, size, tail: wire.header(mid, ver, size) + tail,
            st.sampled_from([0x23, 0x15, 0x22, 0x80, 0x99, 0x00, 0x4F53]),
            st.integers(0, 3),
            st.integers(0, 2**32 - 1),
            st.binary(max_size=250),
        ),
    )
    return st.lists(piece, max_size=8).map(b"".join)


def _acceptable_non_ping_header_at(data: bytes, i: int) -> bool:
    """Would a framer take a non-ping message starting at i (test-side reading of the rules)?"""
    if data[i : i + 2] != b"SO" or len(data) - i < 16:
        return False
    msg_id = struct.unpack_from("<H", data, i + 6)[0]
    size = struct.unpack_from("<I", data, i + 10)[0]
    return msg_id in (0x15, 0x22, 0x55, 0x80, 0xFF) and size <= SMALL_CAP


@SETTINGS
@given(chunks)
def test_framer_never_raises_and_accounts_for_every_byte(parts: list[bytes]) -> None:
    framer = P.OculusFramer(max_payload=SMALL_CAP)
    frames = []
    for part in parts:
        frames += framer.feed(part)
        assert framer.pending_bytes < 16 + SMALL_CAP + 1
    c = framer.counters
    assert c.bytes_in == sum(len(f.data) for f in frames) + c.bytes_skipped + framer.pending_bytes


@SETTINGS
@given(_magic_soup(), st.integers(1, 4096))
def test_framer_on_header_soup_stays_bounded(soup: bytes, chunk: int) -> None:
    framer = P.OculusFramer(max_payload=SMALL_CAP)
    frames = []
    for i in range(0, len(soup), chunk):
        frames += framer.feed(soup[i : i + chunk])
        assert framer.pending_bytes <= 16 + SMALL_CAP
    for f in frames:  # whatever came out is internally consistent
        assert len(f.data) == 16 + f.header.payload_size
        if f.header.msg_id == P.MessageId.SIMPLE_PING_RESULT:
            P.ping_layout(f.data)


@SETTINGS
@given(_magic_soup(), _magic_soup(), st.sampled_from(PINGS), st.integers(1, 700))
def test_valid_ping_in_garbage_is_recovered(before: bytes, after: bytes, ping: bytes, chunk: int) -> None:
    stream = before + ping + after
    # garbage that itself holds a message the framer must accept could legitimately swallow the ping
    assume(not any(_acceptable_non_ping_header_at(stream, i) for i in range(len(before) + 2)))
    framer = P.OculusFramer(max_payload=SMALL_CAP)
    frames = []
    for i in range(0, len(stream), chunk):
        frames += framer.feed(stream[i : i + chunk])
    assert ping in [f.data for f in frames]


@SETTINGS
@given(st.binary(max_size=400))
def test_decoders_raise_only_protocol_errors_on_arbitrary_bytes(data: bytes) -> None:
    for decode in (P.decode_simple_ping, P.decode_status, P.decode_fire, P.ping_layout):
        try:
            decode(data)
        except P.ProtocolError:
            pass


@SETTINGS
@given(st.sampled_from(PINGS), st.data())
def test_truncated_or_mutated_pings_decode_or_raise_protocol_error(ping: bytes, data: st.DataObject) -> None:
    cut = data.draw(st.integers(0, len(ping)))
    flips = data.draw(st.lists(st.tuples(st.integers(0, len(ping) - 1), st.integers(0, 255)), max_size=6))
    msg = bytearray(ping[:cut] if data.draw(st.booleans()) else ping)
    for i, v in flips:
        if i < len(msg):
            msg[i] = v
    try:
        out = P.decode_simple_ping(bytes(msg))
    except P.ProtocolError:
        return
    assert out.image.shape == (out.n_ranges, out.n_beams)
    P.to_sonar_ping(out, 0, "M750d")


@SETTINGS
@given(st.binary(min_size=P.STATUS_SIZE - 16, max_size=P.STATUS_SIZE - 16))
def test_any_142_byte_status_with_the_id_decodes(body: bytes) -> None:
    s = P.decode_status(wire.header(0, 0, len(body)) + body)
    assert len(s.temperatures_c) == 8 and s.ip_address.count(".") == 3


@SETTINGS
@given(
    st.integers(1, 2),
    st.integers(1, 2),
    st.integers(0, 5),
    st.integers(0, 255),
    st.integers(0, 255),
    st.floats(0.1, 200.0),
    st.floats(0.0, 100.0),
    st.floats(0.0, 1700.0),
    st.floats(0.0, 50.0),
)
def test_fire_encode_decode_round_trip(
    version: int, mode: int, rate: int, gamma: int, flags: int, rng: float, gain: float, sos: float, sal: float
) -> None:
    fire = P.FireConfig(
        master_mode=mode,
        ping_rate=rate,
        gamma=gamma,
        flags=flags,
        range_m=rng,
        gain_percent=gain,
        speed_of_sound_mps=sos,
        salinity_ppt=sal,
        version=version,
    )
    msg = P.encode_fire(fire)
    f = wire.fire_fields(msg)
    assert (f["master_mode"], f["ping_rate"], f["gamma"], f["flags"]) == (mode, rate, gamma, flags)
    assert (f["range"], f["gain"], f["sos"], f["salinity"]) == (rng, gain, sos, sal)
    assert f["payload"] == len(msg) - 16 and f["version"] == version
    assert P.decode_fire(msg)[1] == fire
