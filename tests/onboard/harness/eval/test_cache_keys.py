"""Cache keys of the evaluation's stages digest the code on disk, not what a process happened to import."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

from onboard.harness.eval import pipeline

PROJECT_ROOT = Path(__file__).resolve().parents[4]


def _digest_in_fresh_process(preimport: str) -> str:
    code = (
        f"{preimport}\nfrom onboard.harness.eval import pipeline\n"
        "print(pipeline.module_digest(pipeline.FRONTEND_MODULES))"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], cwd=PROJECT_ROOT, capture_output=True, text=True, timeout=300, check=True
    )
    return out.stdout.strip().splitlines()[-1]


def test_a_package_prefix_covers_every_source_file_below_it_imported_or_not() -> None:
    names = [name for name, _ in pipeline.module_sources(["onboard.nav"])]
    on_disk = sorted(p.stem for p in (PROJECT_ROOT / "onboard" / "nav").glob("*.py") if p.stem != "__init__")
    assert sorted(n.rpartition(".")[2] for n in names if n != "onboard.nav") == on_disk
    assert "onboard.nav" in names  # the package's __init__


def test_exclusions_leave_out_a_module_and_change_the_digest() -> None:
    names = [n for n, _ in pipeline.module_sources(["onboard.mapping"], exclude=["onboard.mapping.correction"])]
    assert "onboard.mapping.correction" not in names and "onboard.mapping.mapper" in names
    assert pipeline.module_digest(
        ["onboard.mapping"], exclude=["onboard.mapping.correction"]
    ) != pipeline.module_digest(["onboard.mapping"])


def test_the_front_end_digest_is_the_same_whatever_was_imported_first() -> None:
    bare = _digest_in_fresh_process("")
    loaded = _digest_in_fresh_process("import onboard.perception.discovery, onboard.nav.fusion, onboard.bus.ros2")
    assert bare == loaded == pipeline.module_digest(pipeline.FRONTEND_MODULES)
