"""Shared pytest fixtures."""

from __future__ import annotations

from pathlib import Path

import pytest

PROJECT_ROOT = Path(__file__).resolve().parents[1]
SHARED_DATA = PROJECT_ROOT.parent / "shared" / "data"


def pytest_collection_modifyitems(config, items) -> None:
    """With worker processes (pytest-xdist, as ./run.sh test runs it), the files that hold a ``slow`` test go
    first, the costliest (``slow(seconds=...)``) first, so the long ones start early and the short ones fill in
    beside them instead of trailing at the end on one worker. The order within a file is kept; a run in one
    process keeps the collection order."""
    if not getattr(config.option, "numprocesses", None):
        return
    cost: dict[object, float] = {}  # file -> its slowest test's rough cost (s): slow(seconds=...), 10 if not given
    for item in items:
        marker = item.get_closest_marker("slow")
        if marker is not None:
            cost[item.path] = max(cost.get(item.path, 0.0), float(marker.kwargs.get("seconds", 10)))
    items.sort(key=lambda item: -cost.get(item.path, 0.0))  # stable: files and their tests keep their order


@pytest.fixture(scope="session", autouse=True)
def _private_state_dir(tmp_path_factory):
    """Dive identity and checkpoints (onboard/state.py) go to a per-session directory, never ~/.local/state;
    the terminal size comes from the terminal, not from the environment."""
    import os

    saved = {k: os.environ.get(k) for k in ("XDG_STATE_HOME", "OASIS_DIVE_ID", "OASIS_NEW_DIVE", "COLUMNS", "LINES")}
    os.environ["XDG_STATE_HOME"] = str(tmp_path_factory.mktemp("xdg-state"))
    os.environ.pop("OASIS_DIVE_ID", None)
    os.environ.pop("OASIS_NEW_DIVE", None)
    # pytest-xdist's workers set COLUMNS=80 / LINES=24; a program started on a test's pseudo-terminal must read
    # the terminal's own size, as it does outside the tests
    os.environ.pop("COLUMNS", None)
    os.environ.pop("LINES", None)
    yield
    for k, v in saved.items():
        if v is None:
            os.environ.pop(k, None)
        else:
            os.environ[k] = v


@pytest.fixture(scope="session")
def project_root() -> Path:
    return PROJECT_ROOT


@pytest.fixture(scope="session")
def shared_data() -> Path:
    """The real captures in ../shared/data; tests that need them skip clearly when absent."""
    if not SHARED_DATA.is_dir():
        pytest.skip(f"real recordings not found at {SHARED_DATA} (expected ../shared/data beside the project)")
    return SHARED_DATA


@pytest.fixture
def zenoh_pair():
    """Two real Zenoh sessions on 127.0.0.1 (A listens, B connects), multicast off, closed afterwards."""
    from onboard.bus import Bus
    from onboard.bus.session import loopback
    from onboard.config import OasisConfig

    cfg = OasisConfig()
    a_cfg = loopback()
    port = int(a_cfg.listen[0].rsplit(":", 1)[1])
    a = Bus.open(cfg, zenoh_cfg=a_cfg)
    b = Bus.open(cfg, zenoh_cfg=loopback(connect_ports=[port]))
    try:
        yield a, b
    finally:
        b.close()
        a.close()
