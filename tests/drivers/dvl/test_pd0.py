"""Teledyne PD0: conformance against the dolfyn captures, framing under garbage, bottom-track frames."""

from __future__ import annotations

import math
import struct
from pathlib import Path

import numpy as np
import pytest

from drivers.dvl import pd0

from . import pd0_wire


@pytest.fixture(scope="module")
def vmdas(shared_data: Path) -> bytes:
    return (shared_data / pd0_wire.DATA_DIR / "vmdas02_os.ENR").read_bytes()


@pytest.fixture(scope="module")
def workhorse(shared_data: Path) -> bytes:
    return (shared_data / pd0_wire.DATA_DIR / "RDI_test01.000").read_bytes()


def test_vmdas_file_frames_into_690_checksum_verified_ensembles(vmdas: bytes) -> None:
    reference, tail = pd0_wire.split_file(vmdas)
    assert len(reference) == 690 and tail == b""
    for e in reference:  # checksums, verified independently of the module
        assert sum(e[:-2]) & 0xFFFF == struct.unpack("<H", e[-2:])[0]
    framer = pd0.Pd0Framer()
    out = framer.feed(vmdas)
    assert [raw for raw, _ in out] == reference
    c = framer.counters
    assert (c.ensembles, c.bad_checksums, c.bad_headers, c.bytes_skipped, framer.pending_bytes) == (690, 0, 0, 0, 0)


def test_vmdas_ensembles_decode_with_plausible_bottom_track(vmdas: bytes) -> None:
    ens = [pd0.parse_ensemble(raw) for raw, _ in pd0.Pd0Framer().feed(vmdas)]
    first = ens[0]
    f = first.fixed
    assert (f.n_beams, f.n_cells, f.cell_size_m, f.coordinate_frame) == (4, 80, 5.0, "beam")
    assert f.system.frequency_khz == 75 and f.system.beam_angle_deg == 30.0 and f.system.convex
    assert not f.system.up_facing
    assert first.data_ids == (0x0000, 0x0080, 0x0100, 0x0200, 0x0300, 0x0400, 0x0600, 0x3000, 0x30D8)
    assert first.unknown_ids == (0x3000, 0x30D8)
    assert first.velocity_mps is not None and first.velocity_mps.shape == (80, 4)
    assert first.correlation is not None and first.echo_intensity is not None and first.percent_good is not None
    assert [e.variable.ensemble_number for e in ens] == list(range(1, 691))
    v = first.variable
    assert v.rtc[:3] == (22, 3, 14) and v.speed_of_sound_mps == 1479.0 and v.salinity_ppt == 33.0
    assert 5.0 < v.temperature_c < 10.0
    assert all(e.bottom_track is not None for e in ens)
    sols = [pd0.bottom_track_solution(e) for e in ens]
    good = [s for s in sols if s is not None and s.valid]
    assert len(good) >= 680
    alt = np.array([s.altitude_m for s in good])
    # 38 min of a ship over a 326..453 m deep sea floor: smooth, no wild jumps
    assert np.all((alt > 300) & (alt < 500)) and np.max(np.abs(np.diff(alt))) < 20.0
    vel = np.array([s.velocity for s in good])
    speed = np.linalg.norm(vel[:, :2], axis=1)
    assert np.all(speed < 8.0) and 3.0 < np.median(speed) < 7.0  # a ship under way
    assert np.all(np.abs(vel[:, 2]) < 0.3)  # no heave to speak of
    assert np.median(np.abs(np.diff(vel[:, 0]))) < 0.1  # ping-to-ping continuity
    assert np.median(np.abs([s.error_mps for s in good])) < 0.05
    raw = ens[0].bottom_track
    assert raw is not None and list(raw.velocities_mps * 1000) == pytest.approx([-49, 52, 37, -31])
    assert list(raw.ranges_m) == pytest.approx([347.83, 334.45, 331.11, 341.14])


def test_workhorse_file_has_23_ensembles_without_bottom_track(workhorse: bytes) -> None:
    reference, tail = pd0_wire.split_file(workhorse)
    # 22 complete ensembles; the 23rd is cut by the end of the 20000-byte file
    assert len(reference) == 22 and len(tail) == 772
    assert struct.unpack_from("<H", tail, 2)[0] + 2 == 874
    framer = pd0.Pd0Framer()
    out = framer.feed(workhorse)
    assert [raw for raw, _ in out] == reference
    assert framer.counters.bad_checksums == 0 and framer.pending_bytes == 772  # waiting for the rest
    ens = [pd0.parse_ensemble(raw) for raw, _ in out]
    assert all(e.bottom_track is None for e in ens) and all(pd0.bottom_track_solution(e) is None for e in ens)
    f = ens[0].fixed
    assert (f.n_beams, f.n_cells, f.cell_size_m, f.coordinate_frame) == (4, 36, 0.5, "beam")
    assert f.system.frequency_khz == 600 and f.system.beam_angle_deg == 20.0 and f.system.up_facing
    v = ens[0].variable
    assert (
        v.heading_deg == pytest.approx(286.37)
        and v.pitch_deg == pytest.approx(0.69)
        and v.roll_deg == pytest.approx(1.91)
    )
    # pressure (daPa on the wire) agrees with the depth sensor: p = rho g h
    assert v.pressure_pa is not None and v.pressure_pa / (1025 * 9.81) == pytest.approx(v.depth_m, rel=0.01)
    assert np.isnan(ens[0].velocity_mps).sum() < ens[0].velocity_mps.size


