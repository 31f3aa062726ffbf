"""`oasis monitor` in a real pseudo-terminal, rendered by a VT100 emulator (pyte), against a live
replay; the vehicle side then disappears and comes back on the same endpoint."""

from __future__ import annotations

import fcntl
import os
import signal
import struct
import subprocess
import sys
import termios
import threading
import time

import pyte
import pytest

from onboard.bus.session import free_tcp_port
from tests.onboard.monitor.fake_vehicle import ReplayVehicle

pytestmark = pytest.mark.slow
COLS, ROWS = 150, 52


class Terminal:
    """A pty running a command, its output fed to a pyte screen."""

    def __init__(self, argv: list[str], cwd, env: dict[str, str]) -> None:
        self.screen = pyte.Screen(COLS, ROWS)
        self.stream = pyte.ByteStream(self.screen)
        master, slave = os.openpty()
        fcntl.ioctl(slave, termios.TIOCSWINSZ, struct.pack("HHHH", ROWS, COLS, 0, 0))
        self.master = master
        self.proc = subprocess.Popen(
            argv, cwd=cwd, env=env, stdin=slave, stdout=slave, stderr=slave, start_new_session=True
        )
        os.close(slave)
        self.raw = bytearray()
        self._lock = threading.Lock()
        self._t = threading.Thread(target=self._read, daemon=True)
        self._t.start()

    def _read(self) -> None:
        while True:
            try:
                data = os.read(self.master, 65536)
            except OSError:
                return
            if not data:
                return
            with self._lock:
                self.raw += data
                self.stream.feed(data)

    def text(self) -> str:
        with self._lock:
            return "\n".join(self.screen.display)

    def wait(self, predicate, timeout: float, what: str) -> str:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            t = self.text()
            if predicate(t):
                return t
            time.sleep(0.2)
        raise AssertionError(f"screen never showed {what}:\n{self.text()}")

    def close(self) -> int:
        self.proc.send_signal(signal.SIGTERM)
        try:
            rc = self.proc.wait(10)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            rc = self.proc.wait(5)
        self._t.join(2)
        os.close(self.master)
        return rc


def test_the_dashboard_renders_a_live_replay_and_survives_the_vehicle_restarting(dive, project_root):
    port = free_tcp_port()
    vehicle = ReplayVehicle(dive, port).start()
    env = dict(os.environ, TERM="xterm-256color")
    env.pop("NO_COLOR", None)
    term = Terminal(
        [
            sys.executable,
            "-m",
            "onboard.cli.main",
            "monitor",
            "--connect",
            f"tcp/127.0.0.1:{port}",
            "--set",
            "monitor.stale_after_s=1.5",
            "--set",
            "monitor.refresh_hz=4",
        ],
        project_root,
        env,
    )
    try:
        # (a frame may be half drawn when the screen is read: every check is part of a wait)
        expected = (
            "[connected]",
            "landmarks (+",
            "mapper           OK",
            "sending",
            "CORRECTED N",
            "1-sigma N  0.12",
            "VISION_POSITION_ESTIMATE",
            "ArduSub 4.5.1",
            "supervisor       OK",
            "restarts ekf=1",
            "sonar/ping",
            "health/* (11)",
            "associated 41, new 6",
        )  # the last: the mapper's association stats
        term.wait(lambda t: all(e in t for e in expected), 150, f"all of {expected}")
        assert b"\x1b[32m" in term.raw  # it is in colour on a terminal

        vehicle.stop()  # the vehicle disappears
        term.wait(
            lambda t: "NO DATA FROM THE VEHICLE" in t and "STALE" in t and "no data from the vehicle" in t,
            120,
            "the lost-vehicle banner, stale components and the warning event",
        )

        vehicle = ReplayVehicle(dive, port).start()  # ... and comes back on the same endpoint
        term.wait(
            lambda t: (
                "NO DATA FROM THE VEHICLE" not in t
                and "back 1x" in t
                and "mapper           OK" in t
                and "vehicle data back" in t
            ),
            150,
            "the vehicle back",
        )
    finally:
        vehicle.stop()
        rc = term.close()
    assert rc == 0
    assert term.raw.rstrip().endswith(b"\x1b[?1049l")  # the terminal is restored
