"""Water Linked A50 JSON: the vendor's example reports, garbage handling, commands, time mapping."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from drivers.dvl import a50

from . import a50_examples as ex


def test_velocity_example_parses_field_by_field() -> None:
    r = a50.parse_line(ex.VELOCITY.encode())
    assert isinstance(r, a50.VelocityReport)
    assert (r.vx, r.vy, r.vz) == (-3.713480691658333e-05, 5.703703573090024e-05, 2.4990416932269e-05)
    assert r.velocity_valid and r.fom == 0.00016016385052353144 and r.altitude_m == 0.4949815273284912
    c = r.covariance_matrix()
    assert c is not None and c.shape == (3, 3) and np.allclose(c, c.T)
    assert c[0, 0] == 2.4471841442164077e-08 and c[2, 1] == 4.0409570134514183e-10
    assert r.time_of_validity_us == 1638191471563017 and r.time_of_transmission_us == 1638191471752336
    assert r.time_since_last_ms == 106.3935775756836 and r.status == 0 and not r.high_temperature
    assert r.tracking_mode == "bottom" and r.report_type == "velocity" and r.format == "json_v3.2"
    assert [t.id for t in r.transducers] == [0, 1, 2, 3] and all(t.beam_valid for t in r.transducers)
    assert r.transducers[2].distance_m == 0.537600040435791 and r.transducers[0].rssi_dbm == -30.494251251220703
    assert not r.water_track


def test_dead_reckoning_example() -> None:
    r = a50.parse_line(ex.DEAD_RECKONING)
    assert isinstance(r, a50.DeadReckoningReport)
    assert r.ts_s == 49056.809 and r.x == pytest.approx(12.435636136978865) and r.z == pytest.approx(1.767641898933798)
    assert r.std_m == 0.001959984190762043 and r.yaw_deg == 0.6173566579818726 and r.status == 0


@pytest.mark.parametrize(
    "text,name,result",
    [
        (ex.RESET_RESPONSE, "reset_dead_reckoning", None),
        (ex.CALIBRATE_RESPONSE, "calibrate_gyro", None),
        (ex.SET_CONFIG_RESPONSE, "set_config", None),
        (
            ex.GET_CONFIG_RESPONSE,
            "get_config",
            {
                "speed_of_sound": 1475.0,
                "acoustic_enabled": True,
                "dark_mode_enabled": False,
                "mounting_rotation_offset": 20.0,
                "range_mode": "auto",
                "periodic_cycling_enabled": True,
            },
        ),
    ],
)
def test_response_examples(text: str, name: str, result: object) -> None:
    r = a50.parse_line(text)
    assert isinstance(r, a50.Response) and r.response_to == name and r.success and r.error_message == ""
    assert r.result == result


def test_lock_loss_report_is_data() -> None:
    r = a50.parse_line(ex.LOCK_LOST)
    assert isinstance(r, a50.VelocityReport) and not r.velocity_valid and r.altitude_m == -1.0


def test_invalid_report_may_carry_non_finite_numbers_but_a_valid_one_may_not() -> None:
    lost = a50.parse_line('{"type":"velocity","vx":NaN,"vy":0,"vz":0,"velocity_valid":false}')
    assert isinstance(lost, a50.VelocityReport) and math.isnan(lost.vx)
    with pytest.raises(a50.A50Error):
        a50.parse_line('{"type":"velocity","vx":Infinity,"vy":0,"vz":0,"velocity_valid":true}')


@pytest.mark.parametrize(
    "line",
    [
        b"not json at all",
        b'{"type": "velocity"}',  # missing fields
        b'{"type": "velocity", "vx": "1", "vy": 0, "vz": 0, "velocity_valid": true}',
        b'{"type": "velocity", "vx": 1, "vy": 0, "vz": 0, "velocity_valid": 1}',
        b'{"type": "position_local", "x": 1}',
        b'{"type": "response", "success": true}',
        b"[1, 2, 3]",
        b'{"type": "telemetry", "x": 1}',
        b"\xff\xfe garbage",
        b"[" * 100000,  # recursion bomb
        b"1" * 5000,  # int longer than Python's digit limit
        b'{"type": "velocity", "vx": 1e999, "vy": 0, "vz": 0, "velocity_valid": true}',
    ],
)
def test_bad_lines_raise_a50_error(line: bytes) -> None:
    with pytest.raises(a50.A50Error):
        a50.parse_line(line)


def test_stream_counts_garbage_and_keeps_parsing() -> None:
    s = a50.A50Stream(max_line=4096)
    data = (
        b"garbage\n"
        + ex.one_line(ex.VELOCITY)[:300]
        + b"\r\n"
        + b'{"type":"odd"}\n'
        + b'{"type":"velocity"}\n'
        + b"x" * 10000
        + b"\n"
        + ex.one_line(ex.VELOCITY)
        + ex.one_line(ex.DEAD_RECKONING)
        + ex.one_line(ex.RESET_RESPONSE)
    )
    out = []
    for i in range(0, len(data), 97):
        out += s.feed(data[i : i + 97])
    assert [type(m) for m in out] == [a50.VelocityReport, a50.DeadReckoningReport, a50.Response]
    c = s.counters
    assert (c.garbage, c.unknown_type, c.invalid, s.overlong) == (2, 1, 1, 1)
    assert (c.velocity, c.dead_reckoning, c.responses) == (1, 1, 1)
    assert s.lines.pending_bytes == 0


def test_encode_command() -> None:
    assert a50.encode_command("reset_dead_reckoning") == b'{"command":"reset_dead_reckoning"}\n'
    line = a50.encode_command("set_config", {"speed_of_sound": 1480, "dark_mode_enabled": True})
    assert line.endswith(b"\n") and json.loads(line) == {
        "command": "set_config",
        "parameters": {"speed_of_sound": 1480, "dark_mode_enabled": True},
    }
    with pytest.raises(ValueError):
        a50.encode_command("set_config", {"warp_drive": 9})
    with pytest.raises(ValueError):
        a50.encode_command("")


def test_command_tracker_matches_responses_in_order_per_name() -> None:
    t = a50.CommandTracker()
    first, second = t.add("get_config"), t.add("get_config")
    reset = t.add("reset_dead_reckoning")
    r_reset = a50.parse_line(ex.RESET_RESPONSE)
    r_cfg = a50.parse_line(ex.GET_CONFIG_RESPONSE)
    assert isinstance(r_reset, a50.Response) and isinstance(r_cfg, a50.Response)
    assert t.resolve(r_reset) is reset and reset.wait(0) is r_reset
    assert t.resolve(r_cfg) is first and first.wait(0) is r_cfg
    assert second.wait(0) is None and t.pending == 1
    assert t.resolve(r_reset) is None and t.unmatched == 1
    t.fail_all()
    assert second.done.is_set() and second.response is None and t.pending == 0


def test_command_tracker_expires_old_commands() -> None:
    t = a50.CommandTracker()
    c = t.add("calibrate_gyro")
    assert t.expire(3600.0) == 0
    assert t.expire(-1.0) == 1 and c.done.is_set() and c.response is None and t.expired == 1


def test_device_clock_learns_the_offset_from_transmission_stamps() -> None:
    clock = a50.DeviceClock(window=5)
    r = a50.parse_line(ex.VELOCITY)
    assert isinstance(r, a50.VelocityReport)
    tot_ns = r.time_of_transmission_us * 1000
    offset = 5_000_000_000  # the DVL clock is 5 s behind the bus clock
    latency = 4_000_000
    rx = tot_ns + offset + latency
    stamp = a50.velocity_stamp_ns(r, rx, clock)
    # validity = transmission - 189.319 ms on the DVL clock, mapped with the observed offset
    assert stamp == r.time_of_validity_us * 1000 + offset + latency
    # a later, less delayed report tightens the estimate (minimum latency wins)
    clock.observe(tot_ns + 10**9 + offset + 1_000_000, tot_ns + 10**9)
    assert clock.offset_ns == offset + 1_000_000
    # a stepped DVL clock (NTP) restarts the estimate
    clock.observe(tot_ns + 2 * 10**9 + offset, tot_ns + 2 * 10**9 - 30 * 10**9)
    assert clock.steps == 1 and clock.offset_ns == offset + 30 * 10**9


def test_velocity_stamp_without_device_stamps_is_reception() -> None:
    r = a50.parse_line('{"type":"velocity","vx":0.1,"vy":0,"vz":0,"velocity_valid":true}')
    assert isinstance(r, a50.VelocityReport)
    assert a50.velocity_stamp_ns(r, 777, a50.DeviceClock()) == 777
