"""Fixtures of the perception tests: the real DINO models (set up once, cached in models/build)."""

from __future__ import annotations

from pathlib import Path

import pytest


@pytest.fixture(scope="session")
def model_dir() -> Path:
    """models/build with the derived models; runs the real set-up (download + derivation) if needed."""
    from onboard.perception import model_setup

    try:
        model_setup.setup_models(say=print)
    except model_setup.ModelSetupError as exc:
        pytest.fail(f"model set-up failed (the perception tests need the real model): {exc}")
    return model_setup.default_build_dir()


@pytest.fixture(scope="session")
def model_file(model_dir):
    """Path of a manifest variant by name (tokens_int8, saliency_fp32, ...)."""
    from onboard.perception import model_setup

    manifest = model_setup.read_manifest(model_dir)

    def get(name: str) -> Path:
        return model_dir / manifest["models"][name]["file"]

    return get


@pytest.fixture(scope="session")
def default_discoverer(model_dir):
    """ObjectDiscoverer with the default configuration (int8 model at the default input size)."""
    from onboard.config import OasisConfig
    from onboard.perception.discovery import ObjectDiscoverer

    return ObjectDiscoverer(OasisConfig())


@pytest.fixture(scope="session")
def synthetic_views():
    """5 scenes x 3 views of 3 objects each (15 object identities, 5 classes), 640x480."""
    from onboard.harness.synthetic import perception as synthetic

    frames = []
    for k in range(5):
        frames += synthetic.scene_views((3 * k, 3 * k + 1, 3 * k + 2), 3, seed=k)
    return frames
