"""The BlueOS extension's build context (Dockerfile, blueos/): every COPY source exists and is not
ignored, the LABELs are what the Extensions Manager expects (valid JSON, host networking, the persistent
bind), and the entrypoint, run outside a container with a temporary data directory, writes the config,
starts the supervisor with the web page and stops cleanly on SIGTERM. (No container engine runs here.)"""

from __future__ import annotations

import fnmatch
import json
import os
import re
import shlex
import signal
import subprocess
import sys
import time
import tomllib
import urllib.request
from pathlib import Path

import pytest

from onboard.bus.session import free_tcp_port
from onboard.config import load

ROOT = Path(__file__).resolve().parents[2]
OASIS = Path(sys.executable).with_name("oasis")
BIND = "/usr/blueos/extensions/oasis:/app"
TYPES = {"device-integration", "tool", "example", "other", "theme", "education"}


def instructions() -> list[tuple[str, str]]:
    """(INSTRUCTION, arguments) of the Dockerfile, continuation lines joined."""
    text = re.sub(r"\\\n", "", (ROOT / "Dockerfile").read_text())
    out = []
    for line in text.splitlines():
        line = line.strip()
        if line and not line.startswith("#"):
            word, _, rest = line.partition(" ")
            out.append((word.upper(), rest.strip()))
    return out


def labels() -> dict[str, str]:
    found: dict[str, str] = {}
    for word, rest in instructions():
        if word == "LABEL":
            for item in shlex.split(rest):
                key, _, value = item.partition("=")
                found[key] = value
    return found


def ignored(path: str) -> bool:
    patterns = [
        p.strip() for p in (ROOT / ".dockerignore").read_text().splitlines() if p.strip() and not p.startswith("#")
    ]
    return any(fnmatch.fnmatch(path, p) or path.startswith(p.rstrip("/") + "/") for p in patterns)


def test_every_copied_file_is_in_the_build_context():
    copies = [shlex.split(rest) for word, rest in instructions() if word == "COPY"]
    assert copies
    for args in copies:
        for src in args[:-1]:
            assert (ROOT / src).exists(), f"COPY {src}: not in the repository"
            assert not ignored(src), f"COPY {src}: excluded by .dockerignore"
    assert ignored(".venv") and ignored("models/build") and ignored(".git")


def test_labels_are_what_the_extensions_manager_reads():
    lab = labels()
    assert re.fullmatch(r"\d+\.\d+\.\d+", lab["version"])
    perms = json.loads(lab["permissions"])
    host = perms["HostConfig"]
    assert host["NetworkMode"] == "host" and BIND in host["Binds"]
    profile = tomllib.loads((ROOT / "blueos" / "oasis.toml").read_text())
    assert f"{profile['web']['port']}/tcp" in perms["ExposedPorts"]
    assert all({"name", "email"} <= set(a) for a in json.loads(lab["authors"]))
    assert {"about", "name", "email"} <= set(json.loads(lab["company"]))
    assert lab["type"] in TYPES
    tags = json.loads(lab["tags"])
    assert 0 < len(tags) <= 10 and all(t == t.lower() for t in tags)
    assert "{tag}" in lab["readme"] and lab["readme"].startswith("https://")
    assert {"website", "support", "docs"} <= set(json.loads(lab["links"]))
    assert re.fullmatch(r"core\s*>=\s*\d+(\.\d+)*", lab["requirements"])


def test_entrypoint_runs_under_tini_and_installs_the_vehicle_extra():
    entry = [json.loads(rest) for word, rest in instructions() if word == "ENTRYPOINT"][-1]
    assert entry[0].endswith("/tini") and entry[1] == "--" and entry[2].endswith("blueos/entrypoint.sh")
    runs = " ".join(rest for word, rest in instructions() if word == "RUN")
    assert ".[vehicle]" in runs and "oasis models setup" in runs and "tini" in runs
    extras = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["optional-dependencies"]
    assert "vehicle" in extras


def test_the_blueos_profile_is_a_valid_config_that_needs_no_manual_endpoint():
    cfg = load(ROOT / "blueos" / "oasis.toml")
    assert cfg.autopilot.endpoint == "tcp:127.0.0.1:5777"  # BlueOS' router "Internal Link"
    assert cfg.web.enabled and cfg.web.host == "0.0.0.0"


