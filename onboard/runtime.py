"""How processing components run: live on the bus, or in lockstep from a recording.

A component is a plain object with a pure-ish core, independent of Zenoh:

    class Mapper:
        name = "mapper"
        inputs = ("nav/odometry", "perception/measurements")
        def handle(self, stream: str, msg) -> list[Output]: ...   # outputs to publish
        def tick(self, now_ns: int) -> list[Output]: ...          # optional, periodic outputs

``Output`` is ``(stream_name, msg)``; parameterised streams use the concrete name
(``health/mapper``). The same object then runs two ways:

- :class:`BusNode` (live, ``oasis run``): one worker thread per component fed by bounded
  queues of its input subscriptions (oldest dropped and counted when it falls behind),
  outputs published on the bus, health published at 1 Hz on ``health/<name>``.
- :class:`LockstepPipeline` (offline evaluation): messages are fed in stamp order through a
  list of components, outputs routed to the components that consume them, nothing dropped.

Components never see each other, only messages.
"""

from __future__ import annotations

import heapq
import itertools
import enum
import logging
import queue
import threading
import time
from collections import deque
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, field
from typing import Any, Protocol, runtime_checkable

import numpy as np

from onboard.bus import types as msgs
from onboard.bus.lockstep import LockstepAgent
from onboard.bus.streams import STREAMS
from onboard.bus.streams import stream as lookup_stream

log = logging.getLogger("oasis.runtime")

Output = tuple[str, Any]


class HealthState(enum.IntEnum):
    """A unit's health, the ``state`` of every ``health/<name>`` message (Health.msg: uint8, same numbers)."""

    OK = 0
    DEGRADED = 1
    ERROR = 2
    STARTING = 3
    STOPPED = 4


# the short names the code uses (the same enum members)
HEALTH_OK, HEALTH_DEGRADED, HEALTH_ERROR = HealthState.OK, HealthState.DEGRADED, HealthState.ERROR
HEALTH_STARTING, HEALTH_STOPPED = HealthState.STARTING, HealthState.STOPPED


def health_name(state: int) -> str:
    """``"OK"``, ``"DEGRADED"``, ... of a Health ``state``; ``"state N"`` for a number no version defines."""
    try:
        return HealthState(int(state)).name
    except ValueError:
        return f"state {state}"


_CLOCK_ITEM = "@clock"  # lockstep replay-clock item in a BusNode queue (onboard/bus/lockstep.CLOCK)
_LOCKSTEP_PUT_TIMEOUT_S = 30.0


@runtime_checkable
class Component(Protocol):
    name: str
    inputs: tuple[str, ...]

    def handle(self, stream: str, msg: Any) -> list[Output]: ...


@dataclass
class HealthTracker:
    """Counts, rates and latency of one component, rendered as a ``Health`` message."""

    component: str
    inputs: tuple[str, ...] = ()
    window_s: float = 5.0
    processed: int = 0
    dropped: int = 0
    failed: int = 0
    last_error: str = ""
    state: int = HEALTH_STARTING
    status: str = "starting"
    _arrivals: dict[str, deque] = field(default_factory=dict)
    _latencies: deque = field(default_factory=lambda: deque(maxlen=200))

    def arrived(self, stream: str, now_s: float) -> None:
        self._arrivals.setdefault(stream, deque(maxlen=2000)).append(now_s)

    def done(self, latency_s: float) -> None:
        self.processed += 1
        self.latency(latency_s)

    def latency(self, latency_s: float) -> None:
        """One latency sample (s) for the median in the report, without counting an item."""
        self._latencies.append(latency_s)

    def error(self, message: str) -> None:
        self.failed += 1
        self.last_error = message

    def rate(self, stream: str, now_s: float) -> float:
        q = self._arrivals.get(stream)
        if not q:
            return 0.0
        while q and q[0] < now_s - self.window_s:
            q.popleft()
        return len(q) / self.window_s

    def message(self, stamp_ns: int, now_s: float) -> Any:
        lat = float(np.median(self._latencies)) * 1e3 if self._latencies else 0.0
        return msgs.Health(
            header=msgs.header(stamp_ns),
            component=self.component,
            state=self.state,
            status=self.status,
            input_names=list(self.inputs),
            input_rates_hz=msgs.f32([self.rate(s, now_s) for s in self.inputs]),
            latency_ms=lat,
            processed=self.processed,
            dropped=self.dropped,
            failed=self.failed,
            last_error=self.last_error,
        )


def _resolve(stream_name: str) -> str:
    """Registry name of a concrete stream name (``health/mapper`` -> ``health/{component}``)."""
    if stream_name in STREAMS:
        return stream_name
    for s in STREAMS.values():
        if s.matches(stream_name):
            return s.name
    lookup_stream(stream_name)  # raises KeyError with the list
    return stream_name


