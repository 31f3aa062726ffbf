"""``oasis record`` interrupted by Ctrl-C leaves a valid file with everything; ``oasis replay`` puts it back."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from onboard.bus import Bus, types as msgs
from onboard.bus.recording import RecordingReader
from onboard.bus.session import free_tcp_port, loopback
from onboard.config import OasisConfig

ROOT = Path(__file__).resolve().parents[3]


def _oasis(*args: str, listen: int, connect: int) -> subprocess.Popen:
    cmd = [
        sys.executable,
        "-m",
        "onboard.cli.main",
        *args,
        "--set",
        f'zenoh.listen=["tcp/127.0.0.1:{listen}"]',
        "--set",
        f'zenoh.connect=["tcp/127.0.0.1:{connect}"]',
        "--set",
        "zenoh.shared_memory=false",
    ]
    return subprocess.Popen(
        cmd,
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        env={**os.environ, "PYTHONUNBUFFERED": "1"},
    )


def _pressure(i: int) -> object:
    return msgs.FluidPressure(
        header=msgs.header(1_700_000_000_000_000_000 + i * 10_000_000, "body"),
        fluid_pressure=100_000.0 + i,
        variance=0.0,
    )


@pytest.mark.slow
def test_record_ctrl_c_then_replay(tmp_path) -> None:
    port = free_tcp_port()
    bus = Bus.open(OasisConfig(), zenoh_cfg=loopback(port))
    out = tmp_path / "cli.mcap"
    rec = _oasis("record", str(out), "--flush-interval", "0.2", listen=free_tcp_port(), connect=port)
    try:
        pub = bus.publisher("autopilot/pressure")
        # publish until the recorder is connected and writing (its file grows at each 0.2 s flush),
        # then a known tail of 50 more: those must all be in the file
        i, tail = 0, None
        t_end = time.monotonic() + 30.0
        while time.monotonic() < t_end and (tail is None or i < tail):
            pub.put(_pressure(i))
            i += 1
            if tail is None and out.exists() and out.stat().st_size > 2000:
                tail = i + 50
            time.sleep(0.01)
        assert tail is not None, "the recorder never wrote anything"
        last = i - 1
        time.sleep(0.5)
        rec.send_signal(signal.SIGINT)  # Ctrl-C
        text, _ = rec.communicate(timeout=20)
        assert rec.returncode == 0, text
        assert "wrote" in text
        with RecordingReader(out) as r:
            values = [int(m.decode().fluid_pressure - 100_000.0) for m in r.messages()]
            assert r.streams()["autopilot/pressure"][1] == len(values)
        assert values, text
        assert values == list(range(values[0], last + 1))  # contiguous up to the very last message

        got: list[bytes] = []
        lock = threading.Lock()

        def keep(payload: bytes) -> None:
            with lock:
                got.append(payload)

        bus.subscribe("autopilot/pressure", keep, decode=False)
        rp = _oasis("replay", str(out), "--rate", "0", "--warmup", "2", listen=free_tcp_port(), connect=port)
        text, _ = rp.communicate(timeout=60)
        assert rp.returncode == 0, text
        deadline = time.monotonic() + 5
        while time.monotonic() < deadline and len(got) < len(values):
            time.sleep(0.05)
        with RecordingReader(out) as r:
            recorded = [m.payload for m in r.messages()]
        with lock:
            assert got == recorded
    finally:
        for p in (rec,):
            if p.poll() is None:
                p.kill()
        bus.close()
