"""A pilot alert is kept until the link is known to have carried it (onboard/service/alerts.py)."""

from __future__ import annotations

from onboard.clock import ManualClock
from onboard.config import OasisConfig
from onboard.service.alerts import DELIVERY_MARGIN_NS, HealthAlerts


class FakeLink:
    """The ArduSubLink surface the alerts use: state, session, last_heartbeat_ns, clock, statustext()."""

    def __init__(self) -> None:
        self.clock = ManualClock(1_000_000_000_000)
        self.state, self.session, self.last_heartbeat_ns = "connected", 1, None
        self.sent: list[tuple[int, str]] = []

    def statustext(self, severity: int, text: str) -> bool:
        self.sent.append((severity, text))  # TCP: the kernel takes it even when the peer has gone
        return True


def _alerts(link: FakeLink) -> HealthAlerts:
    a = HealthAlerts(OasisConfig(), send=lambda *_: True, clock=lambda: link.clock.now_ns() * 1e-9, min_interval_s=0.0)
    a._link, a._send = link, a._send_statustext
    return a


def test_an_alert_sent_into_a_dead_link_is_sent_again_after_the_reconnect() -> None:
    link = FakeLink()
    alerts = _alerts(link)
    alerts._queue([(4, "OASIS sonar LOST: no health for 5 s")])
    alerts._flush()
    assert link.sent == [(4, "OASIS sonar LOST: no health for 5 s")] and alerts.sent == 1
    # the autopilot had already closed the connection: no heartbeat comes, the link is declared lost
    link.clock.advance(2_000_000_000)
    link.state = "lost"
    alerts._flush()
    assert alerts.resent == 1 and alerts.sent == 0 and len(link.sent) == 1  # queued again, not sent while down
    link.state, link.session = "connected", 2  # reconnected: a new session
    alerts._flush()
    assert len(link.sent) == 2 and link.sent[1] == link.sent[0]
    # a heartbeat well after the send confirms it: nothing is sent a third time
    link.clock.advance(DELIVERY_MARGIN_NS + 1)
    link.last_heartbeat_ns = link.clock.now_ns()
    alerts._flush()
    link.state, link.session = "lost", 3
    alerts._flush()
    assert len(link.sent) == 2 and alerts.resent == 1 and not alerts._unconfirmed and not alerts._pending


def test_nothing_is_sent_while_the_link_is_down() -> None:
    link = FakeLink()
    link.state = "lost"
    alerts = _alerts(link)
    alerts._queue([(4, "OASIS DVL DEGRADED")])
    alerts._flush()
    assert link.sent == [] and alerts.failed == 1 and len(alerts._pending) == 1