class BusNode:
    """Runs one component live on a :class:`onboard.bus.Bus`.

    ``lockstep=True`` joins the lockstep replay protocol (onboard/bus/lockstep.py): inputs are
    never dropped (a full queue blocks the subscriber instead), handled/published counts are
    acknowledged to ``oasis replay --lockstep``, and ``tick``/health run on the replay clock.
    """

    def __init__(
        self,
        bus: Any,
        component: Any,
        *,
        queue_size: int = 32,
        tick_hz: float = 0.0,
        health_hz: float = 1.0,
        lockstep: bool = False,
    ) -> None:
        self.bus = bus
        self.component = component
        self.health = HealthTracker(component.name, tuple(component.inputs))
        self._queue: queue.Queue[tuple[str, Any, float]] = queue.Queue(maxsize=queue_size)
        self._publishers: dict[str, Any] = {}
        self._stop = threading.Event()
        self._tick_period = 1.0 / tick_hz if tick_hz > 0 else 0.0
        self._health_period = 1.0 / health_hz if health_hz > 0 else 0.0
        self._subs = [self._subscribe(s) for s in component.inputs]
        self._lockstep: Any = None
        if lockstep:
            self._next_tick_ns: int | None = None
            self._next_health_ns: int | None = None
            self._lockstep = LockstepAgent(bus, component.name, tuple(component.inputs), self._enqueue_for(_CLOCK_ITEM))
        self._thread = threading.Thread(target=self._loop, name=f"oasis-{component.name}", daemon=True)
        self.last_beat = time.monotonic()

    def _subscribe(self, stream_name: str) -> Any:
        """Subscribe to a registered or concrete stream name; ``health/*`` takes every component's."""
        registry = _resolve(stream_name)
        if registry == stream_name:
            return self.bus.subscribe(stream_name, self._enqueue_for(stream_name))
        template, concrete = registry.split("/"), stream_name.split("/")
        params = {t[1:-1]: c for t, c in zip(template, concrete) if t.startswith("{")}
        return self.bus.subscribe(registry, self._enqueue_for(stream_name), **params)

    def _enqueue_for(self, stream_name: str) -> Callable[[Any], None]:
        def enqueue(msg: Any) -> None:
            now = time.monotonic()
            self.health.arrived(stream_name, now)
            item = (stream_name, msg, now)
            if self._lockstep is not None:
                try:  # lockstep: wait for room rather than drop (the replayer paces the input)
                    self._queue.put(item, timeout=_LOCKSTEP_PUT_TIMEOUT_S)
                    return
                except queue.Full:
                    pass
            while True:
                try:
                    self._queue.put_nowait(item)
                    return
                except queue.Full:
                    try:
                        self._queue.get_nowait()
                        self.health.dropped += 1
                    except queue.Empty:
                        pass

        return enqueue

    def publish(self, outputs: Iterable[Output]) -> None:
        for name, msg in outputs:
            pub = self._publishers.get(name)
            if pub is None:
                registry = lookup_stream(_resolve(name))
                params = {}
                if registry.params:
                    template, concrete = registry.name.split("/"), name.split("/")
                    params = {t[1:-1]: c for t, c in zip(template, concrete) if t.startswith("{")}
                pub = self._publishers[name] = self.bus.publisher(registry.name, **params)
            pub.put(msg)
            if self._lockstep is not None:
                self._lockstep.published_one(name)

    def start(self) -> BusNode:
        self.health.state, self.health.status = HEALTH_OK, "running"
        self._thread.start()
        return self

    def _loop(self) -> None:
        next_tick = next_health = time.monotonic()
        comp = self.component
        while not self._stop.is_set():
            self.last_beat = time.monotonic()
            try:
                name, msg, arrived = self._queue.get(timeout=0.05)
            except queue.Empty:
                name = None
            if name == _CLOCK_ITEM:
                self._on_replay_clock(int(msg))
            elif name is not None:
                try:
                    self.publish(comp.handle(name, msg))
                    self.health.done(time.monotonic() - arrived)
                except Exception as exc:  # a bad input must not kill the component
                    self.health.error(f"{name}: {exc.__class__.__name__}: {exc}")
                    log.exception("%s failed on %s", comp.name, name)
            if self._lockstep is not None:
                if name is not None:
                    self._lockstep.handled_one(name, idle=self._queue.empty())
                continue  # lockstep: tick and health follow the replay clock (_on_replay_clock)
            now = time.monotonic()
            if self._tick_period and now >= next_tick and hasattr(comp, "tick"):
                next_tick = now + self._tick_period
                try:
                    self.publish(comp.tick(self.bus.clock.now_ns()))
                except Exception as exc:
                    self.health.error(f"tick: {exc.__class__.__name__}: {exc}")
                    log.exception("%s tick failed", comp.name)
            if self._health_period and now >= next_health:
                next_health = now + self._health_period
                self.publish_health(now)

    def _on_replay_clock(self, t_ns: int) -> None:
        """Lockstep: the replay clock moved to ``t_ns``: follow it, run the ticks and health now due."""
        setter = getattr(self.bus.clock, "set", None)
        if callable(setter):
            setter(t_ns)
        comp = self.component
        if self._tick_period and hasattr(comp, "tick"):
            period = int(self._tick_period * 1e9)
            if self._next_tick_ns is None:
                self._next_tick_ns = t_ns
            while self._next_tick_ns <= t_ns:
                tick_at, self._next_tick_ns = self._next_tick_ns, self._next_tick_ns + period
                try:
                    self.publish(comp.tick(tick_at))
                except Exception as exc:
                    self.health.error(f"tick: {exc.__class__.__name__}: {exc}")
                    log.exception("%s tick failed", comp.name)
        if self._health_period:
            if self._next_health_ns is None or t_ns >= self._next_health_ns:
                self._next_health_ns = t_ns + int(self._health_period * 1e9)
                self.publish_health()

    def publish_health(self, now: float | None = None) -> None:
        now = time.monotonic() if now is None else now
        extra = getattr(self.component, "health_status", None)
        if callable(extra):
            state, status = extra()
            self.health.state, self.health.status = state, status
        self.publish([(f"health/{self.component.name}", self.health.message(self.bus.clock.now_ns(), now))])

    def stop(self, timeout: float = 2.0) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout)
        if self._lockstep is not None:
            self._lockstep.close()
        for sub in self._subs:
            sub.close()
        for pub in self._publishers.values():
            pub.close()


