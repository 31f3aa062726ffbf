"""Decoding SonarPing images: sample widths, bearing order, range bins, beam lookup, bad sizes."""

from __future__ import annotations

import math

import numpy as np
import pytest

from onboard.bus import types as msgs
from onboard.nav.sonar_image import SonarImage, SonarImageError
from onboard.harness.synthetic.nav import synthetic_ping


def test_8bit_image_is_range_major_and_normalised():
    ping = synthetic_ping(
        5, n_ranges=100, range_resolution_m=0.02, targets=((1.0, 0.0, 1.0), (0.5, math.radians(-30), 0.5))
    )
    img = SonarImage.from_msg(ping)
    assert img.intensity.shape == (100, 256) and img.intensity.dtype == np.float32
    j0 = int(np.argmin(np.abs(img.bearings_rad)))
    assert img.intensity[50, j0] == pytest.approx(1.0)  # 1.0 m in [50, 51) * 0.02 m: row 50
    j30 = int(np.argmin(np.abs(img.bearings_rad + math.radians(30))))
    assert img.intensity[25, j30] == pytest.approx(128 / 255)  # round(0.5 * 255)
    assert img.range_of_bin(50) == pytest.approx(1.01) and img.bin_of_range(1.0) == 50  # row centre
    np.testing.assert_allclose(img.ranges_m[:2], [0.01, 0.03])
    assert img.bin_of_range(5.0) == -1
    assert img.stamp_ns == 5


def test_16bit_little_endian():
    ping = synthetic_ping(
        0, n_ranges=10, bits=16, bearings_rad=np.radians([-1.0, 0.0, 1.0]), targets=((0.05, 0.0, 0.25),)
    )
    raw = np.asarray(ping.image)
    # row 5, beam 1: 0.25 * 65535 = 16384 (rounded) = 0x4000 -> bytes 00 40 little-endian
    k = (5 * 3 + 1) * 2
    assert raw[k] == 0x00 and raw[k + 1] == 0x40
    img = SonarImage.from_msg(ping)
    assert img.intensity[5, 1] == pytest.approx(16384 / 65535)


def test_bearings_are_sorted_with_their_columns():
    ping = synthetic_ping(
        0, n_ranges=4, bearings_rad=np.radians([-10.0, 0.0, 10.0]), targets=((0.02, math.radians(10), 1.0),)
    )
    # reverse the beams on the wire (starboard first)
    img = np.frombuffer(bytes(ping.image), np.uint8).reshape(4, 3)[:, ::-1].copy()
    ping.bearings_rad = msgs.f32(np.radians([10.0, 0.0, -10.0]))
    ping.image = msgs.u8(img.tobytes())
    out = SonarImage.from_msg(ping)
    np.testing.assert_allclose(out.bearings_rad, np.radians([-10.0, 0.0, 10.0]), atol=1e-7)
    assert out.intensity[2, 2] == pytest.approx(1.0)


def test_beam_lookup_within_half_the_local_resolution():
    # non-uniform table: 1 deg spacing near the centre, 2 deg at the edges (like an Oculus table)
    table = np.radians([-5.0, -3.0, -1.0, 0.0, 1.0, 3.0, 5.0])
    img = SonarImage.from_msg(synthetic_ping(0, n_ranges=2, bearings_rad=table))
    res = np.degrees(img.local_resolution())
    np.testing.assert_allclose(res, [2.0, 2.0, 1.5, 1.0, 1.5, 2.0, 2.0], atol=1e-5)
    deg = np.radians
    assert img.beam_of_bearing(deg(0.4)) == 3  # within 0.5 deg of the 0 deg beam
    assert img.beam_of_bearing(deg(0.6)) == 4  # nearer to 1 deg (half-res 0.75)
    assert img.beam_of_bearing(deg(2.1)) == 5  # 3 deg beam, half-res 1 deg
    assert img.beam_of_bearing(deg(5.9)) == 6  # edge beam, half-res 1 deg
    assert img.beam_of_bearing(deg(6.1)) == -1  # outside the fan
    assert img.beam_of_bearing(deg(-7.0)) == -1
    np.testing.assert_array_equal(img.beams_of_bearings(deg(np.array([-5.0, 0.0, 9.0]))), [0, 3, -1])


@pytest.mark.parametrize(
    "field,value,match",
    [
        ("n_ranges", 99, "bytes"),
        ("bytes_per_sample", 3, "bytes_per_sample"),
        ("n_beams", 0, "empty"),
        ("range_resolution_m", 0.0, "resolution"),
    ],
)
def test_inconsistent_pings_raise(field, value, match):
    ping = synthetic_ping(0, n_ranges=100)
    setattr(ping, field, value)
    with pytest.raises(SonarImageError, match=match):
        SonarImage.from_msg(ping)


def test_bearing_count_must_match():
    ping = synthetic_ping(0, n_ranges=10)
    ping.bearings_rad = msgs.f32(np.zeros(255))
    with pytest.raises(SonarImageError, match="bearings"):
        SonarImage.from_msg(ping)
