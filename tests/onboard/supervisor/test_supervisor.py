"""`oasis run` as systemd runs it: READY/WATCHDOG/STATUS/STOPPING on a real socket, and the
supervisor restarting a worker whose component hangs (health stops) or crashes.

The stack is one tiny test component (tests/onboard/supervisor/beacon.py) registered through
``[run] extra_components``, plus one whose factory does not exist (a worker exiting EX_CONFIG,
which must not be restarted). Health is observed on the bus like ``oasis service status`` does.
"""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from onboard.bus import Bus
from onboard.bus.session import free_tcp_port
from onboard.config import OasisConfig, ZenohConfig

pytestmark = pytest.mark.slow


class Datagrams:
    """Collects sd_notify datagrams from a bound socket."""

    def __init__(self, path: str) -> None:
        self.sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        self.sock.bind(path)
        self.sock.settimeout(0.2)
        self.items: list[tuple[float, list[str]]] = []
        self._stop = threading.Event()
        self._t = threading.Thread(target=self._loop, daemon=True)
        self._t.start()

    def _loop(self) -> None:
        while not self._stop.is_set():
            try:
                data = self.sock.recv(4096)
            except TimeoutError:
                continue
            except OSError:
                return
            self.items.append((time.monotonic(), data.decode().split("\n")))

    def has(self, field: str) -> bool:
        return any(field in fields for _, fields in self.items)

    def count(self, field: str) -> int:
        return sum(field in fields for _, fields in self.items)

    def statuses(self) -> list[str]:
        return [f[7:] for _, fields in self.items for f in fields if f.startswith("STATUS=")]

    def close(self) -> None:
        self._stop.set()
        self._t.join(1.0)
        self.sock.close()


class HealthWatch:
    def __init__(self, port: int) -> None:
        zc = ZenohConfig(
            mode="client",
            listen=[],
            connect=[f"tcp/127.0.0.1:{port}"],
            multicast_scouting=False,
            gossip_scouting=False,
            shared_memory=False,
        )
        self.latest: dict[str, object] = {}
        self.pids: list[str] = []
        deadline = time.monotonic() + 20
        while True:
            try:
                self.bus = Bus.open(OasisConfig(), zenoh_cfg=zc)
                break
            except Exception:
                if time.monotonic() > deadline:
                    raise
                time.sleep(0.2)
        self.bus.subscribe("health/{component}", self._on, component="*")

    def _on(self, msg) -> None:
        self.latest[msg.component] = msg
        if (
            msg.component == "beacon"
            and msg.status.startswith("pid ")
            and (not self.pids or self.pids[-1] != msg.status)
        ):
            self.pids.append(msg.status)

    def close(self) -> None:
        self.bus.close()


def wait_for(cond, timeout: float, what: str):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        value = cond()
        if value:
            return value
        time.sleep(0.1)
    raise AssertionError(f"timed out after {timeout:.0f} s waiting for {what}")


def alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    try:  # a zombie (already exited, not yet reaped by its parent) counts as gone
        return Path(f"/proc/{pid}/stat").read_text().split()[2] != "Z"
    except OSError:
        return False


def test_supervisor_notifies_systemd_and_restarts_hung_and_crashed_workers(tmp_path, project_root):
    port = free_tcp_port()
    control = tmp_path / "control"
    control.mkdir()
    notify = Datagrams(str(tmp_path / "notify.sock"))
    env = dict(
        os.environ,
        NOTIFY_SOCKET=str(tmp_path / "notify.sock"),
        WATCHDOG_USEC="1000000",
        OASIS_TEST_CONTROL_DIR=str(control),
    )
    env.pop("OASIS_CONFIG", None)
    sets = [
        "run.drivers=[]",
        'run.components=["beacon", "broken"]',
        'run.extra_components=["beacon=tests.onboard.supervisor.beacon:Beacon", '
        '"broken=tests.onboard.supervisor.beacon:NoSuchFactory"]',
        "run.health_timeout_s=2.0",
        "run.restart_backoff_s=0.2",
        "run.stop_timeout_s=2.0",
        f'zenoh.listen=["tcp/127.0.0.1:{port}"]',
        "zenoh.shared_memory=false",
    ]
    argv = [sys.executable, "-m", "onboard.cli.main", "run", "-v"] + [a for s in sets for a in ("--set", s)]
    proc = subprocess.Popen(
        argv, cwd=project_root, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True
    )
    log_lines: list[str] = []
    reader = threading.Thread(target=lambda: log_lines.extend(proc.stdout), daemon=True)
    reader.start()
    watch = None
    try:
        watch = HealthWatch(port)
        wait_for(lambda: notify.has("READY=1"), 40, "READY=1")
        first = wait_for(lambda: watch.pids[:1], 20, "health/beacon")[0]
        pid1 = int(first.split()[1])

        # 1. the component hangs: its process lives on but its health stops -> killed, restarted
        (control / "beacon.hang").touch()
        wait_for(lambda: len(watch.pids) >= 2, 30, "a restarted beacon after the hang")
        pid2 = int(watch.pids[1].split()[1])
        assert pid2 != pid1
        wait_for(lambda: not alive(pid1), 10, "the hung worker to be gone")
        sup = wait_for(
            lambda: (
                watch.latest.get("supervisor")
                if int(getattr(watch.latest.get("supervisor"), "failed", 0)) >= 1
                else None
            ),
            10,
            "the supervisor to count the restart",
        )
        assert "health of beacon stopped" in sup.last_error

        # 2. the component crashes: the process exits 3 -> restarted after the backoff
        (control / "beacon.crash").touch()
        wait_for(lambda: len(watch.pids) >= 3, 30, "a restarted beacon after the crash")
        sup = wait_for(
            lambda: watch.latest["supervisor"] if int(watch.latest["supervisor"].failed) >= 2 else None,
            10,
            "the supervisor to count the second restart",
        )
        assert "exited with code 3" in sup.last_error
        assert "restarts beacon=2" in sup.status

        # 3. a unit that cannot be loaded exits EX_CONFIG and is not restarted
        assert "FAILED broken" in sup.status
        assert "broken=" not in sup.status.split("restarts", 1)[-1]

        # systemd saw keep-alives and status lines all along
        assert notify.count("WATCHDOG=1") >= 3
        assert any("processes up" in s for s in notify.statuses())
        pid3 = int(watch.pids[-1].split()[1])
    finally:
        if watch is not None:
            watch.close()
        proc.send_signal(signal.SIGTERM)
        try:
            rc = proc.wait(20)
        except subprocess.TimeoutExpired:
            proc.kill()
            rc = proc.wait(5)
        reader.join(2.0)
        notify.close()
    assert rc == 0, "".join(log_lines[-40:])
    assert notify.has("STOPPING=1")
    assert not alive(pid3), "the supervisor must stop its workers"
    text = "".join(log_lines)
    assert "restart #1" in text and "restart #2" in text
    assert "NoSuchFactory" in text  # the worker said why it could not start
