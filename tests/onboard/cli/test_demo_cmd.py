"""``oasis demo``: the live path end to end on a short dive (emulators -> drivers -> Zenoh -> pipeline -> MAVLink)."""

from __future__ import annotations

import json

import pytest

from drivers.oculus.protocol import PING_RATE_HZ
from onboard.cli.main import main


def test_demo_command_is_registered(capsys):
    with pytest.raises(SystemExit) as exc:
        main(["demo", "--help"])
    assert exc.value.code == 0
    assert "--duration" in capsys.readouterr().out


@pytest.mark.slow(seconds=45)
def test_short_live_dive_reaches_the_autopilot_and_is_scored(tmp_path, capsys):
    out = tmp_path / "demo"
    code = main(
        [
            "demo",
            "run3",
            "--duration",
            "15",
            "--in-process",
            "--out",
            str(out),
            "--no-figures",
            "--cache",
            str(tmp_path / "cache"),
        ]
    )
    captured = capsys.readouterr()
    err = captured.err
    assert code == 0, err[-3000:]
    # the dive was rendered beforehand and streamed: the summary counts the frames offered and perceived
    assert "rendering it once" in err and "Camera frames offered" in captured.out
    res = json.loads((out / "results.json").read_text())
    # every live stream arrived and the position reached the emulated ArduSub
    assert res["counts"].get("nav/odometry", 0) > 50 and res["counts"].get("nav/corrected", 0) > 10, res["counts"]
    assert res["autopilot"] and res["autopilot"]["messages"] > 10
    # 15 s of DVL dead reckoning in a pool: centimetres, not metres
    assert res["methods"]["odometry"]["ape_rmse_m"] < 0.5
    assert {"ekf", "mapper", "perception", "fusion"} <= set(res["health"])


# --- the demo's own behaviour, without the live stack ---------------------------------------------


def _scenario():
    from onboard.harness.sim.scenario import load_scenario

    return load_scenario("run3", ["duration_s=10"])


def test_demo_config_points_at_the_emulators_and_tolerates_a_slow_perception():
    from onboard.harness.eval import demo

    ports = demo.DemoPorts.allocate()
    cfg = demo.demo_config(_scenario(), ports, demo.DemoOptions())
    assert cfg.sonar.tcp_port == ports.oculus_tcp and cfg.dvl.port == ports.dvl_tcp
    assert str(ports.camera_http) in cfg.camera.source and str(ports.mavlink_udp) in cfg.autopilot.endpoint
    # pings of the whole tolerated perception latency stay buffered for the pairing
    ping_hz = PING_RATE_HZ[cfg.sonar.ping_rate]
    assert cfg.fusion.ping_buffer_size >= ping_hz * demo.DEMO_MAX_LATENCY_S
    assert cfg.run.health_timeout_s >= demo.DEMO_MAX_LATENCY_S
    # the user's --set still wins
    cfg2 = demo.demo_config(_scenario(), ports, demo.DemoOptions(config_overrides=["fusion.ping_buffer_size=7"]))
    assert cfg2.fusion.ping_buffer_size == 7


def _script_stack(monkeypatch, code: str):
    import sys

    from onboard.harness.eval import demo

    monkeypatch.setattr(demo, "stack_command", lambda cfg_path, opts: [sys.executable, "-c", code])


def test_a_stack_that_does_not_start_fails_the_demo_with_its_log(tmp_path, monkeypatch):
    from onboard.harness.eval import demo

    _script_stack(monkeypatch, "import sys; print('router: address in use'); sys.exit(3)")
    lines: list[str] = []
    code = demo.run_demo(
        demo.DemoOptions(scenario="run3", duration_s=10, out=tmp_path, startup_timeout_s=20, prerendered=False),
        log=lines.append,
    )
    text = "\n".join(lines)
    assert code == 2
    assert "FAILED" in text and "exited with code 3" in text and "router: address in use" in text


