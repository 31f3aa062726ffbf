"""The run clocks."""

from __future__ import annotations

import threading

from onboard.clock import ManualClock, WallClock


def test_wall_clock_is_epoch_based_and_monotonic() -> None:
    import time

    c = WallClock()
    a, b = c.now_ns(), c.now_ns()
    assert b >= a
    assert abs(a - time.time_ns()) < 5_000_000_000


def test_manual_clock_never_goes_back_and_wakes_waiters() -> None:
    c = ManualClock(100)
    c.set(50)
    assert c.now_ns() == 100
    c.advance(-5)
    assert c.now_ns() == 100
    woke: list[bool] = []
    t = threading.Thread(target=lambda: woke.append(c.wait_until(1_000, timeout_s=5)))
    t.start()
    c.set(1_000)
    t.join(5)
    assert woke == [True]
    assert c.wait_until(5_000, timeout_s=0.01) is False


def test_a_worker_started_later_stamps_in_the_supervisors_epoch() -> None:
    """The supervisor hands its epoch down (EPOCH_ENV): a process started later, even after the wall
    clock stepped, stamps on the supervisor's time line, not on its own reading of the wall clock."""
    import os
    import subprocess
    import sys
    import time

    from onboard.clock import EPOCH_ENV, run_epoch_offset_ns

    supervisor_offset = run_epoch_offset_ns() - 3_600_000_000_000  # as if the wall clock stepped 1 h since
    code = (
        "import time; from onboard.clock import WallClock; c = WallClock(); "
        "m = time.monotonic_ns(); n = c.now_ns(); print(n - m, time.time_ns() - n)"
    )
    env = dict(os.environ, **{EPOCH_ENV: str(supervisor_offset)})
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=60, check=True)
    child_offset, child_wall_minus_stamp = (int(v) for v in out.stdout.split())
    # the child's stamps are the supervisor's monotonic-based time line (same CLOCK_MONOTONIC on one host) ...
    assert abs(child_offset - supervisor_offset) < 50_000_000
    # ... one hour behind its own wall clock, which it therefore did not use
    assert abs(child_wall_minus_stamp - 3_600_000_000_000) < 5_000_000_000
    assert time.monotonic_ns() > 0


def test_a_wall_clock_step_moves_no_stamp(monkeypatch) -> None:
    import time

    from onboard.clock import WallClock

    before = WallClock()
    a = before.now_ns()
    real = time.time_ns
    monkeypatch.setattr(time, "time_ns", lambda: real() + 7_200_000_000_000)  # NTP steps the clock by 2 h
    monkeypatch.setattr(time, "time", lambda: real() * 1e-9 + 7200.0)
    after = WallClock()  # e.g. a component created later
    b, c = before.now_ns(), after.now_ns()
    assert 0 <= b - a < 5_000_000_000 and 0 <= c - b < 5_000_000_000
    assert after.offset_ns == before.offset_ns
