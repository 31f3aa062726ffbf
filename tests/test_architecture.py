"""The import contract of docs/architecture.md ([tool.importlinter] in pyproject.toml) holds for the tree.

Layers, top to bottom: CLI, harness, service/monitor, processing, hardware drivers, core. A lower layer never
imports a higher one (function-body imports included), so the vehicle code runs without the harness or the CLI.
"""

from __future__ import annotations

import shutil
import subprocess
import sys
import tomllib
from pathlib import Path

import importlinter  # noqa: F401  (dev extra: the check must run, not skip)
import pytest

PROJECT_ROOT = Path(__file__).resolve().parents[1]
LINT = "import sys; from importlinter.cli import lint_imports_command; sys.exit(lint_imports_command())"


def lint_imports(cwd: Path) -> subprocess.CompletedProcess[str]:
    """``lint-imports`` on the pyproject.toml in ``cwd``, importing packages from ``cwd`` only."""
    env = {"PYTHONPATH": str(cwd), "PATH": "/usr/bin:/bin", "PYTHONDONTWRITEBYTECODE": "1"}
    return subprocess.run(
        [sys.executable, "-c", LINT, "--no-cache"], cwd=cwd, env=env, capture_output=True, text=True, timeout=300
    )


def layer_modules() -> list[str]:
    """Every module named in a layer of the contract."""
    cfg = tomllib.loads((PROJECT_ROOT / "pyproject.toml").read_text())
    names: list[str] = []
    for contract in cfg["tool"]["importlinter"]["contracts"]:
        for layer in contract.get("layers", []):
            names += [m.strip() for m in layer.replace(":", "|").split("|")]
    return names


def test_the_tree_keeps_the_layers_contract() -> None:
    result = lint_imports(PROJECT_ROOT)
    assert result.returncode == 0, result.stdout + result.stderr
    assert "0 broken" in result.stdout


def test_every_package_and_module_is_in_a_layer() -> None:
    """A new top-level module or package must be placed in a layer, or the contract would not see it."""
    placed = set(layer_modules())
    for root in ("onboard", "drivers"):
        for entry in sorted((PROJECT_ROOT / root).iterdir()):
            name = entry.stem if entry.suffix == ".py" else entry.name
            if name.startswith(("_", ".")) or not (entry.suffix == ".py" or (entry / "__init__.py").is_file()):
                continue
            assert f"{root}.{name}" in placed, f"{root}.{name} is in no layer of [tool.importlinter] (pyproject.toml)"


def test_docs_architecture_names_every_layer_package() -> None:
    """docs/architecture.md describes the same layers as the contract."""
    text = (PROJECT_ROOT / "docs" / "architecture.md").read_text()
    missing = [m for m in layer_modules() if f"`{m}`" not in text]
    assert not missing, f"docs/architecture.md does not name {missing}"


def make_tree(root: Path, modules: list[str], extra: dict[str, str]) -> None:
    """Empty packages for ``modules`` under ``root``, plus module files with the given source."""
    for name in modules + ["onboard.harness.sim"]:
        d = root.joinpath(*name.split("."))
        d.mkdir(parents=True, exist_ok=True)
        for parent in [d, *d.relative_to(root).parents]:
            if parent != Path("."):
                (root / parent / "__init__.py").touch()
    for name, source in extra.items():
        root.joinpath(*name.split(".")).with_suffix(".py").write_text(source)


@pytest.mark.parametrize(
    ("importer", "source", "forbidden"),
    [
        ("onboard.nav.bad", "import onboard.harness.sim\n", "onboard.harness"),
        ("onboard.config_bad", "", None),  # control: a clean tree passes
        ("drivers.dvl.bad", "def f():\n    from onboard.cli import main  # in a function body\n", "onboard.cli"),
        ("onboard.bus.bad", "from onboard.nav import ekf\n", "onboard.nav"),
        ("onboard.nav.bad", "import onboard.mapping\n", "onboard.mapping"),  # processing siblings are independent
    ],
)
def test_the_contract_rejects_an_import_across_the_layers(
    tmp_path: Path, importer: str, source: str, forbidden: str | None
) -> None:
    """The same contract on a skeleton of the tree: an upward import breaks it, naming the importer."""
    shutil.copy(PROJECT_ROOT / "pyproject.toml", tmp_path / "pyproject.toml")
    extra = {importer: source} if source else {}
    if forbidden == "onboard.nav":
        extra["onboard.nav.ekf"] = ""
    make_tree(tmp_path, layer_modules(), extra)
    result = lint_imports(tmp_path)
    if forbidden is None:
        assert result.returncode == 0, result.stdout + result.stderr
        return
    assert result.returncode != 0, result.stdout
    assert f"{importer} -> {forbidden}" in result.stdout, result.stdout
