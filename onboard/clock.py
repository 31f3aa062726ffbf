"""One clock per run: every message stamp comes from here (docs/conventions.md, "Time").

- :class:`WallClock` live on the companion: Unix-epoch nanoseconds read once per run (the
  supervisor's start, handed to every worker), advanced by the monotonic clock, so stamps are
  comparable with other hosts yet never jump, and every process of a run stamps in one epoch.
- :class:`ManualClock` in replay and simulation: time is whatever the recording or the simulator
  says it is (``set``/``advance``); sleeping waits on that time, not the wall.
"""

from __future__ import annotations

import os
import threading
import time
from typing import Protocol


class Clock(Protocol):
    def now_ns(self) -> int:
        """Current time of the run clock, integer nanoseconds."""
        ...


#: environment variable carrying the run epoch from the supervisor to its workers: the integer
#: ``unix_ns - monotonic_ns`` the supervisor read at its start (see :func:`run_epoch_offset_ns`)
EPOCH_ENV = "OASIS_EPOCH_OFFSET_NS"
_EPOCH_LOCK = threading.Lock()
_epoch_offset_ns: int | None = None


def run_epoch_offset_ns() -> int:
    """``unix_ns - monotonic_ns`` of this run, fixed for the life of the process.

    Every :class:`WallClock` of a process stamps ``offset + time.monotonic_ns()``. The offset is
    taken from :data:`EPOCH_ENV` when the supervisor handed one down (so a worker started, or
    restarted, at any time stamps in the supervisor's epoch), else read once from the wall clock
    and exported to :data:`EPOCH_ENV` so this process's own children inherit it. CLOCK_MONOTONIC is
    one clock for every process of a host and never steps, so a wall-clock step (NTP on a Raspberry
    Pi, which has no RTC) moves no stamp and no staleness check.
    """
    global _epoch_offset_ns
    with _EPOCH_LOCK:
        if _epoch_offset_ns is None:
            raw = os.environ.get(EPOCH_ENV, "").strip()
            try:
                _epoch_offset_ns = int(raw) if raw else None
            except ValueError:
                _epoch_offset_ns = None
            if _epoch_offset_ns is None:
                _epoch_offset_ns = time.time_ns() - time.monotonic_ns()
                os.environ[EPOCH_ENV] = str(_epoch_offset_ns)
        return _epoch_offset_ns


def set_run_epoch_offset_ns(offset_ns: int) -> None:
    """Fix this process's run epoch (the supervisor resuming a dive's epoch); also exported to children."""
    global _epoch_offset_ns
    with _EPOCH_LOCK:
        _epoch_offset_ns = int(offset_ns)
        os.environ[EPOCH_ENV] = str(_epoch_offset_ns)


class WallClock:
    """Monotonic-based epoch clock for live operation: ``run_epoch_offset_ns() + monotonic_ns()``.

    All wall clocks of a run (every worker of one supervisor) share one epoch; ``offset_ns`` pins
    another one (tests)."""

    def __init__(self, offset_ns: int | None = None) -> None:
        self._offset = run_epoch_offset_ns() if offset_ns is None else int(offset_ns)

    @property
    def offset_ns(self) -> int:
        """``unix_ns - monotonic_ns`` this clock stamps with."""
        return self._offset

    def now_ns(self) -> int:
        return self._offset + time.monotonic_ns()

    def now_s(self) -> float:
        return self.now_ns() * 1e-9


class ManualClock:
    """A clock driven by a recording or the simulator. Thread-safe; never goes backwards."""

    def __init__(self, start_ns: int = 0) -> None:
        self._now = int(start_ns)
        self._cond = threading.Condition()

    def now_ns(self) -> int:
        with self._cond:
            return self._now

    def now_s(self) -> float:
        return self.now_ns() * 1e-9

    def set(self, t_ns: int) -> None:
        """Move time to ``t_ns``; earlier values are ignored (time is monotonic)."""
        with self._cond:
            if t_ns > self._now:
                self._now = int(t_ns)
                self._cond.notify_all()

    def advance(self, dt_ns: int) -> None:
        with self._cond:
            self._now += max(0, int(dt_ns))
            self._cond.notify_all()

    def wait_until(self, t_ns: int, timeout_s: float | None = None) -> bool:
        """Block until the clock reaches ``t_ns`` (True) or the wall timeout passes (False)."""
        with self._cond:
            return self._cond.wait_for(lambda: self._now >= t_ns, timeout=timeout_s)
