"""Per-object embeddings: PA (hand-worked), UMAP (optional extra), crop geometry."""

from __future__ import annotations

import numpy as np
import pytest

from onboard.perception import embeddings as emb


def test_patch_average_hand_worked():
    tokens = np.array([[3.0, 0.0], [0.0, 4.0], [1.0, 1.0]], np.float32)
    out = emb.patch_average(tokens, np.array([True, True, False]))
    # unit rows (1,0) and (0,1), mean (0.5, 0.5), renormalised
    np.testing.assert_allclose(out, [[np.sqrt(0.5), np.sqrt(0.5)]], atol=1e-6)
    assert out.dtype == np.float32 and out.shape == (1, 2)
    with pytest.raises(ValueError):
        emb.patch_average(tokens, np.zeros(3, bool))


def test_patch_average_ignores_token_scale():
    rng = np.random.default_rng(0)
    t = rng.normal(size=(10, 8)).astype(np.float32)
    scaled = t * rng.uniform(0.1, 10, (10, 1)).astype(np.float32)
    m = np.arange(10) % 2 == 0
    np.testing.assert_allclose(emb.patch_average(t, m), emb.patch_average(scaled, m), atol=1e-6)


def test_crop_box_is_enlarged_square_and_clamped():
    assert emb.crop_box((100, 100, 40, 20), (640, 480), 0.25) == (90, 80, 150, 140)
    x0, y0, x1, y1 = emb.crop_box((0, 0, 40, 40), (640, 480), 0.5)
    assert (x0, y0) == (0, 0) and x1 == 60 and y1 == 60


def test_mask_to_grid_keeps_covered_patches_or_the_best_one():
    m = np.zeros((28, 28), bool)
    m[0:14, 0:10] = True  # 10/14 of patch (0, 0)
    np.testing.assert_array_equal(emb.mask_to_grid(m, (2, 2)), [[True, False], [False, False]])
    m2 = np.zeros((28, 28), bool)
    m2[3:6, 3:6] = True  # covers 9/196 of one patch: still that patch
    np.testing.assert_array_equal(emb.mask_to_grid(m2, (2, 2)), [[True, False], [False, False]])


@pytest.mark.slow(seconds=100)  # numba compiles umap-learn and pynndescent on the first import
def test_umap_embedding_shape_and_repeatability():
    pytest.importorskip("umap", reason="umap-learn (optional extra 'umap') not installed")
    rng = np.random.default_rng(0)
    tokens = rng.normal(size=(40, 384)).astype(np.float32)
    mask = np.zeros(40, bool)
    mask[:25] = True
    a = emb.umap_embedding(tokens, mask, random_state=7)  # the first call includes numba's JIT
    b = emb.umap_embedding(tokens, mask, random_state=7)
    assert a.shape == (3, 384) and a.dtype == np.float32
    np.testing.assert_allclose(np.linalg.norm(a, axis=1), 1.0, atol=1e-5)
    np.testing.assert_allclose(a, b, atol=1e-5)  # fixed random_state: the same descriptor
    single = emb.umap_embedding(tokens, np.eye(1, 40, 3, dtype=bool).reshape(-1))  # one patch still works
    assert single.shape == (3, 384)
