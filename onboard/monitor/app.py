"""``oasis monitor``: the link, the decoders, the dashboard, the Foxglove view and the recorder, wired.

Data path: Zenoh thread -> :meth:`MonitorApp._on_sample` (count the stream, queue the raw bytes
for the recorder, forward them to Foxglove, queue the streams that need decoding) -> decoder
thread (CDR decode, :class:`~onboard.monitor.state.MonitorState`, Foxglove views) -> main
thread (redraw at ``refresh_hz``). Sonar pings are "newest wins" for the decoder (a fan image per
ping is the most expensive view); everything else goes through a bounded queue whose overflow is
counted.
"""

from __future__ import annotations

import contextlib
import logging
import queue
import threading
import time
from collections.abc import Iterator
from typing import Any

from onboard.bus import types as msgs
from onboard.config import OasisConfig
from onboard.monitor.dashboard import DashboardInput, Screen, render
from onboard.monitor.link import VehicleLink, topside_zenoh
from onboard.monitor.recorder import TopsideRecorder
from onboard.monitor.state import MonitorState, StreamTable

log = logging.getLogger("oasis.monitor")

# streams the dashboard decodes (health/* too)
DASHBOARD_STREAMS = frozenset(
    {
        "nav/odometry",
        "nav/corrected",
        "map/landmarks",
        "autopilot/output",
        "perception/objects",
        "perception/measurements",
        "dvl/velocity",
    }
)
# streams only the Foxglove views decode
VIEW_STREAMS = frozenset({"camera/image", "sonar/ping"})
NEWEST_WINS = frozenset({"sonar/ping"})


class _EventHandler(logging.Handler):
    """Log records as dashboard warning events (stderr is the dashboard while it runs)."""

    def __init__(self, state: MonitorState) -> None:
        super().__init__(logging.WARNING)
        self.state = state

    def emit(self, record: logging.LogRecord) -> None:
        try:
            self.state.event(
                "error" if record.levelno >= logging.ERROR else "warn", f"{record.name}: {record.getMessage()}"
            )
        except Exception:  # never let logging break the dashboard
            pass


@contextlib.contextmanager
def _logs_into(state: MonitorState, active: bool) -> Iterator[None]:
    if not active:
        yield
        return
    root = logging.getLogger()
    saved = root.handlers[:]
    root.handlers = [_EventHandler(state)]
    try:
        yield
    finally:
        root.handlers = saved