def test_the_stack_and_its_workers_are_stopped_when_the_demo_fails(tmp_path, monkeypatch):
    import os
    import time

    from onboard import bus as busmod
    from onboard.harness.eval import demo

    pids = tmp_path / "pids"
    # a "supervisor" with one worker in its process group; both would run for minutes
    _script_stack(
        monkeypatch,
        (
            "import os, subprocess, sys, time\n"
            "w = subprocess.Popen([sys.executable, '-c', 'import time; time.sleep(300)'])\n"
            f"open({str(pids)!r}, 'w').write(f'{{os.getpid()}} {{w.pid}}')\n"
            "time.sleep(300)\n"
        ),
    )
    monkeypatch.setattr(demo, "_wait_port", lambda port, timeout_s, proc: True)

    def no_router(*args, **kwargs):
        for _ in range(100):
            if pids.exists() and pids.read_text().strip():
                break
            time.sleep(0.1)
        raise RuntimeError("no Zenoh router on the demo's port")

    monkeypatch.setattr(busmod.Bus, "open", staticmethod(no_router))
    lines: list[str] = []
    code = demo.run_demo(
        demo.DemoOptions(scenario="run3", duration_s=10, out=tmp_path, prerendered=False), log=lines.append
    )
    assert code == 1
    assert any("FAILED" in line and "no Zenoh router" in line for line in lines), lines
    for pid in map(int, pids.read_text().split()):
        try:
            os.kill(pid, 0)
            with open(f"/proc/{pid}/stat") as f:
                alive = f.read().split(")")[-1].split()[0] != "Z"  # a zombie has exited
        except (ProcessLookupError, FileNotFoundError):
            alive = False
        assert not alive, f"process {pid} of the stack survived the demo"


def test_the_prerendered_demo_runs_at_the_vehicle_rates():
    """Streaming the dive rendered beforehand, the demo keeps the vehicle's perception rate and the
    scenario's ping rate, and asks for a recording with frames at the perception's rate."""
    from onboard.config import OasisConfig
    from onboard.harness.eval import demo

    sc = _scenario()
    cfg = demo.demo_config(sc, demo.DemoPorts.allocate(), demo.DemoOptions())
    assert cfg.perception.rate_hz == OasisConfig().perception.rate_hz == 2.0
    assert PING_RATE_HZ[cfg.sonar.ping_rate] == sc.sonar.rate_hz == 10.0
    assert cfg.fusion.ping_buffer_size >= 10.0 * demo.DEMO_MAX_LATENCY_S
    assert demo.demo_scenario_overrides(demo.DemoOptions(duration_s=20)) == [
        "camera.offline_rate_hz=2",
        "duration_s=20",
    ]
    assert demo.demo_scenario_overrides(demo.DemoOptions(scenario_overrides=["camera.offline_rate_hz=5"])) == [
        "camera.offline_rate_hz=5"
    ]


def test_the_camera_emulator_serves_the_perception_rate_unless_told_otherwise():
    from onboard.config import OasisConfig
    from onboard.harness.eval import demo

    ports = demo.DemoPorts.allocate()
    cfg = demo.demo_config(_scenario(), ports, demo.DemoOptions(prerendered=False))
    assert cfg.perception.rate_hz == demo.DEMO_CAMERA_HZ < OasisConfig().perception.rate_hz  # sized for 2 cores
    assert PING_RATE_HZ[cfg.sonar.ping_rate] == 10.0
    assert cfg.fusion.ping_buffer_size >= 10.0 * demo.DEMO_MAX_LATENCY_S
    told = demo.demo_config(
        _scenario(),
        ports,
        demo.DemoOptions(config_overrides=["perception.rate_hz=2", "sonar.ping_rate=2"], prerendered=False),
    )
    assert told.perception.rate_hz == 2.0 and PING_RATE_HZ[told.sonar.ping_rate] == 40.0
    assert told.fusion.ping_buffer_size >= 40.0 * demo.DEMO_MAX_LATENCY_S  # buffered for the rate asked for
    assert demo.demo_scenario_overrides(demo.DemoOptions(duration_s=20, prerendered=False)) == [
        f"camera.rate_hz={demo.DEMO_CAMERA_HZ:g}",
        "duration_s=20",
    ]
    assert demo.demo_scenario_overrides(
        demo.DemoOptions(scenario_overrides=["camera.rate_hz=10"], prerendered=False)
    ) == ["camera.rate_hz=10"]
