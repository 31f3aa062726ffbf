"""``oasis service status``: the health of every unit, read from the bus.

Listens to ``health/*`` (and ``autopilot/output``) for a few seconds (health is 1 Hz) and
summarises: each expected unit of ``[run]`` with its state, age, counts and status line, units
that reported but are not in the plan, and the supervisor's restart counts.
"""

from __future__ import annotations

import dataclasses
import threading
import time
from dataclasses import dataclass, field
from typing import Any

from onboard.config import OasisConfig, ZenohConfig
from onboard.runtime import health_name
from onboard.service.registry import UnitError, plan
from onboard.service.supervisor import router_endpoint


@dataclass
class HealthSnapshot:
    """What was heard during the listening window."""

    health: dict[str, Any] = field(default_factory=dict)  # name -> latest Health
    received_at: dict[str, float] = field(default_factory=dict)  # name -> monotonic receive time
    output: Any = None
    started: float = 0.0
    ended: float = 0.0


def status_zenoh(config: OasisConfig, connect: list[str] | None = None) -> ZenohConfig:
    """A client session to the vehicle: explicit endpoints, else the local supervisor's router."""
    if connect:
        endpoints = list(connect)
    elif config.run.bus == "router":
        endpoints = [router_endpoint(config.zenoh.listen)]
    else:
        return config.zenoh
    z = config.zenoh
    return dataclasses.replace(
        z, mode="client", listen=[], connect=endpoints, multicast_scouting=False, gossip_scouting=False
    )  # keeps the TLS identity of [zenoh]


def collect(bus: Any, duration_s: float) -> HealthSnapshot:
    """Listen to health/* and autopilot/output on ``bus`` for ``duration_s``."""
    snap = HealthSnapshot(started=time.monotonic())
    lock = threading.Lock()

    def on_health(msg: Any) -> None:
        with lock:
            snap.health[str(msg.component)] = msg
            snap.received_at[str(msg.component)] = time.monotonic()

    def on_output(msg: Any) -> None:
        with lock:
            snap.output = msg

    subs = [bus.subscribe("health/{component}", on_health, component="*"), bus.subscribe("autopilot/output", on_output)]
    time.sleep(duration_s)
    for s in subs:
        s.close()
    snap.ended = time.monotonic()
    return snap


def expected_units(config: OasisConfig) -> list[str]:
    """Health names the configured stack should publish (plus the supervisor)."""
    try:
        names = [u.health_name for u in plan(config).units]
    except UnitError:
        names = []
    return ["supervisor", *names]


def summarise(snap: HealthSnapshot, expected: list[str], *, stale_after_s: float = 3.0) -> tuple[int, list[str]]:
    """(exit code, lines). 0: every expected unit OK; 1: something is not; 3: nothing heard."""
    lines: list[str] = []
    if not snap.health:
        return 3, ["no health heard on the bus: is `oasis run` running, and is this the vehicle's endpoint?"]
    names = list(expected) + sorted(n for n in snap.health if n not in expected)
    width = max(len(n) for n in names)
    lines.append(f"{'UNIT':<{width}}  {'STATE':<9} {'AGE':>5}  {'PROCESSED':>9} {'DROPPED':>7} {'FAILED':>6}  STATUS")
    bad = 0
    for name in names:
        msg = snap.health.get(name)
        if msg is None:
            lines.append(f"{name:<{width}}  {'MISSING':<9} {'-':>5}  {'-':>9} {'-':>7} {'-':>6}  no health heard")
            bad += 1
            continue
        age = snap.ended - snap.received_at[name]
        st = health_name(msg.state)
        if age > stale_after_s:
            st = "STALE"
        if st != "OK":
            bad += 1
        status = str(msg.status)
        if msg.last_error:
            status += f"  [last error: {msg.last_error}]"
        lines.append(
            f"{name:<{width}}  {st:<9} {age:5.1f}  {int(msg.processed):>9} {int(msg.dropped):>7} "
            f"{int(msg.failed):>6}  {status}"
        )
    sup = snap.health.get("supervisor")
    if sup is not None:
        lines.append("")
        lines.append(f"supervisor: {sup.status} (restarts {int(sup.failed)})")
        if sup.last_error:
            lines.append(f"last restart: {sup.last_error}")
    out = snap.output
    if out is not None:
        lines.append(
            f"MAVLink output: {out.state} ({out.message_type}), sent {int(out.sent_count)}, "
            f"suppressed {int(out.suppressed_count)}, last sent {out.last_sent_age_s:.1f} s ago"
            + (f", {out.last_reason}" if out.last_reason else "")
        )
    return (1 if bad else 0), lines