@pytest.mark.parametrize("seed", [1, 2])
def test_framing_recovers_every_ensemble_from_garbage_and_random_chunks(vmdas: bytes, seed: int) -> None:
    rng = np.random.default_rng(seed)
    reference, _ = pd0_wire.split_file(vmdas)
    reference = reference[:120]
    stream = b""
    for i, e in enumerate(reference):
        junk = rng.integers(0, 256, int(rng.integers(0, 60))).astype(np.uint8).tobytes()
        if i % 7 == 0:
            junk += b"\x7f\x7f\x10\x00\x00\x03"  # a header claiming a tiny ensemble
        if i % 11 == 0:
            bad = bytearray(e)
            bad[-1] ^= 0xFF  # a real ensemble with a broken checksum
            junk += bytes(bad)
        stream += junk + e
    framer = pd0.Pd0Framer()
    out = []
    pos = 0
    while pos < len(stream):
        n = int(rng.integers(1, 3000))
        out += framer.feed(stream[pos : pos + n])
        pos += n
    assert [raw for raw, _ in out] == reference
    c = framer.counters
    assert c.bad_checksums >= 11 and c.bytes_skipped == len(stream) - sum(len(e) for e in reference)


def test_janus_transform_hand_worked() -> None:
    # 30 deg convex: a = 1, b = 1/(4 cos 30) = 0.288675, d = 1/sqrt(2)
    x, y, z, e = pd0.janus_beam_to_instrument(np.array([0.05, -0.05, -0.1, 0.1]), 30.0, True)
    assert (x, y, z, e) == pytest.approx((0.1, 0.2, 0.0, 0.0))
    x, y, z, e = pd0.janus_beam_to_instrument(np.array([1.0, 1.0, 1.0, 1.0]), 30.0, True)
    assert z == pytest.approx(4 / (4 * math.cos(math.radians(30)))) and (x, y, e) == pytest.approx((0, 0, 0))
    # concave flips X and Y
    x, y, _, _ = pd0.janus_beam_to_instrument(np.array([0.05, -0.05, -0.1, 0.1]), 30.0, False)
    assert (x, y) == pytest.approx((-0.1, -0.2))
    # 3-beam solution: beam 1 missing, E = 0 gives b1 = b3 + b4 - b2 = 2
    x, y, z, e = pd0.janus_beam_to_instrument(np.array([np.nan, -1.0, 0.5, 0.5]), 30.0, True)
    assert (x, y, e) == pytest.approx((3.0, 0.0, 0.0)) and z == pytest.approx(2 / (4 * math.cos(math.radians(30))))
    assert np.all(np.isnan(pd0.janus_beam_to_instrument(np.array([np.nan, np.nan, 0.5, 0.5]), 30.0)))


def test_instrument_frame_bottom_track_is_negated_into_frd() -> None:
    ens = pd0.parse_ensemble(pd0_wire.ensemble(bt_velocities_mm_s=(100, 200, -30, 5)))
    assert ens.fixed.coordinate_frame == "instrument" and ens.fixed.tilts_used
    assert ens.variable is not None and ens.variable.ensemble_number == 7 and ens.variable.heading_deg == 90.0
    sol = pd0.bottom_track_solution(ens)
    assert sol is not None and sol.valid and sol.frame == "instrument"
    # the bottom moves X=+0.1 (toward beam 2), Y=+0.2 (toward beam 3), Z=-0.03 (down) relative to the unit, so the
    # unit moves 0.2 m/s aft, 0.1 m/s to port and 0.03 m/s up: FRD (-0.2, -0.1, -0.03)
    assert sol.velocity == pytest.approx([-0.2, -0.1, -0.03])
    assert sol.error_mps == pytest.approx(0.005) and sol.altitude_m == pytest.approx(1.505)


def test_beam_frame_bottom_track_goes_through_janus() -> None:
    ens = pd0.parse_ensemble(pd0_wire.ensemble(coord_transform=0x00, bt_velocities_mm_s=(50, -50, -100, 100)))
    sol = pd0.bottom_track_solution(ens)
    assert sol is not None and sol.valid and sol.frame == "beam"
    assert sol.velocity == pytest.approx([-0.2, -0.1, 0.0], abs=1e-12)


def test_lost_bottom_and_unsupported_frames() -> None:
    lost = pd0.bottom_track_solution(
        pd0.parse_ensemble(
            pd0_wire.ensemble(bt_velocities_mm_s=(-32768, -32768, -32768, -32768), bt_ranges_cm=(0, 0, 0, 0))
        )
    )
    assert lost is not None and not lost.valid and math.isnan(lost.altitude_m)
    earth = pd0.bottom_track_solution(pd0.parse_ensemble(pd0_wire.ensemble(coord_transform=0x18)))
    assert earth is not None and not earth.valid and "earth" in earth.reason
    ship = pd0.bottom_track_solution(
        pd0.parse_ensemble(pd0_wire.ensemble(coord_transform=0x10, bt_velocities_mm_s=(10, 20, 0, -32768)))
    )
    assert ship is not None and ship.valid and ship.velocity == pytest.approx([-0.02, -0.01, 0.0])
    assert ship.error_mps == 0.0  # 3-beam solution


def test_parse_rejects_broken_ensembles() -> None:
    good = pd0_wire.ensemble()
    with pytest.raises(pd0.Pd0Error, match="checksum"):
        pd0.parse_ensemble(good[:-1] + bytes([good[-1] ^ 1]))
    with pytest.raises(pd0.Pd0Error):
        pd0.parse_ensemble(good[:40])
    bad_offsets = bytearray(good)
    struct.pack_into("<H", bad_offsets, 8, 3)  # second data type before the first
    body = bytes(bad_offsets[:-2])
    with pytest.raises(pd0.Pd0Error, match="offsets"):
        pd0.parse_ensemble(body + struct.pack("<H", sum(body) & 0xFFFF))
