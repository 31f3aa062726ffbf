"""Every runtime dependency of the vehicle install has a binary wheel for 64-bit ARM Linux.

The companion computers OASIS supports (Raspberry Pi 4/5 under BlueOS, NVIDIA Jetson) are aarch64. This
asks the package index, without installing or downloading any wheel (``pip install --dry-run`` with a
target platform resolves from the index's metadata), whether each requirement of ``[project]
dependencies`` plus the ``vehicle`` extra resolves to a wheel for ``manylinux_2_28_aarch64`` (glibc >=
2.28, and every older manylinux tag that implies) at each supported Python. ``--only-binary :all:``
makes a source-only release fail: building gtsam or onnxruntime on a Pi is not an option.

It needs the package index; where pip cannot reach it (an offline machine), the test skips and says so.
"""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
import tomllib
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import pytest

PROJECT_ROOT = Path(__file__).resolve().parents[1]
SUPPORTED_PYTHONS = ("3.11", "3.12", "3.13")  # README "Supported companion computers"
GLIBC_MINOR = 28  # manylinux_2_28: Debian 10+ (BlueOS, Raspberry Pi OS), Ubuntu 20.04+ (JetPack 5/6)
VEHICLE_EXTRAS = ("vehicle",)
NETWORK_ERRORS = re.compile(
    r"NewConnectionError|Failed to establish a new connection|Temporary failure in name resolution|"
    r"Name or service not known|Network is unreachable|Connection refused|ConnectTimeoutError|ReadTimeoutError|"
    r"Could not fetch URL|ProxyError|SSLError|timed out",
    re.IGNORECASE,
)


def vehicle_requirements() -> list[str]:
    """The requirement strings a vehicle install resolves: base dependencies plus the vehicle extra."""
    project = tomllib.loads((PROJECT_ROOT / "pyproject.toml").read_text(encoding="utf-8"))["project"]
    reqs = list(project["dependencies"])
    for extra in VEHICLE_EXTRAS:
        reqs += [r for r in project.get("optional-dependencies", {}).get(extra, []) if not r.startswith("oasis-slam")]
    return reqs


def aarch64_platforms(glibc_minor: int = GLIBC_MINOR) -> list[str]:
    """pip's ``--platform`` values for manylinux aarch64 up to glibc 2.<minor> (pip does not infer older tags)."""
    return [f"manylinux_2_{m}_aarch64" for m in range(glibc_minor, 16, -1)] + ["manylinux2014_aarch64"]


def resolve_wheels(
    requirements: list[str], python: str, workdir: Path, env: dict[str, str] | None = None
) -> tuple[int, str, list[str]]:
    """(pip's exit code, its output, the wheel file names it chose) for the aarch64 platform."""
    report = workdir / f"report-{python}.json"
    cmd = [
        sys.executable,
        "-m",
        "pip",
        "install",
        "--dry-run",
        "--ignore-installed",
        "--no-deps",
        "--only-binary",
        ":all:",
        "--python-version",
        python,
        "--implementation",
        "cp",
        "--target",
        str(workdir / "target"),
        "--report",
        str(report),
        "--disable-pip-version-check",
        "--no-input",
        "--timeout",
        "15",
        "--retries",
        "1",
        "--quiet",
    ]
    for platform in aarch64_platforms():
        cmd += ["--platform", platform]
    proc = subprocess.run(cmd + requirements, capture_output=True, text=True, timeout=600, check=False, env=env)
    wheels: list[str] = []
    if proc.returncode == 0 and report.is_file():
        wheels = [
            item["download_info"]["url"].rsplit("/", 1)[-1]
            for item in json.loads(report.read_text(encoding="utf-8")).get("install", [])
        ]
    return proc.returncode, proc.stdout + proc.stderr, wheels


def is_network_failure(output: str) -> bool:
    """Whether pip failed because it could not reach the index (not because a wheel is missing)."""
    return bool(NETWORK_ERRORS.search(output))


def test_network_failures_are_told_apart_from_missing_wheels():
    offline = (
        "WARNING: Retrying (Retry(total=0, ...)) after connection broken by 'NewConnectionError(...: "
        "Failed to establish a new connection: [Errno 101] Network is unreachable')': /simple/gtsam/\n"
        "ERROR: Could not find a version that satisfies the requirement gtsam>=4.2 (from versions: none)"
    )
    missing = (
        "ERROR: Could not find a version that satisfies the requirement gtsam>=4.2 (from versions: none)\n"
        "ERROR: No matching distribution found for gtsam>=4.2"
    )
    assert is_network_failure(offline) and not is_network_failure(missing)
    assert aarch64_platforms(28)[0] == "manylinux_2_28_aarch64" and "manylinux_2_17_aarch64" in aarch64_platforms(28)
    reqs = vehicle_requirements()
    assert any(r.startswith("onnxruntime") for r in reqs) and any(r.startswith("gtsam") for r in reqs)


def test_an_unreachable_index_is_recognised_as_such(tmp_path):
    """What the check sees offline: pip pointed at a closed local port, no config, no local wheels."""
    env = dict(
        os.environ, PIP_CONFIG_FILE=os.devnull, PIP_INDEX_URL="http://127.0.0.1:9/simple", PIP_FIND_LINKS=str(tmp_path)
    )
    env.pop("PIP_EXTRA_INDEX_URL", None)
    code, output, wheels = resolve_wheels(["pyserial>=3.5"], "3.11", tmp_path, env=env)
    assert code != 0 and not wheels
    assert is_network_failure(output), output


@pytest.fixture(scope="module")
def resolutions(tmp_path_factory) -> dict[str, tuple[int, str, list[str]]]:
    """pip's answer for every supported Python, asked concurrently (each waits on the network, not the CPU)."""
    reqs = vehicle_requirements()
    with ThreadPoolExecutor(len(SUPPORTED_PYTHONS)) as pool:
        futures = {
            py: pool.submit(resolve_wheels, reqs, py, tmp_path_factory.mktemp(f"py{py}")) for py in SUPPORTED_PYTHONS
        }
        return {py: f.result() for py, f in futures.items()}


@pytest.mark.parametrize("python", SUPPORTED_PYTHONS)
def test_every_vehicle_dependency_has_an_aarch64_wheel(python, resolutions):
    reqs = vehicle_requirements()
    code, output, wheels = resolutions[python]
    if code != 0 and is_network_failure(output):
        pytest.skip(
            f"the package index is unreachable from here, cannot check aarch64 wheels: "
            f"{output.strip().splitlines()[-1][:200]}"
        )
    assert code == 0, (
        f"Python {python}: a vehicle dependency has no manylinux aarch64 wheel "
        f"(glibc <= 2.{GLIBC_MINOR}):\n{output[-2000:]}"
    )
    assert len(wheels) == len(reqs), f"pip chose {wheels} for {reqs}"
    for wheel in wheels:
        tags = wheel[:-4].split("-")[-3:]  # python, abi, platform
        assert wheel.endswith(".whl") and (tags[2] == "any" or "aarch64" in tags[2]), wheel
    print(f"\nPython {python}, aarch64: " + ", ".join(wheels))