class HealthPublisher:
    """Publishes the health of a loop that is not a :class:`BusNode` (a driver) at 1 Hz.

    The publishing runs on its own thread, but only while the watched loop calls :meth:`beat`:
    when the loop has not beaten for ``stall_after_s`` nothing is published any more, so the
    supervisor sees the health stop and restarts the process. A hung driver is never kept alive
    by this thread. Counts go into :attr:`tracker` (a :class:`HealthTracker`)::

        with HealthPublisher(bus, "driver_dvl", inputs=("dvl/velocity",)) as health:
            while not stop.is_set():
                health.beat()                                  # every loop iteration
                ...                                            # read, decode, publish
                health.tracker.arrived("dvl/velocity", time.monotonic())
                health.tracker.processed += 1                  # or .error(text), .dropped += 1
                health.set_state(HEALTH_DEGRADED, "no bottom lock")

    ``status`` (optional) is called before each report and returns ``(state, text)``, like a
    component's ``health_status()``. ``tracker`` (optional) is one the loop already counts into
    (the drivers' :class:`HealthTracker`, drivers/loop.py); ``inputs`` are then its own. On
    :meth:`stop` a final ``STOPPED`` report is sent.
    """

    def __init__(
        self,
        bus: Any,
        name: str,
        inputs: tuple[str, ...] = (),
        *,
        hz: float = 1.0,
        stall_after_s: float = 5.0,
        status: Callable[[], tuple[int, str]] | None = None,
        tracker: HealthTracker | None = None,
    ) -> None:
        self.bus = bus
        if tracker is None:
            tracker = HealthTracker(name, tuple(inputs))
            tracker.state, tracker.status = HEALTH_OK, "running"
        self.tracker = tracker
        self.period_s = 1.0 / hz
        self.stall_after_s = stall_after_s
        self._status = status
        self._pub = bus.publisher("health/{component}", component=name)
        self._stop = threading.Event()
        self._last_beat = time.monotonic()
        self._stalled = False
        self._thread = threading.Thread(target=self._loop, name=f"oasis-health-{name}", daemon=True)

    def beat(self) -> None:
        """The watched loop made progress."""
        self._last_beat = time.monotonic()

    def set_state(self, state: int, status: str) -> None:
        self.tracker.state, self.tracker.status = state, status

    def start(self) -> HealthPublisher:
        self.beat()
        self._thread.start()
        return self

    def publish_now(self) -> bool:
        """Publish one report unless the loop is stalled; returns whether it was published."""
        now = time.monotonic()
        stalled_s = now - self._last_beat
        if stalled_s > self.stall_after_s:
            if not self._stalled:
                log.warning("%s: loop stalled for %.1f s; withholding health", self.tracker.component, stalled_s)
            self._stalled = True
            return False
        self._stalled = False
        if self._status is not None:
            try:
                self.tracker.state, self.tracker.status = self._status()
            except Exception as exc:
                self.tracker.error(f"health_status: {exc.__class__.__name__}: {exc}")
        try:
            self._pub.put(self.tracker.message(self.bus.clock.now_ns(), now))
        except Exception as exc:  # a closing bus must not kill the caller
            log.warning("%s: health publish failed: %s", self.tracker.component, exc)
            return False
        return True

    def _loop(self) -> None:
        while not self._stop.wait(self.period_s):
            self.publish_now()

    def stop(self) -> None:
        """Stop publishing; send a last STOPPED report."""
        if self._stop.is_set():
            return
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(self.period_s + 1.0)
        self.tracker.state, self.tracker.status = HEALTH_STOPPED, "stopped"
        self.beat()
        self._status = None
        self.publish_now()
        self._pub.close()

    def __enter__(self) -> HealthPublisher:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()


