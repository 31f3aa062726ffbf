"""STATUSTEXT to the pilot when a sensor or a processing stage degrades, and when it recovers.

:class:`HealthAlerts` is a component (``health_alerts``) that watches ``health/*`` and speaks
through the process's :class:`~drivers.ardusub.link.ArduSubLink`, which the worker hands to it
(``factory(config, link)``, onboard/service/factories.py), so it runs in the same process as the
ArduSub driver and the MAVLink output (``[run] colocate``).

Who says what (no duplicate messages to the pilot):

- here: the sensors (every ``driver_*``: sonar, DVL, camera, autopilot telemetry) and the
  perception/fusion stages -- degraded, error, lost (health stopped) and recovered; for the
  estimators (``ekf``, ``mapper``) only *lost* and *back* (the process hung or crashed);
- the MAVLink output (``autopilot_output``) announces the estimate itself: position output held
  or resumed because the estimate is stale, NaN or too uncertain. Its own health and that of
  this component and of the supervisor are ignored here.

A condition must last ``debounce_s`` before it is announced and a recovery ``recover_s``, so a
flapping sensor does not flood the pilot's screen; announcements are rate limited and a bounded
backlog keeps the newest. Texts fit MAVLink's 50-character STATUSTEXT field.
"""

from __future__ import annotations

import logging
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from drivers.ardusub.link import CONNECTED, ArduSubLink
from drivers.ardusub.link import LOST as LINK_LOST
from onboard.runtime import HEALTH_DEGRADED, HEALTH_OK, HEALTH_STARTING, HEALTH_STOPPED

log = logging.getLogger("oasis.alerts")

# MAV_SEVERITY
SEVERITY_CRITICAL, SEVERITY_ERROR, SEVERITY_WARNING, SEVERITY_NOTICE, SEVERITY_INFO = 2, 3, 4, 5, 6
STATUSTEXT_LEN = 50
DELIVERY_MARGIN_NS = 500_000_000  # a heartbeat this long after a send confirms the link carried it

# health name -> (what the pilot calls it, announce degraded/error states too)
WATCHED: dict[str, tuple[str, bool]] = {
    "driver_oculus": ("sonar", True),
    "driver_dvl": ("DVL", True),
    "driver_camera": ("camera", True),
    "driver_ardusub": ("AP telemetry", True),
    "perception": ("perception", True),
    "fusion": ("fusion", True),
    "ekf": ("odometry EKF", False),  # estimate quality: announced by autopilot_output
    "mapper": ("SLAM mapper", False),
}
IGNORED = ("autopilot_output", "health_alerts", "supervisor")

OK, DEGRADED, ERROR, LOST = "ok", "degraded", "error", "lost"
_RANK = {OK: 0, DEGRADED: 1, ERROR: 2, LOST: 3}
_SEVERITY = {DEGRADED: SEVERITY_WARNING, ERROR: SEVERITY_ERROR, LOST: SEVERITY_CRITICAL, OK: SEVERITY_INFO}


def fit(text: str, limit: int = STATUSTEXT_LEN) -> str:
    """One line of at most ``limit`` characters (ASCII, as ground stations show it)."""
    flat = " ".join(text.split()).encode("ascii", "replace").decode("ascii")
    return flat if len(flat) <= limit else flat[: limit - 1] + "~"


@dataclass
class _Unit:
    label: str
    details: bool
    observed: str = OK
    observed_since: float = 0.0
    status: str = ""
    announced: str = OK
    last_seen: float | None = None


class AlertPolicy:
    """Decides which STATUSTEXT messages to send from a stream of health reports (pure logic)."""

    def __init__(
        self,
        *,
        health_timeout_s: float = 5.0,
        debounce_s: float = 2.0,
        recover_s: float = 3.0,
        watched: dict[str, tuple[str, bool]] | None = None,
    ) -> None:
        self.health_timeout_s = health_timeout_s
        self.debounce_s = debounce_s
        self.recover_s = recover_s
        self.watched = dict(WATCHED if watched is None else watched)
        self.units: dict[str, _Unit] = {}

    def _unit(self, name: str) -> _Unit | None:
        if name in IGNORED:
            return None
        u = self.units.get(name)
        if u is None:
            spec = self.watched.get(name)
            if spec is None:
                if not name.startswith("driver_"):
                    return None
                spec = (name.removeprefix("driver_"), True)
            u = self.units[name] = _Unit(spec[0], spec[1])
        return u

    def observe(self, name: str, state: int, status: str, now: float) -> list[tuple[int, str]]:
        """A health report arrived; returns announcements due now."""
        u = self._unit(name)
        if u is None:
            return []
        u.last_seen = now
        if state in (HEALTH_STARTING, HEALTH_STOPPED):
            cond = u.observed if u.observed != LOST else OK
            if state == HEALTH_STOPPED:
                cond = OK  # a deliberate stop is not a fault
        elif state == HEALTH_OK:
            cond = OK
        elif not u.details:
            cond = OK  # estimate quality is the output's to announce
        elif state == HEALTH_DEGRADED:
            cond = DEGRADED
        else:
            cond = ERROR
        u.status = status
        self._set(u, cond, now)
        return self._due(now)

    def check(self, now: float) -> list[tuple[int, str]]:
        """Periodic check: silence becomes LOST; debounced conditions become announcements."""
        for u in self.units.values():
            if u.last_seen is not None and now - u.last_seen > self.health_timeout_s:
                u.status = f"no health for {now - u.last_seen:.0f} s"
                self._set(u, LOST, now)
        return self._due(now)

    @staticmethod
    def _set(u: _Unit, cond: str, now: float) -> None:
        if cond != u.observed:
            u.observed, u.observed_since = cond, now

    def _due(self, now: float) -> list[tuple[int, str]]:
        out = []
        for u in self.units.values():
            held = now - u.observed_since
            if u.observed == u.announced:
                continue
            if u.observed == OK:
                if held >= self.recover_s:
                    u.announced = OK
                    out.append((SEVERITY_INFO, fit(f"OASIS {u.label} OK again")))
            elif _RANK[u.observed] > _RANK[u.announced] and held >= self.debounce_s:
                u.announced = u.observed
                text = f"OASIS {u.label} {u.observed.upper()}"
                if u.status:
                    text += f": {u.status}"
                out.append((_SEVERITY[u.observed], fit(text)))
        return out


