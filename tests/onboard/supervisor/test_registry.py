"""Which units `oasis run` starts and how they are grouped into processes."""

from __future__ import annotations

import subprocess
import sys

import pytest

from onboard import config
from onboard.service import registry
from onboard.service.registry import COMPONENT, DRIVER, UNKNOWN, UnitError
from onboard.service.supervisor import Supervisor, router_endpoint, worker_overrides

BEACON = "beacon=tests.onboard.supervisor.beacon:Beacon"


def cfg(*overrides: str) -> config.OasisConfig:
    return config.load(None, list(overrides))


def groups(plan: registry.Plan) -> list[list[str]]:
    return [[u.name for u in g.units] for g in plan.groups]


def test_the_mavlink_units_share_a_process_with_the_alerts_and_the_rest_run_alone(monkeypatch):
    monkeypatch.setattr(
        registry, "_drivers", lambda: {"oculus": "drivers.oculus.driver", "ardusub": "drivers.ardusub.driver"}
    )
    plan = registry.plan(cfg('run.drivers=["oculus", "ardusub"]', 'run.components=["ekf", "autopilot_output"]'))
    assert groups(plan) == [["ardusub", "autopilot_output", "health_alerts"], ["oculus"], ["ekf"]]
    kinds = {u.name: (u.kind, u.health_name) for u in plan.units}
    assert kinds["oculus"] == (DRIVER, "driver_oculus")
    assert kinds["ekf"] == (COMPONENT, "ekf")
    assert plan.groups[0].health_names == ("driver_ardusub", "autopilot_output", "health_alerts")


def test_replay_mode_keeps_the_output_and_its_alerts_together(monkeypatch):
    monkeypatch.setattr(registry, "_drivers", lambda: {"ardusub": "drivers.ardusub.driver"})
    plan = registry.plan(cfg("run.drivers=[]", 'run.components=["ekf", "autopilot_output"]'))
    assert groups(plan) == [["autopilot_output", "health_alerts"], ["ekf"]]
    plan = registry.plan(cfg("run.drivers=[]", 'run.components=["ekf"]'))
    assert groups(plan) == [["ekf"]]
    assert any("no STATUSTEXT" in n for n in plan.notes)
    plan = registry.plan(cfg("run.drivers=[]", 'run.components=["autopilot_output"]', "run.statustext=false"))
    assert groups(plan) == [["autopilot_output"]]


def test_unknown_and_unimportable_units_are_reported_before_anything_starts(monkeypatch):
    monkeypatch.setattr(registry, "_drivers", lambda: {"oculus": "drivers.oculus.driver"})
    plan = registry.plan(
        cfg(
            'run.drivers=["oculus", "sidescan"]',
            'run.components=["x"]',
            'run.extra_components=["x=onboard.not_written_yet:Thing"]',
        )
    )
    missing = plan.missing()
    assert set(missing) == {"sidescan", "x"}
    assert "unknown unit 'sidescan'" in missing["sidescan"]
    assert "onboard.not_written_yet" in missing["x"]
    assert {u.name: u.kind for u in plan.units}["sidescan"] == UNKNOWN
    assert groups(plan.without(set(missing))) == [["oculus"]]


def test_without_the_link_units_the_alerts_go_too(monkeypatch):
    monkeypatch.setattr(registry, "_drivers", lambda: {"ardusub": "drivers.ardusub.driver"})
    plan = registry.plan(cfg('run.drivers=["ardusub"]', 'run.components=["ekf"]'))
    assert groups(plan.without({"ardusub"})) == [["ekf"]]


def test_extra_components_and_their_errors():
    c = cfg(f'run.extra_components=["{BEACON}"]', "run.drivers=[]", 'run.components=["beacon"]')
    plan = registry.plan(c)
    assert groups(plan) == [["beacon"]] and plan.missing() == {}
    factory = plan.units[0].load()
    assert factory(c).name == "beacon"
    with pytest.raises(UnitError, match="NAME=module:factory"):
        registry.component_table(cfg('run.extra_components=["nonsense"]'))
    bad = registry.unit("b", cfg('run.extra_components=["b=tests.onboard.supervisor.beacon:Nope"]'))
    with pytest.raises(UnitError, match="has no callable Nope"):
        bad.load()


def test_a_unit_in_two_colocation_groups_is_refused(monkeypatch):
    monkeypatch.setattr(registry, "_drivers", lambda: {"ardusub": "m", "dvl": "m"})
    with pytest.raises(UnitError, match="in two groups"):
        registry.plan(
            cfg(
                'run.drivers=["ardusub", "dvl"]',
                'run.components=["ekf", "autopilot_output"]',
                'run.colocate=["ardusub+autopilot_output", "dvl+ekf", "ekf+autopilot_output"]',
            )
        )


def test_workers_dial_the_supervisors_router():
    assert router_endpoint(["tcp/0.0.0.0:7448"]) == "tcp/127.0.0.1:7448"
    assert router_endpoint(["tcp/[::]:7448"]) == "tcp/[::1]:7448"
    assert router_endpoint(["unixsock-stream//tmp/x", "tcp/192.168.2.2:7448"]) == "tcp/192.168.2.2:7448"
    with pytest.raises(ValueError, match="fixed port"):
        router_endpoint(["tcp/127.0.0.1:0"])
    c = cfg('zenoh.listen=["tcp/0.0.0.0:7448"]')
    assert worker_overrides(c) == ["zenoh.mode=client", 'zenoh.connect=["tcp/127.0.0.1:7448"]', "zenoh.listen=[]"]
    assert worker_overrides(cfg("run.bus=external")) == []
    # the overrides parse back into a valid client config
    worker = config.load(None, worker_overrides(c))
    assert worker.zenoh.mode == "client" and worker.zenoh.connect == ["tcp/127.0.0.1:7448"]


def test_the_worker_command_line_carries_the_config(tmp_path):
    path = tmp_path / "oasis.toml"
    path.write_text('[vehicle]\nid = "rov7"\n')
    c = config.load(path, ["run.drivers=[]"])
    plan = registry.plan(c, components=["ekf"])
    sup = Supervisor(c, plan, config_path=str(path), overrides=["run.drivers=[]"], verbosity=1, python="/py")
    argv = sup.command(plan.groups[0])
    assert argv[:6] == ["/py", "-m", "onboard.cli.main", "run", "--only", "ekf"]
    assert argv[argv.index("--config") + 1] == str(path)
    sets = [argv[i + 1] for i, a in enumerate(argv) if a == "--set"]
    assert sets[0] == "run.drivers=[]" and "zenoh.mode=client" in sets
    assert argv[-1] == "-v"


def test_oasis_run_refuses_to_start_with_missing_units_and_lists_the_plan(project_root):
    base = [
        sys.executable,
        "-m",
        "onboard.cli.main",
        "run",
        "--set",
        "run.drivers=[]",
        "--set",
        'run.components=["beacon", "nope"]',
        "--set",
        f'run.extra_components=["{BEACON}", "nope=onboard.nope:Nope"]',
    ]
    r = subprocess.run(base, cwd=project_root, capture_output=True, text=True, timeout=60)
    assert r.returncode == 2
    assert "nope: module onboard.nope is not installed" in r.stderr and "--skip-missing" in r.stderr
    r = subprocess.run(base + ["--list"], cwd=project_root, capture_output=True, text=True, timeout=60)
    assert r.returncode == 0
    assert "process beacon" in r.stdout and "MISSING" in r.stdout
