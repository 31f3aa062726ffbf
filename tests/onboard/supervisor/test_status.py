"""`oasis service status`: health from the bus, summarised; and the driver health helper."""

from __future__ import annotations

import subprocess
import sys
import threading
import time

from onboard.bus import Bus
from onboard.bus import types as m
from onboard.bus.session import free_tcp_port, loopback
from onboard.config import OasisConfig, ZenohConfig
from onboard.runtime import HEALTH_DEGRADED, HEALTH_OK, HEALTH_STOPPED, BusNode, HealthPublisher
from onboard.service.status import HealthSnapshot, summarise


def health(name: str, state: int = HEALTH_OK, status: str = "running", failed: int = 0, last_error: str = "") -> object:
    return m.Health(
        header=m.header(time.time_ns()),
        component=name,
        state=state,
        status=status,
        input_names=[],
        input_rates_hz=m.f32([]),
        latency_ms=1.0,
        processed=7,
        dropped=0,
        failed=failed,
        last_error=last_error,
    )


def test_summary_flags_missing_stale_and_degraded_units():
    snap = HealthSnapshot(started=0.0, ended=10.0)
    snap.health = {
        "supervisor": health(
            "supervisor",
            status="3/3 processes up; restarts ekf=1",
            failed=1,
            last_error="ekf: health of ekf stopped 5.0 s ago",
        ),
        "ekf": health("ekf"),
        "mapper": health("mapper", HEALTH_DEGRADED, "no keyframes"),
        "extra": health("extra"),
    }
    snap.received_at = {"supervisor": 9.5, "ekf": 9.8, "mapper": 9.9, "extra": 2.0}
    code, lines = summarise(snap, ["supervisor", "ekf", "mapper", "perception"], stale_after_s=3.0)
    text = "\n".join(lines)
    assert code == 1
    assert "perception  MISSING" in text
    assert "mapper      DEGRADED" in text
    assert "extra       STALE" in text
    assert "last restart: ekf: health of ekf stopped 5.0 s ago" in text
    code, _ = summarise(HealthSnapshot(), ["supervisor"])
    assert code == 3


def test_oasis_service_status_reads_health_from_a_live_bus(project_root):
    port = free_tcp_port()
    zc = ZenohConfig(
        mode="router",
        listen=[f"tcp/127.0.0.1:{port}"],
        connect=[],
        multicast_scouting=False,
        gossip_scouting=False,
        shared_memory=False,
    )
    bus = Bus.open(OasisConfig(), zenoh_cfg=zc)
    stop = threading.Event()

    def vehicle() -> None:
        pubs = {n: bus.publisher("health/{component}", component=n) for n in ("supervisor", "beacon")}
        while not stop.wait(0.3):
            pubs["supervisor"].put(health("supervisor", status="1/1 processes up"))
            pubs["beacon"].put(health("beacon", status="pid 42"))

    t = threading.Thread(target=vehicle, daemon=True)
    t.start()
    try:
        r = subprocess.run(
            [
                sys.executable,
                "-m",
                "onboard.cli.main",
                "service",
                "status",
                "--connect",
                f"tcp/127.0.0.1:{port}",
                "--wait",
                "1.5",
                "--set",
                "run.drivers=[]",
                "--set",
                'run.components=["beacon"]',
                "--set",
                'run.extra_components=["beacon=tests.onboard.supervisor.beacon:Beacon"]',
            ],
            cwd=project_root,
            capture_output=True,
            text=True,
            timeout=60,
        )
    finally:
        stop.set()
        t.join(2)
        bus.close()
    assert r.returncode == 0, r.stdout + r.stderr
    assert "beacon      OK" in r.stdout and "pid 42" in r.stdout
    assert "supervisor: 1/1 processes up (restarts 0)" in r.stdout
    r = subprocess.run(
        [
            sys.executable,
            "-m",
            "onboard.cli.main",
            "service",
            "status",
            "--connect",
            f"tcp/127.0.0.1:{free_tcp_port()}",
            "--wait",
            "0.5",
        ],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert r.returncode == 3 and "cannot reach the vehicle" in r.stderr


def test_health_publisher_reports_while_the_loop_beats_and_stops_when_it_stalls(zenoh_pair):
    a, b = zenoh_pair
    got: list = []
    b.subscribe("health/{component}", got.append, component="driver_test")
    time.sleep(0.5)
    hp = HealthPublisher(
        a,
        "driver_test",
        inputs=("dvl/velocity",),
        hz=10.0,
        stall_after_s=0.5,
        status=lambda: (HEALTH_DEGRADED, "no bottom lock"),
    ).start()
    try:
        for _ in range(8):
            hp.beat()
            hp.tracker.arrived("dvl/velocity", time.monotonic())
            hp.tracker.processed += 1
            time.sleep(0.05)
        time.sleep(0.2)
        n_live = len(got)
        assert n_live >= 3
        assert got[-1].state == HEALTH_DEGRADED and got[-1].status == "no bottom lock"
        assert got[-1].input_names == ["dvl/velocity"] and got[-1].processed > 0
        time.sleep(1.5)  # the loop stalls: no more reports after stall_after_s
        n_stalled = len(got)
        time.sleep(0.6)
        assert len(got) == n_stalled and n_stalled - n_live <= 6
    finally:
        hp.stop()
    time.sleep(0.3)
    assert got[-1].state == HEALTH_STOPPED


class Listener:
    name = "listener"
    inputs = ("health/*",)

    def __init__(self) -> None:
        self.seen: list[str] = []

    def handle(self, stream, msg):
        self.seen.append((stream, msg.component))
        return []


def test_bus_node_subscribes_to_every_component_with_health_star(zenoh_pair):
    a, b = zenoh_pair
    comp = Listener()
    node = BusNode(b, comp).start()
    try:
        time.sleep(0.6)
        pa, pb = (
            a.publisher("health/{component}", component="ekf"),
            a.publisher("health/{component}", component="mapper"),
        )
        deadline = time.monotonic() + 5
        while time.monotonic() < deadline and not {"ekf", "mapper"} <= {c for _, c in comp.seen}:
            pa.put(health("ekf"))
            pb.put(health("mapper"))
            time.sleep(0.1)
    finally:
        node.stop()
    assert {"ekf", "mapper"} <= {c for _, c in comp.seen}
    assert {s for s, _ in comp.seen} == {"health/*"}
    assert loopback  # the fixture's sessions are loopback-only
