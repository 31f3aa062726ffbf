"""Republish a recording on the bus (``oasis replay``).

Payloads are put back on their original keys byte for byte (``Publisher.put_raw``), in
``log_time`` order (the measurement stamps). Timing:

- default: original timing, ``rate`` x real time (``rate=2`` twice as fast; ``rate=0`` as fast
  as possible);
- ``lockstep``: before each message, wait until every lockstep BusNode has handled everything
  published so far (onboard/bus/lockstep.py), optionally also capped at ``rate``.

``start_s`` skips that many seconds from the start of the recording (seek), ``duration_s``
stops after that much recording time; ``streams``/``exclude`` select what is replayed (e.g.
only the driver streams, so a live pipeline recomputes the rest). The replay clock (a
ManualClock, when the bus has one) is set to each message's log time before it is published,
and the same time goes out on ``@lockstep/clock`` so other processes can follow it.
"""

from __future__ import annotations

import fnmatch
import logging
import threading
import time
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from drivers.record.recorder import registry_stream
from onboard.bus.recording import RecordingReader
from onboard.bus.streams import admin_key

log = logging.getLogger("oasis.replay")
NS = 1_000_000_000


@dataclass
class ReplayStats:
    published: Counter = field(default_factory=Counter)
    skipped: Counter = field(default_factory=Counter)  # not registry streams / filtered out
    first_ns: int = 0
    last_ns: int = 0
    wall_s: float = 0.0
    lockstep_waits: int = 0
    lockstep_timeouts: int = 0

    @property
    def total(self) -> int:
        return sum(self.published.values())


def _selected(name: str, include: list[str] | None, exclude: list[str] | None) -> bool:
    if include and not any(fnmatch.fnmatchcase(name, pat) for pat in include):
        return False
    return not (exclude and any(fnmatch.fnmatchcase(name, pat) for pat in exclude))


class Replayer:
    """Replays ``path`` on ``bus`` (see module docstring)."""

    def __init__(
        self,
        bus: Any,
        path: str | Path,
        *,
        rate: float = 1.0,
        start_s: float = 0.0,
        duration_s: float | None = None,
        streams: list[str] | None = None,
        exclude: list[str] | None = None,
        lockstep: Any = None,
        clock_step_s: float = 0.01,
        warmup_s: float = 1.0,
    ) -> None:
        self.bus = bus
        self.path = Path(path)
        self.rate = rate
        self.start_s = start_s
        self.duration_s = duration_s
        self.include = streams
        self.exclude = exclude
        self.lockstep = lockstep
        self.clock_step_ns = int(clock_step_s * NS)
        self.warmup_s = warmup_s
        self.stats = ReplayStats()
        self._pubs: dict[str, Any] = {}
        self.reader = RecordingReader(self.path)
        t0, t1 = self.reader.time_range_ns()
        self.recording_start_ns, self.recording_end_ns = t0, t1
        self._clock_pub = (
            bus.session.declare_publisher(admin_key(bus.vehicle, "lockstep/clock"), express=True)
            if lockstep is None
            else None
        )
        self.position_ns = t0

    @property
    def duration_ns(self) -> int:
        return self.recording_end_ns - self.recording_start_ns

    def _publisher(self, name: str) -> Any:
        pub = self._pubs.get(name)
        if pub is None:
            spec = registry_stream(name)
            params = {}
            if spec.params:
                template, concrete = spec.name.split("/"), name.split("/")
                params = {t[1:-1]: c for t, c in zip(template, concrete) if t.startswith("{")}
            # At max speed nothing paces the publisher: BLOCK so that every message arrives.
            pub = self._pubs[name] = self.bus.publisher(spec.name, lossless=self.rate <= 0, **params)
        return pub

    def prepare(self) -> list[str]:
        """Declare a publisher for every selected stream of the recording (so subscribers can
        match before the first message) and return their names."""
        names = []
        for name in self.reader.streams():
            if not _selected(name, self.include, self.exclude):
                continue
            try:
                self._publisher(name)
                names.append(name)
            except KeyError:
                log.warning("replay: %s is not a registry stream; skipped", name)
        return names

    def _set_clock(self, t_ns: int, last_clock: int | None) -> int | None:
        setter = getattr(self.bus.clock, "set", None)
        if callable(setter):
            setter(t_ns)
        if last_clock is not None and t_ns - last_clock < self.clock_step_ns:
            return last_clock
        if self.lockstep is not None:
            self.lockstep.publish_clock(t_ns)
            self.lockstep.wait_quiescent()
        elif self._clock_pub is not None:
            self._clock_pub.put(t_ns.to_bytes(8, "little", signed=True))
        return t_ns

    def run(self, stop: threading.Event | None = None) -> ReplayStats:
        """Replay to the end (or ``stop``). Returns the counts."""
        stop = stop or threading.Event()
        self.prepare()
        if self.warmup_s > 0 and stop.wait(self.warmup_s):
            return self.stats
        start_ns = self.recording_start_ns + int(self.start_s * NS)
        end_ns = start_ns + int(self.duration_s * NS) if self.duration_s is not None else None
        wall0: float | None = None
        t_first: int | None = None
        last_clock: int | None = None
        t_wall_start = time.monotonic()
        for m in self.reader.messages(start_ns=start_ns, end_ns=end_ns):
            if stop.is_set():
                break
            if not _selected(m.stream, self.include, self.exclude):
                self.stats.skipped[m.stream] += 1
                continue
            try:
                pub = self._publisher(m.stream)
            except KeyError:
                self.stats.skipped[m.stream] += 1
                continue
            if t_first is None:
                t_first, wall0 = m.log_time_ns, time.monotonic()
                self.stats.first_ns = m.log_time_ns
            if self.rate > 0:
                due = wall0 + (m.log_time_ns - t_first) / NS / self.rate  # type: ignore[operator]
                delay = due - time.monotonic()
                if delay > 0 and stop.wait(delay):
                    break
            last_clock = self._set_clock(m.log_time_ns, last_clock)
            if self.lockstep is not None:
                self.lockstep.wait_quiescent()
            pub.put_raw(m.payload)
            if self.lockstep is not None:
                self.lockstep.note_sent(m.stream)
            self.stats.published[m.stream] += 1
            self.stats.last_ns = self.position_ns = m.log_time_ns
        if self.lockstep is not None and not stop.is_set():
            self.lockstep.wait_quiescent()  # let the consumers finish the last message
            self.stats.lockstep_waits = self.lockstep.waits
            self.stats.lockstep_timeouts = self.lockstep.timeouts
        self.stats.wall_s = time.monotonic() - t_wall_start
        return self.stats

    def status_line(self) -> str:
        done = (self.position_ns - self.recording_start_ns) / NS
        mode = "lockstep" if self.lockstep is not None else ("max speed" if self.rate <= 0 else f"x{self.rate:g}")
        return f"REPLAY {done:8.1f} / {self.duration_ns / NS:.1f} s  {self.stats.total} msgs  ({mode})"

    def close(self) -> None:
        self.reader.close()
        for pub in self._pubs.values():
            pub.close()
        if self._clock_pub is not None:
            try:
                self._clock_pub.undeclare()
            except Exception:
                pass
