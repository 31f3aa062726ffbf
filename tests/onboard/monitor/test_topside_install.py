"""A topside install (monitor, Foxglove bridge, recorder) runs without the vehicle's heavy dependencies:
gtsam, onnxruntime and onnx are an extra (``vehicle``), and the topside code never imports them. Checked in
a subprocess where those packages cannot be imported (a meta-path blocker in sitecustomize)."""

from __future__ import annotations

import os
import subprocess
import sys
import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parents[3]
HEAVY = ("gtsam", "onnxruntime", "onnx")
BLOCKER = f"""
import importlib.abc, sys
class _Block(importlib.abc.MetaPathFinder):
    def find_spec(self, name, path=None, target=None):
        if name.split(".")[0] in {HEAVY!r}:
            raise ModuleNotFoundError(f"No module named {{name!r}} (topside install)", name=name)
        return None
sys.meta_path.insert(0, _Block())
"""


def _run(tmp_path: Path, *args: str) -> subprocess.CompletedProcess:
    (tmp_path / "sitecustomize.py").write_text(BLOCKER)
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(tmp_path), str(ROOT)]))
    return subprocess.run([sys.executable, *args], cwd=ROOT, env=env, capture_output=True, text=True, timeout=120)


def test_the_heavy_packages_are_the_vehicle_extra_and_dev_still_gets_them():
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    core = " ".join(project["dependencies"])
    extras = project["optional-dependencies"]
    for name in HEAVY:
        assert f'"{name}' not in repr(project["dependencies"]) and not any(
            d.startswith(name + ">") for d in project["dependencies"]
        ), core
        assert any(d.startswith(name + ">") for d in extras["vehicle"])
    assert (
        "oasis-slam[vehicle]" in extras["dev"]
    )  # ./run.sh installs .[dev]: the vehicle, demo and tests keep everything
    assert {"foxglove-sdk", "websockets"} <= {d.split(">")[0] for d in extras["topside"]}


def test_monitor_help_and_topside_modules_work_where_gtsam_onnxruntime_onnx_are_absent(tmp_path):
    blocked = _run(tmp_path, "-c", "import gtsam")
    assert blocked.returncode != 0 and "topside install" in blocked.stderr  # the blocker works
    r = _run(tmp_path, "-m", "onboard.cli.main", "monitor", "--help")
    assert r.returncode == 0, r.stderr
    assert "--foxglove" in r.stdout
    r = _run(tmp_path, "-m", "onboard.cli.main", "record", "--help")
    assert r.returncode == 0, r.stderr
    code = (
        "import sys; import onboard.monitor.app, onboard.monitor.foxglove_bridge, onboard.monitor.recorder, "
        "onboard.monitor.web, drivers.record.recorder, onboard.cli.main as m; m.build_parser(); "
        f"print(sorted(n for n in sys.modules if n.split('.')[0] in {HEAVY!r}))"
    )
    r = _run(tmp_path, "-c", code)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == "[]"
