"""Lint, format and type checks run in CI: ruff (lint and format) on the whole tree and mypy on the core and processing layers, as configured
in pyproject.toml ([tool.ruff], [tool.mypy]). A finding fails the test with the tool's own report."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

PROJECT_ROOT = Path(__file__).resolve().parents[1]
BIN = Path(sys.executable).parent


def run_tool(*argv: str, timeout_s: float) -> subprocess.CompletedProcess[str]:
    env = {**os.environ, "PYTHONDONTWRITEBYTECODE": "1"}
    return subprocess.run(list(argv), cwd=PROJECT_ROOT, env=env, capture_output=True, text=True, timeout=timeout_s)


def tool(name: str) -> str:
    path = BIN / name
    if not path.is_file():
        pytest.fail(f"{name} is not installed in {BIN}: it is in the dev extra (pip install -e '.[dev]')")
    return str(path)


def test_ruff_finds_nothing() -> None:
    result = run_tool(tool("ruff"), "check", "--no-cache", ".", timeout_s=120)
    assert result.returncode == 0, result.stdout + result.stderr


def test_the_tree_is_formatted_as_ruff_format_writes_it() -> None:
    # a failure lists the files: `ruff format .` rewrites them (behaviour unchanged; ruff checks the AST)
    result = run_tool(tool("ruff"), "format", "--check", "--no-cache", ".", timeout_s=120)
    assert result.returncode == 0, result.stdout + result.stderr


def test_mypy_finds_nothing_in_core_and_processing() -> None:
    # the packages, the cache (.mypy_cache, gitignored) and the options come from [tool.mypy]
    result = run_tool(tool("mypy"), timeout_s=600)
    assert result.returncode == 0, result.stdout + result.stderr
