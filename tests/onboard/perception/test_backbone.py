"""The onnxruntime backbone wrapper: preprocessing, patch grid, outputs of both model variants."""

from __future__ import annotations

import numpy as np
import pytest

from onboard.config import OasisConfig
from onboard.perception.backbone import DinoBackbone, snap_to_patch


def test_snap_to_patch():
    assert snap_to_patch(448, 14) == 448
    assert snap_to_patch(450, 14) == 448
    assert snap_to_patch(5, 14) == 14


@pytest.fixture(scope="module")
def backbone(model_file):
    return DinoBackbone(model_file("saliency_int8"), input_size=(448, 336), threads=2)


def test_preprocess_is_rgb_0_255_nchw_at_the_input_size(backbone):
    img = np.zeros((480, 640, 3), np.uint8)
    img[..., 0] = 10  # B
    img[..., 2] = 200  # R
    x = backbone.preprocess(img)
    assert x.shape == (1, 3, 336, 448) and x.dtype == np.float32
    assert x[0, 0].mean() == pytest.approx(200) and x[0, 2].mean() == pytest.approx(10)  # channel 0 = red
    gray = backbone.preprocess(np.full((100, 120), 7, np.uint8), (56, 42))
    assert gray.shape == (1, 3, 42, 56) and np.all(gray == 7)


def test_encode_gives_the_patch_grid_and_all_outputs(backbone):
    rng = np.random.default_rng(0)
    img = rng.integers(0, 255, (450, 800, 3), dtype=np.uint8)  # 16:9 frame into the 4:3 input
    f = backbone.encode(img)
    assert backbone.patch == 14 and backbone.dim == 384 and backbone.has_saliency
    assert f.grid == (24, 32) and f.input_size == (448, 336) and f.image_size == (800, 450)
    assert f.tokens.shape == (768, 384) and f.keys.shape == (768, 384) and f.cls.shape == (384,)
    assert f.norms.shape == (768,) and np.all(f.norms > 0)
    assert f.saliency.shape == (24, 32) and 0 <= f.saliency.min() <= f.saliency.max() <= 1
    g = backbone.encode(img, (224, 168))
    assert g.grid == (12, 16) and g.tokens.shape == (192, 384)


def test_from_config_and_missing_model(model_dir, tmp_path):
    bb = DinoBackbone.from_config(OasisConfig().perception)
    assert bb.path.name == "dino_vits14_tokens_int8.onnx" and not bb.has_saliency
    assert bb.input_size == (448, 336)
    with pytest.raises(FileNotFoundError, match="oasis models setup"):
        DinoBackbone(tmp_path / "missing.onnx")


def test_select_providers_keeps_the_order_and_always_ends_on_cpu():
    from onboard.perception.backbone import select_providers

    avail = ["CUDAExecutionProvider", "CPUExecutionProvider"]
    assert select_providers(["tensorrt", "cuda"], avail) == (
        ["CUDAExecutionProvider", "CPUExecutionProvider"],
        [
            "execution provider tensorrt (TensorrtExecutionProvider) is not in this onnxruntime build "
            "(available: CUDAExecutionProvider, CPUExecutionProvider): skipped"
        ],
    )
    assert select_providers(["cpu", "cuda"], avail)[0] == ["CPUExecutionProvider"]  # nothing after cpu is used
    assert select_providers(["CUDAExecutionProvider", "cuda"], avail) == (avail, [])
    with pytest.raises(ValueError, match="unknown execution provider 'gpu'"):
        select_providers(["gpu"], avail)


def test_an_unavailable_provider_falls_back_to_cpu_with_a_counted_notice(model_file, caplog):
    import onnxruntime as ort

    if "CUDAExecutionProvider" in ort.get_available_providers():
        pytest.skip("this onnxruntime build has CUDA: the fallback cannot be shown")
    with caplog.at_level("WARNING", logger="oasis.perception.backbone"):
        bb = DinoBackbone(model_file("tokens_int8"), input_size=(112, 84), threads=1, providers=["cuda", "cpu"])
    assert bb.provider == "CPUExecutionProvider"
    assert len(bb.provider_notices) == 1 and "CUDAExecutionProvider" in bb.provider_notices[0]
    assert sum("CUDAExecutionProvider" in r.getMessage() for r in caplog.records) == 1
    assert bb.encode(np.zeros((84, 112, 3), np.uint8)).tokens.shape == (48, 384)  # and it runs


def test_fixed_size_sessions_give_the_dynamic_sessions_tokens(model_file, monkeypatch):
    """Each input size runs on a session with that size fixed (its position-embedding interpolation
    folded into constants); past MAX_FIXED_SESSIONS sizes one dynamic session serves the rest."""
    from onboard.perception import backbone as bmod

    monkeypatch.setattr(bmod, "MAX_FIXED_SESSIONS", 2)
    bb = DinoBackbone(model_file("tokens_int8"), input_size=(112, 84), threads=1)
    img = np.random.default_rng(3).integers(0, 255, (120, 160, 3), dtype=np.uint8)
    fixed = bb.encode(img)
    other = bb.encode(img, (56, 42))
    third = bb.encode(img, (84, 56))  # beyond the limit: the dynamic session
    assert set(bb._sessions) == {(112, 84), (56, 42), None}
    dims = {k: s.get_inputs()[0].shape[2:] for k, s in bb._sessions.items()}
    assert dims[(112, 84)] == [84, 112] and dims[(56, 42)] == [42, 56] and all(isinstance(d, str) for d in dims[None])
    assert other.grid == (3, 4) and third.grid == (4, 6) and fixed.forward_cpu_s > 0
    again = bb.encode(img, (112, 84))
    np.testing.assert_array_equal(again.tokens, fixed.tokens)
    bb._sessions.clear()  # everything on the dynamic session now: same tokens as the fixed-size one
    monkeypatch.setattr(bmod, "MAX_FIXED_SESSIONS", 0)
    dyn = bb.encode(img)
    cos = (dyn.tokens * fixed.tokens).sum(1) / np.linalg.norm(dyn.tokens, axis=1) / np.linalg.norm(fixed.tokens, axis=1)
    assert cos.min() > 0.999
