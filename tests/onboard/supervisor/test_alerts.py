"""STATUSTEXT alerts: the policy (debounce, recovery, silence, no duplicates) and the real link."""

from __future__ import annotations

import time

import numpy as np
import pytest

from onboard.bus import types as m
from onboard.config import OasisConfig
from onboard.runtime import HEALTH_DEGRADED, HEALTH_ERROR, HEALTH_OK, HEALTH_STARTING, HEALTH_STOPPED
from onboard.service.alerts import (
    SEVERITY_CRITICAL,
    SEVERITY_ERROR,
    SEVERITY_INFO,
    SEVERITY_WARNING,
    AlertPolicy,
    HealthAlerts,
    fit,
)


def health(name: str, state: int, status: str = "") -> object:
    return m.Health(
        header=m.header(0),
        component=name,
        state=state,
        status=status,
        input_names=[],
        input_rates_hz=m.f32([]),
        latency_ms=0.0,
        processed=0,
        dropped=0,
        failed=0,
        last_error="",
    )


def test_a_degradation_is_announced_once_after_the_debounce_and_its_recovery_after_recover_s():
    p = AlertPolicy(debounce_s=2.0, recover_s=3.0)
    assert p.observe("driver_oculus", HEALTH_OK, "pinging", 0.0) == []
    assert p.observe("driver_oculus", HEALTH_DEGRADED, "no pings for 5 s", 1.0) == []  # not yet 2 s
    assert p.observe("driver_oculus", HEALTH_DEGRADED, "no pings for 6 s", 2.5) == []
    out = p.observe("driver_oculus", HEALTH_DEGRADED, "no pings for 7 s", 3.1)
    assert out == [(SEVERITY_WARNING, "OASIS sonar DEGRADED: no pings for 7 s")]
    assert p.observe("driver_oculus", HEALTH_DEGRADED, "no pings for 8 s", 4.0) == []  # no repeat
    assert p.observe("driver_oculus", HEALTH_OK, "pinging", 5.0) == []
    assert p.check(7.9) == []  # 2.9 s of OK
    assert p.check(8.1) == [(SEVERITY_INFO, "OASIS sonar OK again")]


