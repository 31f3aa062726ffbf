"""The autopilot clock mapped onto the run clock.

ArduSub stamps its telemetry with its own boot clock (``time_boot_ms``, ``time_usec`` since
boot). OASIS stamps every message with the measurement time on the run clock (docs/conventions.md,
"Time"), so the link estimates

    offset = t_run - t_autopilot        (nanoseconds; t_run = t_autopilot + offset)

from two kinds of evidence, both kept in a sliding window (``window_s``) so slow crystal drift
between the two clocks is followed:

1. **TIMESYNC round trips** (active). We send ``TIMESYNC(tc1=0, ts1=t0)`` with ``t0`` our run
   time; the autopilot answers ``tc1 = its boot time`` (ns), ``ts1 = t0`` echoed; we receive it
   at ``t3``. Assuming the answer was made half-way, ``offset_i = (t0 + t3)/2 - tc1`` with an error
   of at most ``rtt/2`` (``rtt = t3 - t0``). Outlier rejection: answers with ``rtt`` above
   ``max_rtt`` are discarded; of the rest, only the *fast* ones (``rtt <= min_rtt + slack``,
   slack = max(1 ms, 0.5 min_rtt)) are kept and the estimate is the **median** of their offsets.
   Queueing delays only ever lengthen a round trip, so the fastest ones carry the least error.
2. **Receipt bound** (passive). A message measured at autopilot time ``a`` cannot arrive before
   it was measured: ``t_recv >= a + offset``, so ``offset <= t_recv - a`` for every message.
   The minimum over the window is the tightest bound and equals the true offset plus the
   smallest one-way latency seen (a few ms on a UDP link). It is the estimate when no TIMESYNC
   answer exists (a .tlog replay, an autopilot that does not answer), and it caps the TIMESYNC
   estimate (a stamp is never later than the arrival of its message).

Clock-domain check: when TIMESYNC and the receipt bound disagree by more than ``consistency_s``
(a message cannot need a second to cross a tether), the TIMESYNC answers are not on the clock that
stamps the telemetry (an autopilot answering in Unix time, say) and are ignored; the receipt
bound is used and ``SyncState.source`` says "receipt (timesync inconsistent)".

A jump of the autopilot clock backwards by more than ``reboot_jump_s`` means the autopilot
rebooted: all evidence is dropped. ``to_run_ns`` returns None before any evidence; callers then
fall back to the receive time and count it.
"""

from __future__ import annotations

import threading
from collections import deque
from dataclasses import dataclass

NS = 1_000_000_000
MS = 1_000_000


@dataclass(frozen=True)
class RoundTrip:
    """One TIMESYNC exchange: run time sent/received and the autopilot's time, all ns."""

    t_send_ns: int
    t_autopilot_ns: int
    t_recv_ns: int

    @property
    def rtt_ns(self) -> int:
        return self.t_recv_ns - self.t_send_ns

    @property
    def offset_ns(self) -> int:
        # integer arithmetic: epoch nanoseconds (1.7e18) do not fit a float's 53-bit mantissa
        return (self.t_send_ns + self.t_recv_ns) // 2 - self.t_autopilot_ns


@dataclass(frozen=True)
class SyncState:
    """What the estimator believes now (for health and tests)."""

    offset_ns: int | None
    source: str  # "timesync", "receipt" or "none"
    round_trips: int  # accepted round trips in the window
    rejected: int  # round trips discarded as too slow, since start
    min_rtt_ns: int | None
    uncertainty_ns: int | None  # half the fastest round trip (timesync) or None
    resets: int  # autopilot reboots detected


