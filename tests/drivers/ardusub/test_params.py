"""ArduSub parameters (drivers/ardusub/params.py, ``oasis autopilot params``) against the simulator's
ArduSub emulator over real MAVLink: read, compare, PARAM_SET with confirmation, the reboot notice;
the README table and the QGroundControl file agree with the one list in code."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from drivers.ardusub.params import (
    markdown_table,
    parse_qgc_params_file,
    qgc_params_file,
    required_params,
)
from onboard.bus.session import free_tcp_port
from onboard.cli.main import main
from onboard.config import OasisConfig
from onboard.harness.sim.core import Simulation
from onboard.harness.sim.emulators.ardusub import ArduSubEmulator
from onboard.harness.sim.emulators.base import SimClock
from onboard.harness.sim.scenario import load_scenario

ROOT = Path(__file__).resolve().parents[3]


@pytest.fixture(scope="module")
def sim():
    return Simulation(
        load_scenario(
            "run3",
            [
                "camera.width=160",
                "camera.height=120",
                "camera.fx=95.35",
                "camera.fy=96.025",
                "camera.cx=80.0",
                "camera.cy=60.0",
            ],
        )
    )


@pytest.fixture
def autopilot(sim, request):
    port = free_tcp_port()
    drop = getattr(request, "param", None)  # a parameter this firmware lacks
    emu = ArduSubEmulator(sim, SimClock(), endpoint=f"udpout:127.0.0.1:{port}")
    if drop:
        del emu.params[drop]
    emu.start()
    emu.port = port
    try:
        yield emu
    finally:
        emu.stop()


def _cli(emu, *args: str) -> int:
    return main(["autopilot", "params", *args, "--endpoint", f"udpin:127.0.0.1:{emu.port}", "--timeout", "20"])


def test_check_lists_what_differs_then_apply_sets_it_and_says_to_reboot(autopilot, capsys):
    assert _cli(autopilot, "--check") == 1
    out = capsys.readouterr().out
    assert re.search(r"differs\s+VISO_TYPE\s+have\s+0\s+need\s+1", out)
    assert re.search(r"ok\s+EK3_SRC1_POSZ", out)
    assert _cli(autopilot, "--apply", "--yes") == 0
    out = capsys.readouterr().out
    assert "set VISO_TYPE = 1" in out and "reboot the autopilot" in out and "RNGFND1_TYPE" in out
    wanted = {p.name: p.value for p in required_params(OasisConfig())}
    assert {n: v for n, v in autopilot.params_set} == {n: wanted[n] for n, _ in autopilot.params_set}
    assert {"VISO_TYPE", "EK3_SRC1_POSXY", "EK3_SRC1_VELXY", "RNGFND1_TYPE"} <= {n for n, _ in autopilot.params_set}
    assert all(autopilot.params[n][0] == v for n, v in wanted.items())
    assert _cli(autopilot, "--check") == 0
    assert "all parameters as OASIS needs them" in capsys.readouterr().out


def test_apply_asks_and_a_no_leaves_the_parameter(autopilot, capsys, monkeypatch):
    answers = []

    def answer(prompt: str) -> str:
        answers.append(prompt)
        return "n" if "VISO_TYPE" in prompt else "y"

    monkeypatch.setattr("builtins.input", answer)
    assert _cli(autopilot, "--apply") == 1  # one still differs
    assert any("set VISO_TYPE from 0 to 1?" in a for a in answers)
    assert autopilot.params["VISO_TYPE"][0] == 0 and autopilot.params["EK3_SRC1_POSXY"][0] == 6
    assert "VISO_TYPE" not in {n for n, _ in autopilot.params_set}


@pytest.mark.parametrize("autopilot", ["RNGFND1_TYPE"], indirect=True)
def test_a_parameter_the_firmware_lacks_is_reported_missing(autopilot, capsys):
    assert _cli(autopilot, "--check") == 1
    out = capsys.readouterr().out
    assert re.search(r"missing\s+RNGFND1_TYPE", out) and "not on this firmware: RNGFND1_TYPE" in out


def test_no_autopilot_is_a_clear_error(capsys):
    port = free_tcp_port()
    assert main(["autopilot", "params", "--check", "--endpoint", f"udpin:127.0.0.1:{port}", "--timeout", "0.5"]) == 3
    assert "no heartbeat" in capsys.readouterr().err


def test_the_list_follows_the_configuration():
    cfg = OasisConfig()
    cfg.output.message, cfg.output.send_velocity_delta = "vision_position_estimate", False
    cfg.rangefinder.distance_sensor = "off"
    cfg.output.vis_verr_max_mps = 0.7
    params = {p.name: p.value for p in required_params(cfg)}
    assert params["EK3_SRC1_VELXY"] == 0 and "RNGFND1_TYPE" not in params and params["EK3_VIS_VERR_MAX"] == 0.7
    cfg.output.send_velocity_delta = True
    assert {p.name: p.value for p in required_params(cfg)}["EK3_SRC1_VELXY"] == 6


def test_readme_table_and_params_file_are_the_code_list():
    wanted = required_params(OasisConfig())
    readme = (ROOT / "README.md").read_text()
    assert markdown_table(wanted) in readme, "README table out of date: oasis autopilot params --markdown"
    shipped = (ROOT / "docs" / "ardusub" / "oasis.params").read_text()
    assert shipped == qgc_params_file(wanted), "docs/ardusub/oasis.params: oasis autopilot params --write it"
    assert parse_qgc_params_file(shipped) == {p.name: float(p.text()) for p in wanted}
