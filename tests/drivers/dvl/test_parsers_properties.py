"""Property tests over the DVL parsers: arbitrary, truncated, oversized and hostile input never
escapes the stream APIs, memory stays bounded, valid messages embedded in garbage are recovered."""

from __future__ import annotations

import json

from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from drivers.dvl import a50, pd0, pd6

from . import a50_examples as ex
from . import pd0_wire
from .test_pd6 import WL_BLOCK

SETTINGS = settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
chunks = st.lists(st.binary(max_size=700), max_size=10)

json_values = st.recursive(
    st.none() | st.booleans() | st.integers(-(2**64), 2**64) | st.floats(allow_nan=True) | st.text(max_size=10),
    lambda inner: st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=8), inner, max_size=4),
    max_leaves=10,
)
a50_keys = st.sampled_from(
    [
        "type",
        "vx",
        "vy",
        "vz",
        "velocity_valid",
        "covariance",
        "fom",
        "altitude",
        "time_of_validity",
        "time_of_transmission",
        "transducers",
        "x",
        "y",
        "z",
        "ts",
        "roll",
        "pitch",
        "yaw",
        "std",
        "status",
        "response_to",
        "success",
        "result",
    ]
)
a50_types = st.sampled_from(["velocity", "velocity_water", "position_local", "response", "other"])
hostile_objects = st.builds(
    lambda t, d: {**d, "type": t}, a50_types, st.dictionaries(a50_keys, json_values, max_size=12)
)

A50_LINES = [ex.one_line(t) for t in (ex.VELOCITY, ex.DEAD_RECKONING, ex.GET_CONFIG_RESPONSE, ex.LOCK_LOST)]
PD0_ENSEMBLES = [
    pd0_wire.ensemble(),
    pd0_wire.ensemble(coord_transform=0, ensemble_number=9),
    pd0_wire.ensemble(with_bottom_track=False),
]


# --- A50 ------------------------------------------------------------------------------------


@SETTINGS
@given(chunks)
def test_a50_stream_never_raises_and_stays_bounded(parts: list[bytes]) -> None:
    s = a50.A50Stream(max_line=512)
    for p in parts:
        s.feed(p)
        assert s.lines.pending_bytes <= 512
    c = s.counters
    assert c.lines == c.velocity + c.dead_reckoning + c.responses + c.garbage + c.invalid + c.unknown_type


@settings(max_examples=100, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(hostile_objects)
def test_a50_hostile_json_objects_raise_only_a50_error(obj: dict) -> None:
    try:
        line = json.dumps(obj)
    except (ValueError, OverflowError):
        return
    try:
        msg = a50.parse_line(line)
    except a50.A50Error:
        return
    assert isinstance(msg, (a50.VelocityReport, a50.DeadReckoningReport, a50.Response))
    if isinstance(msg, a50.VelocityReport) and msg.velocity_valid:
        assert all(abs(v) < float("inf") for v in (msg.vx, msg.vy, msg.vz))


@SETTINGS
@given(st.binary(max_size=300), st.binary(max_size=300), st.sampled_from(A50_LINES), st.integers(1, 200))
def test_a50_valid_line_in_garbage_is_recovered(before: bytes, after: bytes, line: bytes, chunk: int) -> None:
    stream = before + b"\n" + line + after
    s = a50.A50Stream()
    out = []
    for i in range(0, len(stream), chunk):
        out += s.feed(stream[i : i + chunk])
    assert a50.parse_line(line.strip()) in out


@SETTINGS
@given(st.sampled_from(A50_LINES), st.data())
def test_a50_truncated_lines_are_counted_not_raised(line: bytes, data: st.DataObject) -> None:
    cut = data.draw(st.integers(1, len(line) - 2))
    s = a50.A50Stream()
    s.feed(line[:cut] + b"\n")
    assert s.counters.lines == 1 and s.counters.garbage + s.counters.invalid + s.counters.unknown_type <= 1


# --- PD0 ------------------------------------------------------------------------------------


@SETTINGS
@given(chunks)
def test_pd0_framer_never_raises_and_accounts_for_every_byte(parts: list[bytes]) -> None:
    f = pd0.Pd0Framer()
    got = 0
    for p in parts:
        got += sum(len(e) for e, _ in f.feed(p))
        assert f.pending_bytes <= 65537
    c = f.counters
    assert c.bytes_in == got + c.bytes_skipped + f.pending_bytes


@SETTINGS
@given(st.binary(max_size=400), st.binary(max_size=400), st.sampled_from(PD0_ENSEMBLES), st.integers(1, 300))
def test_pd0_ensemble_in_garbage_is_recovered(before: bytes, after: bytes, ens: bytes, chunk: int) -> None:
    stream = before + ens + after
    f = pd0.Pd0Framer()
    out = []
    for i in range(0, len(stream), chunk):
        out += [e for e, _ in f.feed(stream[i : i + chunk])]
    assert ens in out


@SETTINGS
@given(
    st.sampled_from(PD0_ENSEMBLES),
    st.lists(st.tuples(st.integers(0, 300), st.integers(0, 255)), max_size=6),
    st.integers(0, 400),
)
def test_pd0_mutated_or_truncated_ensembles_decode_or_raise_pd0_error(ens: bytes, flips: list, cut: int) -> None:
    data = bytearray(ens[:cut] if cut < len(ens) else ens)
    for i, v in flips:
        if i < len(data):
            data[i] = v
    for verify in (True, False):
        try:
            e = pd0.parse_ensemble(bytes(data), verify_checksum=verify)
        except pd0.Pd0Error:
            continue
        pd0.bottom_track_solution(e)


@SETTINGS
@given(st.binary(max_size=300))
def test_pd0_parse_arbitrary_bytes(data: bytes) -> None:
    try:
        pd0.parse_ensemble(b"\x7f\x7f" + data, verify_checksum=False)
    except pd0.Pd0Error:
        pass


# --- PD6 ------------------------------------------------------------------------------------


@SETTINGS
@given(chunks)
def test_pd6_stream_never_raises_and_stays_bounded(parts: list[bytes]) -> None:
    s = pd6.Pd6Stream()
    for p in parts:
        for ens in s.feed(p):
            sol = pd6.bottom_velocity(ens)
            assert sol is None or sol.velocity.shape == (3,)
        assert s.lines.pending_bytes <= pd6.MAX_LINE


@SETTINGS
@given(st.text(max_size=80))
def test_pd6_sentences_parse_or_raise_pd6_error(text: str) -> None:
    for line in (text, ":BI," + text, ":TS," + text, ":BD," + text):
        try:
            pd6.parse_sentence(line)
        except pd6.Pd6Error:
            pass


@SETTINGS
@given(st.binary(max_size=200), st.integers(1, 64))
def test_pd6_block_after_garbage_is_recovered(before: bytes, chunk: int) -> None:
    stream = before + b"\r\n" + WL_BLOCK
    s = pd6.Pd6Stream()
    out = []
    for i in range(0, len(stream), chunk):
        out += s.feed(stream[i : i + chunk])
    sols = [pd6.bottom_velocity(e, "waterlinked") for e in out]
    assert any(sol is not None and sol.valid and abs(sol.velocity[0] - 0.123) < 1e-9 for sol in sols)
