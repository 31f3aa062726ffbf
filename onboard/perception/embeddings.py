"""Per-object embeddings for re-identification (cosine similarity between them).

- **PA** (patch averaging, the default): mean of the L2-normalised patch tokens inside the object's
  mask, re-normalised: 1 x D.
- **UMAP** (the paper's second descriptor): UMAP with 3 components fitted on the transposed
  (D x k) matrix of the object's k normalised patch tokens, i.e. each feature channel is a sample,
  giving a fixed D x 3 result for any k; returned as 3 x D with each row centred and L2-normalised
  (UMAP coordinates have an arbitrary offset). Needs the optional ``umap-learn`` extra; the fit has a
  fixed ``random_state`` (deterministic, single-threaded) and numba compiles it on the first call
  (tens of seconds): call :func:`warm_up_umap` at start-up.
- **crop**: the object's bounding box (with a margin) re-encoded on its own at ``size x size`` and
  the tokens inside its mask averaged as in PA. Object-centric: the object fills the network input
  instead of a few patches of the whole frame (better re-identification of small objects, one extra
  forward pass per object).
"""

from __future__ import annotations

import inspect
from typing import Any

import cv2
import numpy as np

from onboard.perception.maskcut import l2_normalise


def patch_average(tokens: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """PA embedding [1, D] of the tokens [n, D] selected by ``mask`` (bool, n or grid-shaped)."""
    sel = np.asarray(mask, dtype=bool).reshape(-1)
    if sel.size != tokens.shape[0]:
        raise ValueError(f"mask has {sel.size} entries for {tokens.shape[0]} tokens")
    if not sel.any():
        raise ValueError("empty mask")
    mean = l2_normalise(tokens[sel].astype(np.float64)).mean(axis=0)
    return l2_normalise(mean)[None].astype(np.float32)


def umap_available() -> bool:
    try:
        import umap  # noqa: F401
    except ImportError:
        return False
    return True


def umap_embedding(
    tokens: np.ndarray, mask: np.ndarray, *, random_state: int = 42, n_neighbors: int = 15
) -> np.ndarray:
    """UMAP embedding [3, D] of the masked tokens (see the module docstring)."""
    import umap

    sel = np.asarray(mask, dtype=bool).reshape(-1)
    x = l2_normalise(tokens[sel].astype(np.float32))  # [k, D]
    if x.shape[0] < 2:  # one patch: give UMAP two identical columns rather than a 1-D input
        x = np.repeat(x, 2, axis=0)
    samples = np.ascontiguousarray(x.T)  # [D, k]: each channel is a sample
    kwargs = {}
    if "compatibility_layout" in inspect.signature(umap.UMAP).parameters:
        kwargs["compatibility_layout"] = True  # umap-learn 0.6: keep the 0.5 layout (the paper's era)
    reducer = umap.UMAP(
        n_components=3,
        n_neighbors=min(n_neighbors, samples.shape[0] - 1),
        random_state=random_state,
        min_dist=0.1,
        metric="euclidean",
        init="spectral",
        n_jobs=1,
        **kwargs,
    )
    coords = reducer.fit_transform(samples).T  # [3, D]
    coords = coords - coords.mean(axis=1, keepdims=True)
    return l2_normalise(coords).astype(np.float32)


def warm_up_umap(dim: int = 384, random_state: int = 42) -> None:
    """Trigger numba's compilation once (the first UMAP fit takes tens of seconds)."""
    rng = np.random.default_rng(0)
    umap_embedding(rng.normal(size=(16, dim)).astype(np.float32), np.ones(16, bool), random_state=random_state)


def crop_box(bbox: tuple[int, int, int, int], image_size: tuple[int, int], margin: float) -> tuple[int, int, int, int]:
    """The square-ish crop around ``bbox`` (x, y, w, h), enlarged by ``margin`` of its size on each
    side and clamped to the image: (x0, y0, x1, y1), exclusive ends."""
    x, y, w, h = bbox
    iw, ih = image_size
    side = max(w, h) * (1.0 + 2.0 * margin)
    cx, cy = x + w / 2.0, y + h / 2.0
    x0, x1 = int(max(0, np.floor(cx - side / 2))), int(min(iw, np.ceil(cx + side / 2)))
    y0, y1 = int(max(0, np.floor(cy - side / 2))), int(min(ih, np.ceil(cy + side / 2)))
    return x0, y0, max(x1, x0 + 1), max(y1, y0 + 1)


def mask_to_grid(mask: np.ndarray, grid: tuple[int, int], min_cover: float = 0.5) -> np.ndarray:
    """Downsample a pixel mask to a patch grid: patches covered at least ``min_cover``; if none, the
    most covered patch(es)."""
    rows, cols = grid
    cover = cv2.resize(mask.astype(np.float32), (cols, rows), interpolation=cv2.INTER_AREA)
    out = cover >= min_cover
    if not out.any() and cover.max() > 0:
        out = cover >= cover.max() - 1e-6
    return out


def crop_embedding(
    backbone: Any,
    image_bgr: np.ndarray,
    mask: np.ndarray,
    bbox: tuple[int, int, int, int],
    *,
    size: int = 224,
    margin: float = 0.15,
) -> np.ndarray:
    """Object-centric PA [1, D]: re-encode the object's crop alone and average its masked tokens."""
    h, w = image_bgr.shape[:2]
    x0, y0, x1, y1 = crop_box(bbox, (w, h), margin)
    crop = image_bgr[y0:y1, x0:x1]
    feats = backbone.encode(crop, (size, size))
    sel = mask_to_grid(mask[y0:y1, x0:x1], feats.grid)
    if not sel.any():
        sel = np.ones(feats.grid, dtype=bool)
    return patch_average(feats.tokens, sel)