class HealthAlerts:
    """The ``health_alerts`` component: health transitions -> STATUSTEXT on the shared MAVLink link.

    ``link``: the process's MAVLink link (the worker's, not owned here); its STATUSTEXT is the default
    ``send(severity, text) -> bool`` (tests pass their own ``send``).
    """

    name = "health_alerts"
    inputs = ("health/*",)
    tick_hz = 2.0

    def __init__(
        self,
        config: Any,
        link: ArduSubLink | None = None,
        *,
        send: Callable[[int, str], bool] | None = None,
        clock: Callable[[], float] = time.monotonic,
        min_interval_s: float = 0.5,
        backlog: int = 8,
    ) -> None:
        self.policy = AlertPolicy(health_timeout_s=config.run.health_timeout_s)
        self.clock = clock
        self.min_interval_s = min_interval_s
        self._pending: deque[tuple[int, str]] = deque(maxlen=backlog)
        self._last_sent = -1e9
        self.sent = 0
        self.failed = 0
        self.dropped = 0
        self.last_text = ""
        self._link: Any = link
        # sent over the link but not yet known delivered: (link session, run-clock ns at send, severity, text)
        self._unconfirmed: list[tuple[int, int, int, str]] = []
        self.resent = 0
        if send is None:
            if link is None:
                raise ValueError("HealthAlerts needs the MAVLink link (or a send function)")
            send = self._send_statustext
        self._send = send

    def _send_statustext(self, severity: int, text: str) -> bool:
        link = self._link
        if link.state == LINK_LOST:
            return False  # the autopilot is gone: keep it queued
        session, sent_ns, connected = link.session, link.clock.now_ns(), link.state == CONNECTED
        if not link.statustext(severity, text):
            return False
        if connected:  # (no autopilot heard yet: nothing could ever confirm it)
            self._unconfirmed.append((session, sent_ns, severity, text))
        return True

    def _check_delivery(self) -> None:
        """An alert counts as delivered once an autopilot heartbeat arrived, in the same link session, at
        least ``DELIVERY_MARGIN_NS`` after it was sent. A send into a TCP connection the autopilot already
        closed succeeds locally and is lost: such an alert sees the session end (transport reopened,
        heartbeat lost) first, and goes back to the head of the queue to be sent again."""
        link = self._link
        if link is None or not self._unconfirmed:
            return
        keep, again = [], []
        for item in self._unconfirmed:
            session, sent_ns, severity, text = item
            if session != link.session or link.state != CONNECTED:
                again.append((severity, text))
            elif (link.last_heartbeat_ns or 0) >= sent_ns + DELIVERY_MARGIN_NS:
                continue
            else:
                keep.append(item)
        self._unconfirmed = keep
        for item in reversed(again):
            self._pending.appendleft(item)
        if again:
            self.resent += len(again)
            self.sent -= len(again)
            log.warning("%d pilot alert(s) sent before the link dropped: queued again", len(again))

    def _queue(self, items: list[tuple[int, str]]) -> None:
        for item in items:
            if len(self._pending) == self._pending.maxlen:
                self.dropped += 1
            self._pending.append(item)
            log.warning("pilot alert: %s", item[1])

    def _flush(self) -> list:
        """Send what is due. An alert the link cannot take (still opening, or down) stays at the
        head of the queue and is retried at the next tick; the backlog bound drops the oldest."""
        now = self.clock()
        self._check_delivery()
        while self._pending and now - self._last_sent >= self.min_interval_s:
            severity, text = self._pending[0]
            self._last_sent = now
            if not self._send(severity, text):
                self.failed += 1
                break
            self._pending.popleft()
            self.sent += 1
            self.last_text = text
        return []

    def handle(self, stream: str, msg: Any) -> list:
        self._queue(self.policy.observe(str(msg.component), int(msg.state), str(msg.status), self.clock()))
        return self._flush()

    def tick(self, now_ns: int) -> list:
        self._queue(self.policy.check(self.clock()))
        return self._flush()

    def health_status(self) -> tuple[int, str]:
        bad = [u.label for u in self.policy.units.values() if u.announced != OK]
        text = f"{self.sent} alerts sent"
        if self.failed:
            text += f", {self.failed} send attempts failed (link down), {len(self._pending)} waiting"
        if bad:
            text += "; announced: " + ", ".join(bad)
        return (HEALTH_DEGRADED if self.failed and not self.sent else HEALTH_OK), text