def test_a_flapping_sensor_does_not_flood_the_pilot():
    p = AlertPolicy(debounce_s=2.0, recover_s=3.0)
    out = []
    for k in range(40):  # bad for 1 s, good for 1 s, ...
        state = HEALTH_DEGRADED if (k // 2) % 2 == 0 else HEALTH_OK
        out += p.observe("driver_dvl", state, "no bottom lock", k * 0.5)
    assert out == []


def test_escalation_is_announced_but_improvement_is_not():
    p = AlertPolicy(debounce_s=1.0, recover_s=1.0)
    p.observe("driver_dvl", HEALTH_DEGRADED, "weak", 0.0)
    assert p.check(1.1) == [(SEVERITY_WARNING, "OASIS DVL DEGRADED: weak")]
    p.observe("driver_dvl", HEALTH_ERROR, "serial gone", 2.0)
    assert p.check(3.1) == [(SEVERITY_ERROR, "OASIS DVL ERROR: serial gone")]
    p.observe("driver_dvl", HEALTH_DEGRADED, "weak", 4.0)
    assert p.check(6.0) == []


def test_silence_is_lost_and_a_deliberate_stop_is_not_a_fault():
    p = AlertPolicy(health_timeout_s=5.0, debounce_s=1.0, recover_s=1.0)
    p.observe("driver_camera", HEALTH_OK, "", 0.0)
    assert p.check(5.5) == []
    assert p.check(6.6) == [(SEVERITY_CRITICAL, "OASIS camera LOST: no health for 7 s")]
    p.observe("driver_camera", HEALTH_STARTING, "opening", 10.0)
    assert p.check(11.5) == [(SEVERITY_INFO, "OASIS camera OK again")]
    p.observe("driver_camera", HEALTH_STOPPED, "stopped", 20.0)
    assert p.check(22.0) == []


def test_estimate_quality_is_left_to_the_output_but_a_dead_estimator_is_announced():
    p = AlertPolicy(health_timeout_s=3.0, debounce_s=1.0, recover_s=1.0)
    for t in range(6):
        assert p.observe("ekf", HEALTH_DEGRADED, "DVL silent", float(t)) == []
        assert p.observe("autopilot_output", HEALTH_ERROR, "holding", float(t)) == []
        assert p.observe("supervisor", HEALTH_ERROR, "x", float(t)) == []
    assert p.check(8.5) == []  # silent 3.5 s: lost, not yet debounced
    assert p.check(9.6) == [(SEVERITY_CRITICAL, "OASIS odometry EKF LOST: no health for 5 s")]
    assert "autopilot_output" not in p.units and "supervisor" not in p.units


def test_texts_fit_the_statustext_field():
    long = fit("OASIS sonar DEGRADED: " + "x" * 100)
    assert len(long) == 50 and long.endswith("~")
    assert fit("a\nb   c") == "a b c"
    assert fit("température") == "temp?rature"


def test_the_component_rate_limits_and_keeps_the_newest_backlog():
    now = [0.0]
    sent = []
    cfg = OasisConfig()
    alerts = HealthAlerts(
        cfg,
        send=lambda sev, text: sent.append((sev, text)) or True,
        clock=lambda: now[0],
        min_interval_s=1.0,
        backlog=1,
    )
    alerts.policy.debounce_s = 0.0
    for name in ("driver_oculus", "driver_dvl", "driver_camera"):
        alerts.handle("health/*", health(name, HEALTH_ERROR, "gone"))
    assert len(sent) == 1 and alerts.dropped == 1  # one now; of the two waiting the newest is kept
    now[0] = 1.5
    alerts.tick(0)
    assert [t for _, t in sent] == ["OASIS sonar ERROR: gone", "OASIS camera ERROR: gone"]
    assert alerts.health_status()[0] == HEALTH_OK


def test_statustext_goes_out_on_the_shared_ardusub_link():
    """HealthAlerts on the process's link (its STATUSTEXT): decoded by pymavlink on the receiving side."""
    from drivers.ardusub import mav
    from drivers.ardusub.link import acquire, release
    from onboard.bus.session import free_tcp_port
    from onboard.clock import WallClock

    port = free_tcp_port()  # any free port number will do for UDP on loopback
    gcs = mav.open_connection(f"udpin:127.0.0.1:{port}", 200, 190)  # a stand-in autopilot/router
    cfg = OasisConfig()
    cfg.autopilot.endpoint = f"udpout:127.0.0.1:{port}"
    driver_link = acquire(cfg.autopilot, WallClock())  # as the ardusub driver would, in the same process
    alerts = HealthAlerts(cfg, driver_link)  # as the worker hands it over
    try:
        assert alerts._link is driver_link, "the alerts must share the process's link"
        alerts.policy.debounce_s = 0.0
        alerts.handle("health/*", health("driver_oculus", HEALTH_ERROR, "no sonar at 192.168.2.42"))
        deadline = time.monotonic() + 20
        got = None
        while time.monotonic() < deadline and got is None:
            alerts.tick(0)  # the worker ticks at 2 Hz: an alert queued before the link opened goes now
            msg = gcs.recv_match(type="STATUSTEXT", blocking=True, timeout=0.5)
            if msg is not None:
                got = msg
        assert got is not None, "no STATUSTEXT received"
        assert got.severity == SEVERITY_ERROR
        assert got.text == "OASIS sonar ERROR: no sonar at 192.168.2.42"
        assert got.get_srcSystem() == cfg.autopilot.source_system
        assert got.get_srcComponent() == cfg.autopilot.source_component
    finally:
        release(driver_link)
        gcs.close()


@pytest.mark.parametrize("state", [HEALTH_OK, HEALTH_STARTING])
def test_unknown_components_are_ignored_but_unknown_drivers_are_watched(state):
    p = AlertPolicy()
    p.observe("my_plugin", state, "", 0.0)
    p.observe("driver_usbl", state, "", 0.0)
    assert "my_plugin" not in p.units and p.units["driver_usbl"].label == "usbl"
    assert np.isfinite(0.0)


def test_an_alert_the_link_cannot_take_yet_is_retried_not_lost():
    now = [0.0]
    up = [False]
    sent = []
    cfg = OasisConfig()
    alerts = HealthAlerts(
        cfg, send=lambda sev, text: up[0] and (sent.append(text) or True), clock=lambda: now[0], min_interval_s=0.5
    )
    alerts.policy.debounce_s = 0.0
    alerts.handle("health/*", health("driver_dvl", HEALTH_ERROR, "no DVL"))
    assert sent == [] and alerts.failed == 1  # the link is still opening
    now[0] = 0.6
    up[0] = True
    alerts.tick(0)
    assert sent == ["OASIS DVL ERROR: no DVL"] and alerts.sent == 1
    now[0] = 2.0
    alerts.tick(0)
    assert len(sent) == 1  # delivered once, not repeated
