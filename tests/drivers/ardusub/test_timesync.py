"""TimeSync against hand-made evidence: round trips, outliers, receipt bounds, reboots, drift."""

from __future__ import annotations

import random

from drivers.ardusub.timesync import NS, TimeSync

MS = 1_000_000
OFFSET = 1_700_000_000 * NS + 123_456_789  # run clock (epoch) - autopilot boot clock


def _trip(ts: TimeSync, t_run: int, d_up: int, d_down: int, offset: int = OFFSET) -> bool:
    """A TIMESYNC sent at run time t_run, answered after d_up, received d_down later."""
    t_ap = t_run + d_up - offset
    return ts.round_trip(t_run, t_ap, t_run + d_up + d_down)


def test_symmetric_round_trips_give_the_offset_exactly() -> None:
    ts = TimeSync()
    for i in range(5):
        _trip(ts, 10 * NS + i * NS, 2 * MS, 2 * MS)
    assert ts.offset_ns == OFFSET
    s = ts.state()
    assert s.source == "timesync" and s.round_trips == 5 and s.uncertainty_ns == 2 * MS


def test_slow_and_asymmetric_outliers_are_rejected() -> None:
    rng = random.Random(7)
    ts = TimeSync(max_rtt_s=0.2)
    for i in range(40):
        t = 10 * NS + i * NS
        if i % 3 == 0:  # queued answer: 30-90 ms stuck on the way back
            _trip(ts, t, 1 * MS, rng.randint(30, 90) * MS)
        else:
            _trip(ts, t, 1 * MS + rng.randint(0, 200_000), 1 * MS + rng.randint(0, 200_000))
    assert not _trip(ts, 60 * NS, 150 * MS, 100 * MS)  # rtt 250 ms > max_rtt: discarded
    assert abs(ts.offset_ns - OFFSET) < 200_000  # within 0.2 ms despite 40-ms-class outliers
    assert ts.rejected == 1


def test_receipt_bound_alone_tracks_the_fastest_arrival() -> None:
    ts = TimeSync()
    rng = random.Random(3)
    for i in range(500):
        t_ap = 5 * NS + i * 20 * MS
        latency = 3 * MS + int(rng.expovariate(1 / (10 * MS)))
        ts.observe(t_ap, t_ap + OFFSET + latency)
    off = ts.offset_ns
    assert 0 <= off - OFFSET <= 4 * MS  # the bound is the offset plus the smallest latency (3 ms)
    assert ts.state().source == "receipt"


def test_stamp_never_after_arrival() -> None:
    ts = TimeSync()
    _trip(ts, 10 * NS, 1 * MS, 1 * MS)
    t_ap = 11 * NS - OFFSET
    assert ts.to_run_ns(t_ap) == 11 * NS
    assert ts.to_run_ns(t_ap, t_recv_ns=11 * NS - 5 * MS) == 11 * NS - 5 * MS


def test_timesync_estimate_is_capped_by_receipt_bound() -> None:
    ts = TimeSync()
    _trip(ts, 10 * NS, 1 * MS, 9 * MS)  # asymmetric: estimate 4 ms too high
    ts.observe(10 * NS - OFFSET, 10 * NS + 1 * MS)  # but this arrived 1 ms after it was measured
    assert ts.offset_ns == OFFSET + 1 * MS


def test_reboot_drops_evidence() -> None:
    ts = TimeSync()
    _trip(ts, 10 * NS, 1 * MS, 1 * MS)
    ts.observe(700 * NS, 700 * NS + OFFSET)
    assert ts.offset_ns == OFFSET
    new_offset = OFFSET + 700 * NS  # rebooted: the boot clock restarted
    ts.observe(1 * NS, 1 * NS + new_offset)
    assert ts.state().resets == 1
    assert ts.offset_ns == new_offset


def test_window_follows_clock_drift() -> None:
    ts = TimeSync(window_s=10.0)
    drift = 50e-6  # the autopilot crystal 50 ppm slow
    for i in range(120):
        t_run = 100 * NS + i * NS
        offset = OFFSET + int(drift * (t_run - 100 * NS))
        _trip(ts, t_run, 1 * MS, 1 * MS, offset)
    final = OFFSET + int(drift * 119 * NS)
    assert abs(ts.offset_ns - final) < int(drift * 10 * NS)  # within the drift of one window (0.5 ms)


def test_no_evidence_no_mapping() -> None:
    ts = TimeSync()
    assert ts.offset_ns is None and ts.to_run_ns(5) is None and ts.state().source == "none"


def test_timesync_on_another_clock_is_ignored() -> None:
    """An autopilot answering TIMESYNC in Unix time while stamping telemetry with its boot clock."""
    ts = TimeSync()
    boot_offset = OFFSET
    for i in range(10):
        t_run = 100 * NS + i * 100 * MS
        ts.observe(t_run - boot_offset - 2 * MS, t_run)  # telemetry: 2 ms latency, boot clock
        ts.round_trip(t_run, t_run + 1 * MS, t_run + 2 * MS)  # TIMESYNC: tc1 on the run (Unix) clock
    s = ts.state()
    assert s.source == "receipt (timesync inconsistent)" and s.resets == 0
    assert ts.offset_ns == boot_offset + 2 * MS
