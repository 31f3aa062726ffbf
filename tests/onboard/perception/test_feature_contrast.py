"""feature_contrast: a mask on other features than its surroundings scores high, a piece of the background low."""

from __future__ import annotations

import numpy as np

from onboard.perception.discovery import feature_contrast
from onboard.perception.maskcut import l2_normalise

ROWS, COLS, PATCH_PX = 12, 16, 10.0


def _tokens(seed: int = 0) -> np.ndarray:
    """Background tokens around one direction, an object block of 3 x 3 patches around another."""
    rng = np.random.default_rng(seed)
    bg, fg = rng.normal(size=64), rng.normal(size=64)
    t = np.tile(bg, (ROWS * COLS, 1)) + 0.3 * rng.normal(size=(ROWS * COLS, 64))
    grid = t.reshape(ROWS, COLS, 64)
    grid[4:7, 6:9] = fg + 0.3 * rng.normal(size=(3, 3, 64))
    return l2_normalise(grid.reshape(ROWS * COLS, 64))


def _pixel_mask(r0: int, r1: int, c0: int, c1: int) -> np.ndarray:
    m = np.zeros((int(ROWS * PATCH_PX), int(COLS * PATCH_PX)), bool)
    m[int(r0 * PATCH_PX) : int(r1 * PATCH_PX), int(c0 * PATCH_PX) : int(c1 * PATCH_PX)] = True
    return m


def test_object_block_stands_out_and_background_piece_does_not():
    t = _tokens()
    on_object = feature_contrast(t, (ROWS, COLS), _pixel_mask(4, 7, 6, 9), PATCH_PX)
    background = feature_contrast(t, (ROWS, COLS), _pixel_mask(8, 11, 1, 4), PATCH_PX)
    assert on_object > 0.3
    assert background < 0.05
    assert feature_contrast(t, (ROWS, COLS), np.zeros_like(_pixel_mask(0, 1, 0, 1)), PATCH_PX) == 0.0
