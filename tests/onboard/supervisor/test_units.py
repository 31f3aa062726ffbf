"""The systemd unit and `oasis service install`."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import tomllib

import pytest

from onboard import config
from onboard.service import registry
from onboard.service.supervisor import Supervisor, group_niceness
from onboard.service.units import MAX_EXPOSURE, UnitOptions, render_unit, unsafe_exec_paths


def directives(text: str) -> dict[str, str]:
    out = {}
    for line in text.splitlines():
        if "=" in line and not line.startswith("#"):
            k, v = line.split("=", 1)
            out[k] = v
    return out


def test_the_unit_is_a_notify_service_with_watchdog_restart_and_journal():
    d = directives(render_unit())
    assert d["Type"] == "notify" and d["NotifyAccess"] == "main"
    assert d["WatchdogSec"] == "10s" and d["Restart"] == "on-failure"
    assert d["ExecStart"] == "/opt/oasis/.venv/bin/oasis run --config /etc/oasis/oasis.toml -v"
    assert d["ExecStartPre"].endswith("config check /etc/oasis/oasis.toml")
    assert d["StandardOutput"] == d["StandardError"] == "journal"
    assert d["KillMode"] == "mixed"
    assert d["RestartPreventExitStatus"] == "2 78"
    user = directives(render_unit(UnitOptions(user="pi", watchdog_s=6)))
    assert user["User"] == "pi" and user["WatchdogSec"] == "6s" and "video" in user["SupplementaryGroups"]


def test_the_repository_unit_is_the_rendered_default(project_root):
    assert (project_root / "systemd" / "oasis.service").read_text() == render_unit()


@pytest.mark.skipif(shutil.which("systemd-analyze") is None, reason="systemd-analyze not installed")
def test_systemd_accepts_the_unit(tmp_path):
    exe = shutil.which("true")
    unit = tmp_path / "oasis.service"
    unit.write_text(render_unit(UnitOptions(exec_path=exe)))
    r = subprocess.run(["systemd-analyze", "verify", str(unit)], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    assert "oasis.service" not in r.stderr, r.stderr  # no warnings about our unit


def oasis(*args: str, cwd=None) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "onboard.cli.main", *args], capture_output=True, text=True, timeout=60, cwd=cwd
    )


def test_install_dry_run_prints_both_files_and_writes_nothing(tmp_path):
    r = oasis(
        "service",
        "install",
        "--dry-run",
        "--prefix",
        str(tmp_path),
        "--exec",
        "/usr/bin/oasis",
        "--set",
        'zenoh.listen=["tcp/192.168.2.2:7448"]',
    )
    assert r.returncode == 0, r.stderr
    assert f"would write: {tmp_path}/etc/systemd/system/oasis.service" in r.stdout
    assert f"would write: {tmp_path}/etc/oasis/oasis.toml" in r.stdout
    assert "ExecStart=/usr/bin/oasis run --config /etc/oasis/oasis.toml -v" in r.stdout
    assert 'listen = ["tcp/192.168.2.2:7448"]' in r.stdout
    assert list(tmp_path.iterdir()) == []


def test_install_writes_the_unit_and_a_valid_config_and_keeps_an_existing_config(tmp_path):
    r = oasis("service", "install", "--prefix", str(tmp_path), "--exec", "/usr/bin/oasis")
    assert r.returncode == 0, r.stderr
    unit = tmp_path / "etc/systemd/system/oasis.service"
    conf = tmp_path / "etc/oasis/oasis.toml"
    assert directives(unit.read_text())["Type"] == "notify"
    loaded = config.load(conf)  # documented, commented, and valid
    assert loaded == config.OasisConfig()
    assert "# drivers `oasis run` starts" in conf.read_text()
    tomllib.loads(conf.read_text())
    conf.write_text('[vehicle]\nid = "mine"\n')
    r = oasis("service", "install", "--prefix", str(tmp_path), "--exec", "/usr/bin/oasis")
    assert "kept" in r.stdout and conf.read_text() == '[vehicle]\nid = "mine"\n'
    r = oasis("service", "install", "--prefix", str(tmp_path), "--exec", "/usr/bin/oasis", "--force")
    assert "replaced" in r.stdout and config.load(conf).vehicle.id == "bluerov2"


def test_the_unit_runs_as_a_system_user_with_least_privilege():
    text = render_unit()
    d = directives(text)
    assert d["User"] == "oasis" and d["SupplementaryGroups"] == "dialout video"
    assert d["NoNewPrivileges"] == "yes" and d["CapabilityBoundingSet"] == ""
    assert d["ProtectSystem"] == "strict" and d["ProtectHome"] == "yes" and d["PrivateTmp"] == "yes"
    assert d["StateDirectory"] == "oasis" and d["LogsDirectory"] == "oasis"
    assert set(d["RestrictAddressFamilies"].split()) == {"AF_INET", "AF_INET6", "AF_UNIX", "AF_NETLINK"}
    assert d["DevicePolicy"] == "closed"
    assert {"char-ttyUSB rw", "char-video4linux rw"} <= {
        line.split("=", 1)[1] for line in text.splitlines() if line.startswith("DeviceAllow=")
    }
    assert int(d["CPUWeight"]) < 100 and d["MemoryMax"]
    assert "Nice" not in d, "no negative Nice: the stack must not outrank mavlink-router"


@pytest.mark.skipif(shutil.which("systemd-analyze") is None, reason="systemd-analyze not installed")
def test_systemd_analyze_rates_the_unit_ok(tmp_path):
    unit = tmp_path / "oasis.service"
    unit.write_text(render_unit(UnitOptions(exec_path=shutil.which("true"))))
    r = subprocess.run(
        ["systemd-analyze", "security", "--offline=true", f"--threshold={int(MAX_EXPOSURE * 10)}", str(unit)],
        capture_output=True,
        text=True,
        timeout=60,
    )
    line = [x for x in r.stdout.splitlines() if "Overall exposure level" in x]
    assert r.returncode == 0 and line, (r.stdout[-2000:], r.stderr)
    exposure = float(line[0].split(":")[1].split()[0])
    assert exposure <= MAX_EXPOSURE, line[0]
    bare = tmp_path / "bare.service"  # the score is meaningful: an unhardened unit fails the same gate
    bare.write_text(f"[Service]\nExecStart={shutil.which('true')}\n")
    r = subprocess.run(
        ["systemd-analyze", "security", "--offline=true", f"--threshold={int(MAX_EXPOSURE * 10)}", str(bare)],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert r.returncode != 0


def _venv(root, mode: int = 0o755):
    (root / "bin").mkdir(parents=True)
    (root / "lib/python3.11/site-packages").mkdir(parents=True)
    (root / "pyvenv.cfg").write_text("home = /usr/bin\n")
    exe = root / "bin" / "oasis"
    exe.write_text("#!/bin/sh\n")
    exe.chmod(0o755)
    for p in (root, root / "bin", root / "lib", root / "lib/python3.11", root / "lib/python3.11/site-packages"):
        p.chmod(mode)
    return exe


@pytest.mark.skipif(os.geteuid() != 0, reason="needs root to create root-owned and foreign-owned trees")
def test_exec_into_a_user_writable_venv_is_detected(tmp_path):
    tmp_path.chmod(0o755)
    clean = _venv(tmp_path / "clean")
    assert unsafe_exec_paths(str(clean)) == []
    writable = _venv(tmp_path / "writable")
    (tmp_path / "writable/lib/python3.11/site-packages").chmod(0o777)
    assert any("writable by its group or by others" in p for p in unsafe_exec_paths(str(writable)))
    foreign = _venv(tmp_path / "foreign")
    src = tmp_path / "checkout"
    src.mkdir()
    os.chown(src, 1000, 1000)  # an editable install of a user's checkout
    (tmp_path / "foreign/lib/python3.11/site-packages/__editable__.oasis.pth").write_text(f"{src}\n")
    assert any("owned by uid 1000" in p for p in unsafe_exec_paths(str(foreign)))
    assert unsafe_exec_paths(str(tmp_path / "missing")) != []


def test_perception_workers_run_niced_and_nothing_is_negative():
    c = config.load(None, ["run.drivers=[]", 'run.components=["perception", "ekf"]'])
    plan = registry.plan(c)
    sup = Supervisor(c, plan, python="/py")
    by_name = {g.name: g for g in plan.groups}
    assert group_niceness(c.run.nice, by_name["perception"]) == 10
    assert group_niceness(c.run.nice, by_name["ekf"]) == 0
    assert group_niceness(["ekf=-5"], by_name["ekf"]) == 0  # never below 0
    argv = sup.command(by_name["perception"])
    if shutil.which("nice"):
        assert argv[1:3] == ["-n", "10"] and argv[3] == "/py"
    assert sup.command(by_name["ekf"])[0] == "/py"