class TimeSync:
    """Robust estimate of ``t_run - t_autopilot`` (see module docstring). Thread-safe."""

    def __init__(
        self,
        *,
        window_s: float = 60.0,
        max_rtt_s: float = 0.25,
        reboot_jump_s: float = 1.0,
        consistency_s: float = 1.0,
        max_samples: int = 256,
    ) -> None:
        self.consistency_ns = int(consistency_s * NS)
        self.window_ns = int(window_s * NS)
        self.max_rtt_ns = int(max_rtt_s * NS)
        self.reboot_jump_ns = int(reboot_jump_s * NS)
        self._trips: deque[RoundTrip] = deque(maxlen=max_samples)
        # receipt bounds: the minimum bound per 1 s bucket of receive time, [bucket, min_bound]
        self._bounds: deque[list[int]] = deque()
        self._last_autopilot_ns: int | None = None
        self._lock = threading.Lock()
        self.rejected = 0
        self.resets = 0
        self._cache: tuple[int | None, str] | None = None

    # evidence --------------------------------------------------------------------------------
    def observe(self, t_autopilot_ns: int, t_recv_ns: int) -> None:
        """A message stamped ``t_autopilot_ns`` (autopilot boot clock) arrived at ``t_recv_ns``."""
        with self._lock:
            self._check_reboot(t_autopilot_ns)
            bound = int(t_recv_ns) - int(t_autopilot_ns)
            bucket = int(t_recv_ns) // NS
            if self._bounds and self._bounds[-1][0] == bucket:
                self._bounds[-1][1] = min(self._bounds[-1][1], bound)
            else:
                self._bounds.append([bucket, bound])
            self._expire(int(t_recv_ns))
            self._cache = None

    def round_trip(self, t_send_ns: int, t_autopilot_ns: int, t_recv_ns: int) -> bool:
        """A TIMESYNC answer. Returns False when it was rejected (too slow, or time went backwards)."""
        trip = RoundTrip(int(t_send_ns), int(t_autopilot_ns), int(t_recv_ns))
        with self._lock:
            if trip.rtt_ns < 0 or trip.rtt_ns > self.max_rtt_ns:
                self.rejected += 1
                return False
            # (reboots are detected from telemetry stamps only: a TIMESYNC answer may be on another clock)
            self._trips.append(trip)
            self._expire(trip.t_recv_ns)
            self._cache = None
            return True

    def _check_reboot(self, t_autopilot_ns: int) -> None:
        last = self._last_autopilot_ns
        if last is not None and t_autopilot_ns < last - self.reboot_jump_ns:
            self._trips.clear()
            self._bounds.clear()
            self.resets += 1
        if last is None or t_autopilot_ns > last or t_autopilot_ns < last - self.reboot_jump_ns:
            self._last_autopilot_ns = int(t_autopilot_ns)

    def _expire(self, now_ns: int) -> None:
        horizon = now_ns - self.window_ns
        while self._trips and self._trips[0].t_recv_ns < horizon:
            self._trips.popleft()
        while len(self._bounds) > 1 and (self._bounds[0][0] + 1) * NS < horizon:
            self._bounds.popleft()

    def reset(self) -> None:
        with self._lock:
            self._trips.clear()
            self._bounds.clear()
            self._last_autopilot_ns = None
            self._cache = None

    # estimate --------------------------------------------------------------------------------
    def _fast_trips(self) -> list[RoundTrip]:
        if not self._trips:
            return []
        min_rtt = min(t.rtt_ns for t in self._trips)
        slack = max(MS, min_rtt // 2)
        return [t for t in self._trips if t.rtt_ns <= min_rtt + slack]

    def _estimate(self) -> tuple[int | None, str]:
        if self._cache is not None:
            return self._cache
        bound = min(b for _, b in self._bounds) if self._bounds else None
        fast = self._fast_trips()
        est = _median_int([t.offset_ns for t in fast]) if fast else None
        if est is not None and bound is not None and abs(est - bound) > self.consistency_ns:
            out = (bound, "receipt (timesync inconsistent)")
        elif est is not None:
            out = (est if bound is None else min(est, bound), "timesync")
        elif bound is not None:
            out = (bound, "receipt")
        else:
            out = (None, "none")
        self._cache = out
        return out

    @property
    def offset_ns(self) -> int | None:
        with self._lock:
            return self._estimate()[0]

    def to_run_ns(self, t_autopilot_ns: int, t_recv_ns: int | None = None) -> int | None:
        """Run-clock time of an autopilot stamp; never later than ``t_recv_ns`` when given."""
        off = self.offset_ns
        if off is None:
            return None
        t = int(t_autopilot_ns) + off
        return min(t, int(t_recv_ns)) if t_recv_ns is not None else t

    def state(self) -> SyncState:
        with self._lock:
            off, source = self._estimate()
            fast = self._fast_trips()
            min_rtt = min((t.rtt_ns for t in self._trips), default=None)
            return SyncState(
                off,
                source,
                len(self._trips),
                self.rejected,
                min_rtt,
                (min_rtt // 2) if (source == "timesync" and fast and min_rtt is not None) else None,
                self.resets,
            )


def _median_int(values: list[int]) -> int:
    v = sorted(values)
    mid = len(v) // 2
    return v[mid] if len(v) % 2 else (v[mid - 1] + v[mid]) // 2


class MonotonicStamps:
    """Keeps the stamps of each stream strictly increasing while the offset estimate settles.

    When a new estimate lowers the offset by more than a sample interval (start-up, a faster
    round trip), a mapped stamp could fall before the previous one of the same stream. Such a
    stamp is replaced by the previous stamp plus the autopilot's own spacing of the two samples
    (at least 1 us), capped at the arrival time when possible; each replacement is counted.
    """

    def __init__(self) -> None:
        self._last: dict[str, tuple[int, int]] = {}  # stream -> (stamp ns, autopilot ns)
        self.corrected = 0

    def fix(self, stream: str, stamp_ns: int, t_autopilot_ns: int | None, recv_ns: int) -> int:
        last = self._last.get(stream)
        if last is not None and stamp_ns <= last[0]:
            spacing = (t_autopilot_ns - last[1]) if t_autopilot_ns is not None else 0
            fixed = min(last[0] + max(spacing, 1000), recv_ns)
            stamp_ns = fixed if fixed > last[0] else last[0] + 1000
            self.corrected += 1
        self._last[stream] = (stamp_ns, t_autopilot_ns if t_autopilot_ns is not None else 0)
        return stamp_ns
