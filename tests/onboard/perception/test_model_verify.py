"""Model files are checked against the manifest's sha256 when they are loaded (model_setup.verify_model_file)."""

from __future__ import annotations

import hashlib
import json
import logging
import shutil
from pathlib import Path

import pytest

from onboard.perception.backbone import DinoBackbone
from onboard.perception.model_setup import MANIFEST_FILE, ModelSetupError, default_build_dir, verify_model_file


def write_manifest(directory: Path, files: dict[str, bytes]) -> None:
    models = {
        name: {"file": name, "bytes": len(data), "sha256": hashlib.sha256(data).hexdigest()}
        for name, data in files.items()
    }
    (directory / MANIFEST_FILE).write_text(json.dumps({"models": models}))


def test_a_file_that_differs_from_its_manifest_is_refused(tmp_path, caplog):
    data = b"\x08\x01" + bytes(range(200))
    (tmp_path / "m.onnx").write_bytes(data)
    write_manifest(tmp_path, {"m.onnx": data})
    verify_model_file(tmp_path / "m.onnx")
    tampered = bytearray(data)
    tampered[100] ^= 0xFF  # same size: a size check would pass
    (tmp_path / "m.onnx").write_bytes(bytes(tampered))
    with pytest.raises(ModelSetupError, match="sha256"):
        verify_model_file(tmp_path / "m.onnx")
    (tmp_path / "own.onnx").write_bytes(b"mine")
    with caplog.at_level(logging.WARNING, logger="oasis.perception.models"):
        verify_model_file(tmp_path / "own.onnx")  # not in the manifest: loaded, with a warning
    assert "unverified" in caplog.text


def test_the_backbone_refuses_a_tampered_model_before_loading_it(tmp_path):
    build = default_build_dir()
    src = build / "dino_vits14_tokens_int8.onnx"
    if not (build / MANIFEST_FILE).is_file() or not src.is_file():
        pytest.skip("derived models not built (oasis models setup)")
    shutil.copy(build / MANIFEST_FILE, tmp_path / MANIFEST_FILE)
    data = bytearray(src.read_bytes())
    data[len(data) // 2] ^= 0x01
    (tmp_path / src.name).write_bytes(bytes(data))
    with pytest.raises(ModelSetupError, match="refusing to load"):
        DinoBackbone(tmp_path / src.name)