def _children(pid: int) -> list[int]:
    """Processes whose parent is ``pid`` (the supervisor's workers)."""
    kids = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        if int(fields[1]) == pid:  # field 4 of stat: parent pid
            kids.append(int(stat.parent.name))
    return kids


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state != "Z"


def _environment(data: Path) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if k not in ("OASIS_CONFIG", "NOTIFY_SOCKET", "STATE_DIRECTORY")}
    env.update(OASIS_DATA_DIR=str(data), OASIS_BIN=str(OASIS), PYTHONPATH=str(ROOT))
    return env


@pytest.mark.slow
def test_entrypoint_outside_a_container_starts_the_supervisor_and_stops_on_sigterm(tmp_path):
    web_port, bus_port = free_tcp_port(), free_tcp_port()
    data = tmp_path / "app"
    proc = subprocess.Popen(
        [
            "sh",
            str(ROOT / "blueos" / "entrypoint.sh"),
            "--set",
            "run.drivers=[]",
            "--set",
            "run.components=[]",
            "--set",
            "web.host=127.0.0.1",
            "--set",
            f"web.port={web_port}",
            "--set",
            f'zenoh.listen=["tcp/127.0.0.1:{bus_port}"]',
        ],
        env=_environment(data),
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        start_new_session=True,
    )
    try:
        deadline = time.monotonic() + 90
        service = None
        while time.monotonic() < deadline and proc.poll() is None:
            try:
                with urllib.request.urlopen(f"http://127.0.0.1:{web_port}/register_service", timeout=2) as r:
                    service = json.loads(r.read())
                    break
            except OSError:
                time.sleep(0.3)
        assert service is not None, proc.stdout.read().decode() if proc.poll() is not None else "no web page"
        assert service["name"] == "OASIS"
        assert (data / "config" / "oasis.toml").read_text() == (ROOT / "blueos" / "oasis.toml").read_text()
        assert all((data / d).is_dir() for d in ("state", "recordings", "pki"))
        cmdline = Path(f"/proc/{proc.pid}/cmdline").read_bytes().split(b"\0")
        assert b"run" in cmdline and not cmdline[0].endswith(b"sh"), cmdline  # the script exec'd the supervisor
        workers = _children(proc.pid)
        assert workers, "the supervisor started no worker for the web unit"
        proc.send_signal(signal.SIGTERM)
        rc = proc.wait(timeout=60)
        out = proc.stdout.read().decode()
        assert rc == 0, out
        end = time.monotonic() + 10
        while time.monotonic() < end and any(_alive(w) for w in workers):
            time.sleep(0.1)
        assert not any(_alive(w) for w in workers), "workers left behind"
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()


def test_a_broken_config_in_the_bind_is_kept_and_refused_with_ex_config(tmp_path):
    data = tmp_path / "app"
    (data / "config").mkdir(parents=True)
    (data / "config" / "oasis.toml").write_text("[web]\nport = 'eighty'\n")
    r = subprocess.run(
        ["sh", str(ROOT / "blueos" / "entrypoint.sh")],
        env=_environment(data),
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert r.returncode == 78
    assert "web.port" in r.stderr and "not valid" in r.stderr
    assert (data / "config" / "oasis.toml").read_text() == "[web]\nport = 'eighty'\n"


@pytest.mark.slow
def test_the_image_builds_where_a_container_engine_runs(tmp_path):
    """Only with OASIS_DOCKER_BUILD=1 and a reachable engine: the build installs gtsam/onnxruntime and derives
    the models (minutes), too long for every CI run."""
    import shutil

    if not os.environ.get("OASIS_DOCKER_BUILD"):
        pytest.skip("set OASIS_DOCKER_BUILD=1 to build the image")
    if shutil.which("docker") is None or subprocess.run(["docker", "info"], capture_output=True).returncode != 0:
        pytest.skip("no container engine reachable (docker info fails)")
    tag = "oasis-blueos-test:ci"
    r = subprocess.run(["docker", "build", "-t", tag, str(ROOT)], capture_output=True, text=True, timeout=3600)
    assert r.returncode == 0, r.stderr[-4000:]
    inspect = subprocess.run(
        ["docker", "image", "inspect", tag, "--format", "{{json .Config.Labels}}"],
        capture_output=True,
        text=True,
        check=True,
    )
    built = json.loads(inspect.stdout)
    assert json.loads(built["permissions"]) == json.loads(labels()["permissions"])
