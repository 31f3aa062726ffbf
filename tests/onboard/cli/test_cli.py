"""The installed ``oasis`` console script."""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from onboard.cli.main import COMMANDS


def _oasis() -> list[str]:
    exe = Path(sys.executable).parent / "oasis"
    if exe.exists():
        return [str(exe)]
    found = shutil.which("oasis")
    return [found] if found else [sys.executable, "-m", "onboard.cli.main"]


def _run(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([*_oasis(), *args], capture_output=True, text=True, timeout=120)


def test_help_lists_every_subcommand_with_a_description() -> None:
    out = _run("--help")
    assert out.returncode == 0
    for name, _module in COMMANDS:
        assert f"    {name} " in out.stdout or f"    {name}\n" in out.stdout, name


@pytest.mark.parametrize("name", [name for name, _ in COMMANDS])
def test_each_subcommand_has_help(name: str) -> None:
    out = _run(name, "--help")
    assert out.returncode == 0, out.stderr
    assert out.stdout.startswith("usage: oasis " + name)


def test_bus_list_prints_the_registry() -> None:
    from onboard.bus.streams import STREAMS

    out = _run("bus", "list", "--set", "vehicle.id=rov7")
    assert out.returncode == 0, out.stderr
    for s in STREAMS.values():
        assert s.msgtype in out.stdout
    assert "oasis/rov7/sonar/ping" in out.stdout and "oasis/rov7/health/*" in out.stdout


def test_config_show_is_valid_toml_that_check_accepts(tmp_path: Path) -> None:
    out = _run("config", "show", "--set", "sonar.range_m=30")
    assert out.returncode == 0, out.stderr
    p = tmp_path / "shown.toml"
    p.write_text(out.stdout)
    assert "range_m = 30.0" in out.stdout and "# maximum range; a number in [0.1, 200.0] (m)" in out.stdout
    ok = _run("config", "check", str(p))
    assert ok.returncode == 0 and "valid" in ok.stdout


def test_config_check_reports_key_value_and_form(tmp_path: Path) -> None:
    p = tmp_path / "bad.toml"
    p.write_text('[dvl]\nkind = "nortek"\n')
    out = _run("config", "check", str(p))
    assert out.returncode == 2
    assert "dvl.kind" in out.stderr and "'nortek'" in out.stderr and "one of" in out.stderr