class MonitorApp:
    def __init__(
        self,
        config: OasisConfig,
        *,
        connect: list[str] | None = None,
        mode: str | None = None,
        foxglove: bool = False,
        foxglove_host: str | None = None,
        foxglove_port: int | None = None,
        record: str | None = None,
    ) -> None:
        self.config = config
        self.started = time.monotonic()
        self.streams = StreamTable()
        self.state = MonitorState(config.monitor.stale_after_s)
        self._queue: queue.Queue[tuple[str, Any, bytes, float, int]] = queue.Queue(maxsize=1000)
        self._latest: dict[str, tuple[str, Any, bytes, float, int]] = {}
        self._latest_lock = threading.Lock()
        self._wake = threading.Event()
        self._stop = threading.Event()
        self.stop_requested = False  # set by request_stop(), e.g. from a signal handler
        self.decode_dropped = 0
        self.render_failures = 0
        self.bridge: Any = None
        if foxglove:
            from onboard.monitor.foxglove_bridge import FoxgloveBridge  # optional extra (foxglove-sdk)

            host = foxglove_host or config.monitor.foxglove_host
            port = config.monitor.foxglove_port if foxglove_port is None else foxglove_port
            self.bridge = FoxgloveBridge(config, host, port)
        self.recorder: Any = None
        zcfg = topside_zenoh(config, connect=connect, mode=mode)
        if record:
            self.recorder = TopsideRecorder(record, vehicle=config.vehicle.id, endpoint=", ".join(zcfg.connect))
        self.link = VehicleLink(config, zcfg, self._on_sample)
        self._decoder = threading.Thread(target=self._decode_loop, name="oasis-monitor-decode", daemon=True)
        self._events_forwarded = 0
        self._next_tick = 0.0

    # --- Zenoh thread --------------------------------------------------------------------------
    def _on_sample(self, spec: Any, name: str, payload: Any) -> None:
        now = time.monotonic()
        payload = bytes(payload)
        stamp = self.streams.observe(name, payload, now)
        if self.recorder is not None:
            self.recorder.put(name, payload, stamp)
        if self.bridge is not None:
            try:
                self.bridge.raw(name, spec.msgtype, payload, stamp or time.time_ns())
            except Exception as exc:
                self.bridge.failed += 1
                self.bridge.last_error = str(exc)
        wanted = (
            name in DASHBOARD_STREAMS
            or name.startswith("health/")
            or (self.bridge is not None and name in VIEW_STREAMS)
        )
        if not wanted:
            return
        item = (name, spec, payload, now, stamp or time.time_ns())
        if name in NEWEST_WINS:
            with self._latest_lock:
                self._latest[name] = item
            self._wake.set()
            return
        try:
            self._queue.put_nowait(item)
            self._wake.set()
        except queue.Full:
            self.decode_dropped += 1

    # --- decoder thread ------------------------------------------------------------------------
    def _decode_one(self, item: tuple[str, Any, bytes, float, int]) -> None:
        name, spec, payload, rx, stamp = item
        try:
            msg = msgs.decode(payload, spec.msgtype)
        except Exception:
            self.state.decode_failures += 1
            return
        try:
            self.state.update(name, msg, rx)
        except Exception as exc:  # a message with odd contents: count, never die
            self.state.decode_failures += 1
            log.debug("state update for %s failed: %s", name, exc)
        if self.bridge is not None:
            self.bridge.handle(name, msg, stamp)

    def _decode_loop(self) -> None:
        while not self._stop.is_set():
            self._wake.wait(0.2)
            self._wake.clear()
            while True:
                try:
                    item = self._queue.get_nowait()
                except queue.Empty:
                    break
                self._decode_one(item)
            with self._latest_lock:
                latest, self._latest = self._latest, {}
            for item in latest.values():
                self._decode_one(item)

    # --- main thread ---------------------------------------------------------------------------
    def start(self) -> MonitorApp:
        self._decoder.start()
        self.link.start()
        return self

    def poll(self) -> None:
        """Time-based checks, Foxglove periodic output, warning forwarding (call ~refresh_hz)."""
        now = time.monotonic()
        self.state.check(now, self.streams)
        if self.bridge is not None:
            events = self.state.snapshot()["events"]
            for ev in events[self._events_forwarded :] if len(events) >= self._events_forwarded else events:
                self.bridge.warn(ev.level, ev.text, int(ev.wall_s * 1e9))
            self._events_forwarded = len(events)
            if now >= self._next_tick:
                self._next_tick = now + 1.0
                self.bridge.tick(time.time_ns())

    def frame_input(self) -> DashboardInput:
        extras = []
        if self.bridge is not None:
            extras.append(f"foxglove {self.bridge.url} (foxglove.sdk.v1)")
        if self.recorder is not None:
            extras.append(
                f"recording {self.recorder.path}: {self.recorder.count} msgs, "
                f"{self.recorder.bytes / 1e6:.1f} MB"
                + (f", {self.recorder.dropped} dropped" if self.recorder.dropped else "")
            )
        counters = self.link.counters()
        gaps = counters.gaps if counters is not None else 0
        if gaps:
            extras.append(f"{gaps} messages lost in transit")
        if self.decode_dropped or self.state.decode_failures:
            extras.append(f"decode: {self.decode_dropped} dropped, {self.state.decode_failures} failed")
        return DashboardInput(
            vehicle=self.config.vehicle.id,
            endpoint=self.link.endpoint,
            link_state=self.link.state,
            link_losses=self.link.losses,
            link_returns=self.link.returns,
            state=self.state.snapshot(),
            streams=self.streams.snapshot(),
            now=time.monotonic(),
            started=self.started,
            last_rx=self.streams.last_rx,
            stale_after_s=self.config.monitor.stale_after_s,
            gaps=gaps,
            extras=extras,
        )

    def run(
        self,
        *,
        duration_s: float | None = None,
        once: bool = False,
        color: bool | None = None,
        screen: Screen | None = None,
    ) -> int:
        """Redraw until interrupted (or for ``duration_s``). ``once``: one frame after the first data."""
        period = 1.0 / self.config.monitor.refresh_hz
        end = None if duration_s is None else time.monotonic() + duration_s
        if once:
            deadline = time.monotonic() + (duration_s or 5.0)
            while time.monotonic() < deadline and not self.state.snapshot()["health"]:
                time.sleep(0.1)
            time.sleep(min(1.0, max(0.0, deadline - time.monotonic())))
            self.poll()
            scr = screen or Screen(alternate=False, color=color)
            cols, rows = scr.size()
            if not scr.tty:
                rows = max(rows, 64)  # a log or a pipe: show everything
            scr.draw(render(self.frame_input(), cols - 1, rows - 1, color=scr.color))
            return 0 if self.streams.total else 3
        scr = screen or Screen(color=color)
        with scr, _logs_into(self.state, scr.tty):
            while (end is None or time.monotonic() < end) and not self.stop_requested:
                try:
                    self.poll()
                    cols, rows = scr.size()
                    scr.draw(render(self.frame_input(), cols - 1, rows - 1, color=scr.color))
                except Exception as exc:  # the dashboard must outlive any odd message or state
                    self.render_failures += 1
                    log.exception("dashboard frame failed")
                    scr.draw([f"oasis monitor: frame failed ({exc.__class__.__name__}: {exc}); retrying"])
                time.sleep(period)
        return 0

    def request_stop(self) -> None:
        """Make run() return after its current frame. Safe in a signal handler: it only sets a flag (no lock,
        no exception raised into whatever native zenoh call the main thread happens to be in)."""
        self.stop_requested = True

    def close(self) -> None:
        self._stop.set()
        self._wake.set()
        self.link.stop()
        if self._decoder.is_alive():
            self._decoder.join(2.0)
        if self.recorder is not None:
            self.recorder.close()
        if self.bridge is not None:
            self.bridge.close()