@dataclass(order=True)
class _Queued:
    stamp_ns: int
    seq: int
    stream: str = field(compare=False)
    msg: Any = field(compare=False)


class LockstepPipeline:
    """Feeds recorded messages in stamp order through components; nothing is dropped.

    Outputs are routed to every component whose ``inputs`` include them, before the next
    recorded message with a later stamp. ``taps`` see every message (inputs and outputs), which
    is how an evaluation collects trajectories and maps. ``tick_hz`` calls ``tick`` on the
    components at that rate of the recording's clock.
    """

    def __init__(self, components: list[Any], *, tick_hz: float = 10.0) -> None:
        self.components = components
        self.taps: list[Callable[[str, int, Any], None]] = []
        self._routes: dict[str, list[Any]] = {}
        for c in components:
            for s in c.inputs:
                self._routes.setdefault(s, []).append(c)
        self._tick_ns = int(1e9 / tick_hz) if tick_hz > 0 else 0
        self.health = {c.name: HealthTracker(c.name, tuple(c.inputs)) for c in components}

    def _dispatch(
        self, stream_name: str, stamp_ns: int, msg: Any, pending: list[_Queued], counter: Iterator[int]
    ) -> None:
        for tap in self.taps:
            tap(stream_name, stamp_ns, msg)
        for comp in self._routes.get(stream_name, ()):
            t0 = time.perf_counter()
            try:
                outputs = comp.handle(stream_name, msg)
            except Exception as exc:
                self.health[comp.name].error(f"{stream_name}: {exc.__class__.__name__}: {exc}")
                log.exception("%s failed on %s", comp.name, stream_name)
                continue
            self.health[comp.name].done(time.perf_counter() - t0)
            for out_name, out_msg in outputs:
                out_stamp = _stamp_or(out_msg, stamp_ns)
                heapq.heappush(pending, _Queued(max(out_stamp, stamp_ns), next(counter), out_name, out_msg))

    def run(self, messages: Iterable[tuple[str, int, Any]], progress: Callable[[int], None] | None = None) -> None:
        """Process ``(stream, stamp_ns, msg)`` tuples (in stamp order) to the end."""
        pending: list[_Queued] = []
        counter = itertools.count()
        next_tick: int | None = None
        n = 0
        for stream_name, stamp_ns, msg in messages:
            while pending and pending[0].stamp_ns <= stamp_ns:
                q = heapq.heappop(pending)
                self._dispatch(q.stream, q.stamp_ns, q.msg, pending, counter)
            if self._tick_ns:
                if next_tick is None:
                    next_tick = stamp_ns
                while next_tick <= stamp_ns:
                    self._tick(next_tick, pending, counter)
                    next_tick += self._tick_ns
            self._dispatch(stream_name, stamp_ns, msg, pending, counter)
            n += 1
            if progress is not None:
                progress(n)
        while pending:
            q = heapq.heappop(pending)
            self._dispatch(q.stream, q.stamp_ns, q.msg, pending, counter)

    def _tick(self, now_ns: int, pending: list[_Queued], counter: Iterator[int]) -> None:
        for comp in self.components:
            tick = getattr(comp, "tick", None)
            if tick is None:
                continue
            for out_name, out_msg in tick(now_ns):
                heapq.heappush(pending, _Queued(now_ns, next(counter), out_name, out_msg))
        while pending and pending[0].stamp_ns <= now_ns:
            q = heapq.heappop(pending)
            self._dispatch(q.stream, q.stamp_ns, q.msg, pending, counter)


def _stamp_or(msg: Any, default: int) -> int:
    h = getattr(msg, "header", None)
    if h is None:
        return default
    return msgs.ns_from_time(h.stamp)
