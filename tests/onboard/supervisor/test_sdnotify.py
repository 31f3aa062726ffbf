"""sd_notify: datagrams on a real AF_UNIX/SOCK_DGRAM socket, path and abstract names."""

from __future__ import annotations

import os
import socket
import uuid

import pytest

from onboard.service.sdnotify import SystemdNotifier, WatchdogKeeper, child_environment, socket_address


@pytest.fixture
def path_socket(tmp_path):
    path = str(tmp_path / "notify.sock")
    s = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    s.bind(path)
    s.settimeout(2.0)
    yield path, s
    s.close()


@pytest.fixture
def abstract_socket():
    name = f"oasis-test-{uuid.uuid4().hex}"
    s = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    s.bind("\0" + name)
    s.settimeout(2.0)
    yield "@" + name, s
    s.close()


def recv_fields(s: socket.socket) -> list[str]:
    return s.recv(4096).decode().split("\n")


def test_ready_status_watchdog_stopping_reach_a_path_socket(path_socket):
    path, s = path_socket
    n = SystemdNotifier.from_env({"NOTIFY_SOCKET": path})
    assert n.enabled
    assert n.ready("3/3 processes up")
    assert recv_fields(s) == ["READY=1", "STATUS=3/3 processes up"]
    assert n.watchdog()
    assert recv_fields(s) == ["WATCHDOG=1"]
    assert n.status("degraded: ekf\nsecond line")  # a newline cannot break the KEY=VALUE framing
    assert recv_fields(s) == ["STATUS=degraded: ekf second line"]
    assert n.extend_timeout(30)
    assert recv_fields(s) == ["EXTEND_TIMEOUT_USEC=30000000"]
    assert n.stopping()
    assert recv_fields(s) == ["STOPPING=1"]
    assert n.sent == 5 and n.failed == 0


def test_abstract_namespace_socket(abstract_socket):
    name, s = abstract_socket
    assert socket_address(name) == "\0" + name[1:]
    n = SystemdNotifier.from_env({"NOTIFY_SOCKET": name})
    assert n.ready()
    assert recv_fields(s) == ["READY=1"]


def test_watchdog_interval_is_half_of_watchdog_usec_and_only_for_our_pid(path_socket):
    path, _ = path_socket
    assert SystemdNotifier.from_env({"NOTIFY_SOCKET": path, "WATCHDOG_USEC": "10000000"}).watchdog_interval_s == 5.0
    mine = {"NOTIFY_SOCKET": path, "WATCHDOG_USEC": "4000000", "WATCHDOG_PID": str(os.getpid())}
    assert SystemdNotifier.from_env(mine).watchdog_interval_s == 2.0
    other = {"NOTIFY_SOCKET": path, "WATCHDOG_USEC": "4000000", "WATCHDOG_PID": str(os.getpid() + 1)}
    assert SystemdNotifier.from_env(other).watchdog_interval_s is None
    assert SystemdNotifier.from_env({"NOTIFY_SOCKET": path, "WATCHDOG_USEC": "garbage"}).watchdog_interval_s is None


def test_outside_systemd_everything_is_a_no_op():
    n = SystemdNotifier.from_env({})
    assert not n.enabled and n.watchdog_interval_s is None
    assert n.ready() is False and n.watchdog() is False


def test_unset_removes_the_variables_so_children_do_not_notify(path_socket):
    path, _ = path_socket
    env = {"NOTIFY_SOCKET": path, "WATCHDOG_USEC": "1000000", "WATCHDOG_PID": "1", "HOME": "/root"}
    n = SystemdNotifier.from_env(env, unset=True)
    assert n.enabled
    assert env == {"HOME": "/root"}
    assert "NOTIFY_SOCKET" not in child_environment({"NOTIFY_SOCKET": path, "PATH": "/bin"})


def test_a_vanished_socket_is_counted_not_raised(tmp_path):
    n = SystemdNotifier(str(tmp_path / "gone.sock"))
    assert n.ready() is False
    assert n.failed == 1 and n.last_error
    with pytest.raises(ValueError):
        SystemdNotifier("relative/path")


def test_watchdog_keeper_pings_at_the_interval_and_withholds_when_unhealthy(path_socket):
    path, s = path_socket
    now = [100.0]
    healthy = [True]
    n = SystemdNotifier(path, watchdog_usec=2_000_000)  # ping every 1 s
    keeper = WatchdogKeeper(n, lambda: healthy[0], clock=lambda: now[0])
    assert keeper.poll()  # first ping at once
    assert recv_fields(s) == ["WATCHDOG=1"]
    now[0] += 0.5
    assert not keeper.poll()  # not yet due
    now[0] += 0.6
    assert keeper.poll()
    healthy[0] = False
    now[0] += 1.1
    assert not keeper.poll() and keeper.withheld == 1  # a stalled service gets no keep-alive
    healthy[0] = True
    assert keeper.poll()
    assert keeper.pings == 3
