"""Cache keys of the evaluation's stages digest the code on disk, not what a process happened to import."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from onboard.harness.eval import dataset, pipeline
from onboard.harness.sim import offline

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


def test_each_writer_of_a_cache_entry_gets_its_own_partial_file(tmp_path: Path) -> None:
    final = tmp_path / "run3-frontend-pa-0123456789ab.mcap"
    a, b = pipeline.partial_path(final), pipeline.partial_path(final)
    assert a != b  # two processes (or two calls) making the same entry never share a file
    for p in (a, b):
        assert p.parent == final.parent and p.name.startswith(final.stem + ".") and p.name.endswith(".partial.mcap")
        assert p != final


def test_an_interrupted_dive_simulation_leaves_no_partial_file(tmp_path: Path, monkeypatch) -> None:
    def interrupted(scenario, path, progress=None):
        Path(path).write_bytes(b"half a recording")
        raise KeyboardInterrupt

    monkeypatch.setattr(offline, "write_recording", interrupted)
    with pytest.raises(KeyboardInterrupt):
        dataset.load_dive("run3", tmp_path, progress=False)
    assert list(tmp_path.iterdir()) == []  # nothing half-written is left for a later run to trip over
