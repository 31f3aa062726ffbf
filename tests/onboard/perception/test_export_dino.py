"""models/export_dino.py: a DINO ViT checkpoint -> OASIS ONNX interface (needs the optional torch)."""

from __future__ import annotations

import importlib.util

import numpy as np
import pytest

torch = pytest.importorskip("torch", reason="torch (optional extra 'export') not installed")


def _exporter(project_root):
    spec = importlib.util.spec_from_file_location("export_dino", project_root / "models" / "export_dino.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _tiny_checkpoint(path, dim=48, depth=2, patch=8, grid0=28):
    g = torch.Generator().manual_seed(0)
    sd = {
        "cls_token": torch.randn(1, 1, dim, generator=g) * 0.02,
        "pos_embed": torch.randn(1, grid0 * grid0 + 1, dim, generator=g) * 0.02,
        "patch_embed.proj.weight": torch.randn(dim, 3, patch, patch, generator=g) * 0.02,
        "patch_embed.proj.bias": torch.zeros(dim),
        "norm.weight": torch.ones(dim),
        "norm.bias": torch.zeros(dim),
    }
    for i in range(depth):
        p = f"blocks.{i}."
        for n in ("norm1", "norm2"):
            sd[p + n + ".weight"], sd[p + n + ".bias"] = torch.ones(dim), torch.zeros(dim)
        for n, shape in (
            ("attn.qkv", (3 * dim, dim)),
            ("attn.proj", (dim, dim)),
            ("mlp.fc1", (4 * dim, dim)),
            ("mlp.fc2", (dim, 4 * dim)),
        ):
            sd[p + n + ".weight"] = torch.randn(*shape, generator=g) * 0.05
            sd[p + n + ".bias"] = torch.zeros(shape[0])
    # a training checkpoint layout: teacher weights with prefixes, plus a projection head to drop
    torch.save(
        {"teacher": {"backbone." + k: v for k, v in sd.items()} | {"head.last_layer.weight": torch.zeros(2, 2)}}, path
    )


def test_export_matches_torch_and_fits_the_backbone(tmp_path, project_root):
    from onboard.perception.backbone import DinoBackbone

    ckpt = tmp_path / "tiny.pth"
    _tiny_checkpoint(ckpt)
    out = tmp_path / "tiny_tokens_fp32.onnx"
    report = _exporter(project_root).export(ckpt, out, heads=6, int8=True, check_sizes=((224, 224), (200, 136)))
    assert report["architecture"] == {"dim": 48, "patch": 8, "depth": 2, "heads": 6, "pos_grid": 28}
    assert all(c["shapes_ok"] and c["max_abs_diff"] < 1e-3 for c in report["torch_vs_onnxruntime"])
    assert report["agreement_int8_vs_fp32"]["tokens"]["cosine_mean"] > 0.99
    bb = DinoBackbone(tmp_path / "tiny_tokens_int8.onnx", input_size=(160, 120))
    feats = bb.encode(np.zeros((480, 640, 3), np.uint8))
    assert bb.patch == 8 and feats.grid == (15, 20)
    assert feats.tokens.shape == (300, 48) and feats.keys.shape == (300, 48) and feats.saliency.shape == (15, 20)
    assert 0.0 <= feats.saliency.min() and feats.saliency.max() <= 1.0 + 1e-6
