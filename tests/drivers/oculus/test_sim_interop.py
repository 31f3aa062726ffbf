"""The driver's decoder against the simulator's independent Oculus encoder (onboard/harness/sim/emulators/oculus_wire),
so the live emulator and the driver agree byte for byte. Skips while that module is not in the tree."""

from __future__ import annotations

import numpy as np
import pytest

from drivers.oculus import protocol as P

wire = pytest.importorskip("onboard.harness.sim.emulators.oculus_wire")


@pytest.mark.parametrize("version", [1, 2])
@pytest.mark.parametrize("bits,gains,beams", [(8, False, 256), (16, True, 512)])
def test_simulated_pings_decode(version: int, bits: int, gains: bool, beams: int) -> None:
    cfg = P.FireConfig(
        version=version,
        master_mode=1,
        range_m=8.0,
        gain_percent=60.0,
        flags=int(
            P.FireFlags.RANGE_IN_METRES
            | P.FireFlags.SIMPLE_RETURN
            | (P.FireFlags.DATA_16BIT if bits == 16 else 0)
            | (P.FireFlags.SEND_GAIN if gains else 0)
            | (P.FireFlags.BEAMS_512 if beams == 512 else 0)
        ),
    )
    fire_msg = P.encode_fire(cfg)
    req = wire.parse_fire(version, fire_msg[16:])  # the emulator reads what the driver sends
    assert (req.bits, req.beams, req.gain_rows, req.range_value) == (bits, beams, gains, 8.0)
    rng = np.random.default_rng(version * 10 + bits)
    n_r = 40
    image = rng.integers(0, 2**bits, size=(n_r, beams)).astype(np.uint16 if bits == 16 else np.uint8)
    row_gains = np.linspace(1.0, 4.0, n_r).astype(np.float32) if gains else None
    bearings = np.round(np.linspace(-6500, 6500, beams)).astype(np.int16)
    info = wire.PingInfo(
        ping_id=77,
        frequency_hz=750e3,
        temperature_c=15.0,
        pressure_bar=1.0,
        speed_of_sound_used=1500.0,
        ping_start_time_s=3.5,
        range_resolution_m=8.0 / n_r,
    )
    msg = wire.simple_ping_result(req, info, bearings, image, row_gains, 0x1ED4, 60.0, 8.0)
    frames = P.OculusFramer().feed(b"junk" + msg + wire.dummy(0x1ED4))
    assert [f.header.msg_id for f in frames] == [0x23, 0xFF]
    ping = P.decode_simple_ping(frames[0].data)
    assert ping.version == version and ping.ping_id == 77 and ping.range_m == 8.0
    assert np.array_equal(ping.image, image) and np.allclose(np.degrees(ping.bearings_rad), bearings / 100.0)
    if gains:
        assert ping.row_gains is not None and np.allclose(ping.row_gains, row_gains)
    else:
        assert ping.row_gains is None


def test_simulated_status_decodes() -> None:
    dg = wire.status_message(wire.StatusInfo(device_id=0x1ED4, part_number=1032))
    s = P.decode_status(dg)
    assert s.model == "M750d" and s.device_id == 0x1ED4 and s.ip_address == "127.0.0.1" and s.master_status == 3
