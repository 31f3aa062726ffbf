"""The worker side: `oasis run --in-process` under a fake systemd socket, queue sizes, journal logging,
and the supervisor's tolerance for slow components."""

from __future__ import annotations

import logging
import os
import signal
import socket
import subprocess
import sys
import time

import pytest

from onboard import config
from onboard.service import registry
from onboard.service.journal import JournalFormatter, stderr_is_journal
from onboard.service.supervisor import Child, Supervisor
from onboard.service.worker import queue_size_for
from onboard.service.registry import UnitError


class Named:
    def __init__(self, name: str, queue_size=None) -> None:
        self.name = name
        if queue_size is not None:
            self.queue_size = queue_size


def test_queue_sizes_config_beats_the_component_which_beats_the_default():
    c = config.load(None, ['run.queue_sizes=["perception=2", "mapper=500"]', "run.queue_size=16"])
    assert queue_size_for(c, Named("perception", queue_size=8)) == 2
    assert queue_size_for(c, Named("ekf", queue_size=8)) == 8
    assert queue_size_for(c, Named("fusion")) == 16
    assert queue_size_for(c, Named("mapper")) == 500
    with pytest.raises(UnitError):
        queue_size_for(config.load(None, ['run.queue_sizes=["ekf=lots"]']), Named("ekf"))
    assert config.OasisConfig().run.queue_sizes == ["perception=2"]


def test_a_slow_component_gets_three_of_its_own_latencies_before_it_counts_as_hung():
    c = config.load(None, ["run.health_timeout_s=5", "run.startup_timeout_s=60", "run.drivers=[]"])
    sup = Supervisor(c, registry.plan(c, components=["ekf"]))
    child = Child(sup.plan.groups[0])
    assert sup.health_allowance(child, "ekf") == 5.0
    child.last_latency_s["ekf"] = 2.5  # 2.5 s per message
    assert sup.health_allowance(child, "ekf") == pytest.approx(8.5)
    child.last_latency_s["ekf"] = 100.0  # capped by the start-up timeout
    assert sup.health_allowance(child, "ekf") == 60.0


def test_journal_format_has_priorities_and_no_timestamps(tmp_path):
    rec = logging.LogRecord("oasis.supervisor", logging.WARNING, __file__, 1, "restart #%d", (2,), None)
    assert JournalFormatter("supervisor").format(rec) == "<4>[supervisor] oasis.supervisor: restart #2"
    rec = logging.LogRecord("x", logging.ERROR, __file__, 1, "two\nlines", (), None)
    assert JournalFormatter().format(rec) == "<3>x: two\n<3>lines"  # each line keeps its priority
    st = os.fstat(2)
    assert stderr_is_journal({"JOURNAL_STREAM": f"{st.st_dev}:{st.st_ino}"})
    assert not stderr_is_journal({"JOURNAL_STREAM": "1:2"}) and not stderr_is_journal({})


@pytest.mark.slow
def test_in_process_mode_notifies_and_stops_cleanly(tmp_path, project_root):
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    path = str(tmp_path / "n.sock")
    sock.bind(path)
    sock.settimeout(20)
    env = dict(os.environ, NOTIFY_SOCKET=path, WATCHDOG_USEC="600000", OASIS_TEST_CONTROL_DIR=str(tmp_path))
    from onboard.bus.session import free_tcp_port

    argv = [
        sys.executable,
        "-m",
        "onboard.cli.main",
        "run",
        "--in-process",
        "--set",
        "run.drivers=[]",
        "--set",
        'run.components=["beacon"]',
        "--set",
        'run.extra_components=["beacon=tests.onboard.supervisor.beacon:Beacon"]',
        "--set",
        f'zenoh.listen=["tcp/127.0.0.1:{free_tcp_port()}"]',
    ]
    proc = subprocess.Popen(
        argv, cwd=project_root, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True
    )
    got: list[str] = []
    try:
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline and got.count("WATCHDOG=1") < 2:
            got += sock.recv(4096).decode().split("\n")
        assert "READY=1" in got and got.count("WATCHDOG=1") >= 2
    finally:
        proc.send_signal(signal.SIGTERM)
        out = proc.communicate(timeout=20)[0]
    try:
        while "STOPPING=1" not in got:
            got += sock.recv(4096).decode().split("\n")
    except TimeoutError:
        pass
    sock.close()
    assert proc.returncode == 0, out
    assert "STOPPING=1" in got
