"""PD6 ASCII: the Water Linked example block, Teledyne axes, bad values and garbage."""

from __future__ import annotations

import math

import numpy as np
import pytest

from drivers.dvl import pd6

# waterlinked/docs docs/dvl/dvl-pd-formats.md, "Example output"
WL_BLOCK = b"""\
:SA, +0.00, +0.00,  0.00\r
:TS,22020812061800, 0.0, +0.0,   0.0,1475.0,  0\r
:WI,    +0,    +0,    +0,    +0,V\r
:WS,    +0,    +0,    +0,V\r
:WE,    +0,    +0,    +0,V\r
:WD,       +0.00,       +0.00,       +0.00,   0.00,  0.00\r
:BI,  +123,  -420, +2000,    +0,A\r
:BS,  -420,  +123, +2000,A\r
:BE,    +0,    +0,    +0,V\r
:BD,       +0.00,       +0.00,       +0.00,   5.32,  0.00\r
"""


def _one(block: bytes) -> pd6.Pd6Ensemble:
    s = pd6.Pd6Stream()
    out = s.feed(block)
    assert len(out) == 1
    return out[0]


def test_water_linked_example_block() -> None:
    ens = _one(WL_BLOCK)
    assert set(ens.sentences) == {"SA", "TS", "WI", "WS", "WE", "WD", "BI", "BS", "BE", "BD"}
    bi = ens.get("BI")
    assert isinstance(bi, pd6.VelocityLine) and bi.good and bi.components == pytest.approx((0.123, -0.42, 2.0, 0.0))
    ts = ens.get("TS")
    assert isinstance(ts, pd6.TimeLine) and ts.timestamp == "22020812061800" and ts.speed_of_sound_mps == 1475.0
    bd = ens.get("BD")
    assert isinstance(bd, pd6.DistanceLine) and bd.range_m == 5.32
    sol = pd6.bottom_velocity(ens, "waterlinked")
    assert sol is not None and sol.valid and sol.source_line == "BI"
    assert sol.velocity == pytest.approx([0.123, -0.42, 2.0]) and sol.altitude_m == 5.32 and sol.error_mps == 0.0


def test_teledyne_axes_map_to_frd_with_beam_3_forward() -> None:
    sol = pd6.bottom_velocity(_one(WL_BLOCK), "teledyne")
    # X (beam1->beam2) = +0.123 starboard, Y (beam4->beam3) = -0.420 forward, Z (away from bottom) = +2.0 up
    assert sol is not None and sol.velocity == pytest.approx([-0.42, 0.123, -2.0])


def test_ship_frame_is_used_when_instrument_line_is_bad() -> None:
    block = WL_BLOCK.replace(b":BI,  +123,  -420, +2000,    +0,A", b":BI,-32768,-32768,-32768,-32768,V")
    wl = pd6.bottom_velocity(_one(block), "waterlinked")
    assert wl is not None and wl.source_line == "BS" and wl.velocity == pytest.approx([0.123, -0.42, 2.0])
    rdi = pd6.bottom_velocity(_one(block), "teledyne")
    assert rdi is not None and rdi.velocity == pytest.approx([0.123, -0.42, -2.0])


def test_no_bottom_lock() -> None:
    block = (
        b":BI,-32768,-32768,-32768,-32768,V\r\n:BS,-32768,-32768,-32768,V\r\n"
        b":BD,  +0.00,  +0.00,  +0.00,   0.00,  0.00\r\n"
    )
    sol = pd6.bottom_velocity(_one(block))
    assert sol is not None and not sol.valid and math.isnan(sol.altitude_m) and np.all(np.isnan(sol.velocity))


def test_blocks_without_bd_are_split_at_the_next_attitude_line() -> None:
    s = pd6.Pd6Stream()
    one = b":SA, +1.00, +2.00, 90.00\r\n:BI,  +100,  +0, +0, +0,A\r\n"
    out = s.feed(one + one + one)
    assert len(out) == 2 and all("BI" in e.sentences for e in out)
    att = out[0].get("SA")
    assert isinstance(att, pd6.AttitudeLine) and (att.pitch_deg, att.roll_deg, att.heading_deg) == (1.0, 2.0, 90.0)


@pytest.mark.parametrize(
    "line,error",
    [
        (b":BI,+1,+2,+3,A", "fields"),
        (b":BI,+1,+2,+3,+4,X", "status"),
        (b":BI,+1,abc,+3,+4,A", "number"),
        (b":BD,1,2,3,4", "fields"),
        (b":TS,2202081206,0,0,0,1475,0", "timestamp"),
        (b":ZZ,1,2", "unknown"),
        (b"BI,1,2,3,4,A", "sentence"),
        (b":BI,+1,+2,+3,nan,A", "finite"),
    ],
)
def test_malformed_sentences(line: bytes, error: str) -> None:
    with pytest.raises(pd6.Pd6Error, match=error):
        pd6.parse_sentence(line)


def test_stream_counts_garbage_and_keeps_going() -> None:
    s = pd6.Pd6Stream()
    data = b"\x00\xff junk\r\n:ZZ,1\r\n:BI,1,2\r\n" + b"x" * 2000 + b"\r\n" + WL_BLOCK
    out = []
    for i in range(0, len(data), 13):
        out += s.feed(data[i : i + 13], t_ns=i)
    assert len(out) == 1 and out[0].get("BI") is not None
    assert out[0].t_ns > 0  # time of the chunk that completed the block's first sentence
    c = s.counters
    assert (c.invalid, c.unknown, s.lines.counters.overlong) == (2, 1, 1)
