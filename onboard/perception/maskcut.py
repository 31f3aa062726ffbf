"""MaskCut object discovery on a patch grid (re-implemented from the published algorithm).

Wang et al., "Cut and Learn for Unsupervised Object Detection and Instance Segmentation"
(CVPR 2023), as described in ../shared/reference/algorithms.md section 1. No CutLER code is used
(it is CC-BY-NC-SA). One cut:

1. L2-normalise the patch features F (rows = patches); affinity S = F F^T (cosine).
2. Binary graph: A_ij = 1 where S_ij > tau, else eps (so the graph stays connected).
3. Normalized Cut: the second-largest eigenvector u of D^-1/2 A D^-1/2 (D = diag of row sums), which
   is the second-smallest of the normalised Laplacian; the generalised Fiedler vector is
   y = D^-1/2 u. Dense ``eigh`` for small graphs, ARPACK ``eigsh`` otherwise (same vector).
4. Bipartition y > mean(y). Foreground side: the one holding argmax |y|, unless >= 3 of the grid's
   four corners fall in it (objects rarely cover the corners), which reverses the choice.
   Optionally a saliency prior picks the side whose seed component is clearly more salient.
5. Keep the 4-connected component of the partition that contains the seed (argmax of the oriented y).

Iteration: the found component is removed from the graph (its patches are no longer nodes; the
original zeroes their features, which disconnects them the same way) and the cut repeats, until
``max_objects`` components were accepted by the caller or ``max_cuts`` cuts were made. Components the
caller rejects (background, border, tiny) are removed too, so the next cut looks at the rest. Works
on any grid shape (the original assumes a square grid).

Rare-patch proposals (OASIS's addition, ``rare_neighbours`` > 0; not in MaskCut): after the cuts,
connected groups of patches that have few look-alikes in the frame (:func:`patch_rarity`, a
density-based background model: the water column, floor and surface are hundreds of alike patches)
are offered to the caller too, until ``max_objects``. On real pool frames a prop is often one to a
few patches, and a cut of the whole graph splits it off only together with a region of water
around it (the ``merged`` / ``too_large`` causes of ``oasis bench perception --diagnose``).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from scipy import linalg, ndimage
from scipy.sparse.linalg import ArpackNoConvergence, eigsh

DENSE_LIMIT = 300  # graphs up to this many nodes use dense eigh (faster than ARPACK there)


@dataclass(frozen=True)
class MaskCutParams:
    tau: float = 0.4  # affinity threshold on cosine similarity (DINOv2 tokens; MaskCut used 0.15 on DINO keys)
    eps: float = 1e-5  # weight of the edges below tau
    max_objects: int = 3  # accepted components to find
    max_cuts: int = 6  # cuts at most (accepted or not)
    min_nodes: int = 8  # stop when fewer patches remain in the graph
    corner_limit: int = 3  # this many corners in the chosen side reverses it
    saliency_margin: float = 0.1  # mean-saliency advantage the other side needs to override the rule
    tau_quantile: float = 0.0  # > 0: per frame, tau = max(tau, this quantile of the frame's pairwise cosines)
    rare_neighbours: int = 0  # > 0: rare-patch proposals before the cuts (see rare_patch_proposals)
    rare_z: float = 3.0  # a patch is rare this many robust sigmas above the frame's median rarity
    max_proposals: int = 6  # rare-patch proposals offered to the caller at most
    rare_fallback: bool = False  # rare-patch proposals only in a frame where no cut was accepted


@dataclass(frozen=True)
class PatchCut:
    """One component found by a cut, on the patch grid (rows, cols)."""

    mask: np.ndarray  # bool [rows, cols]
    fiedler: np.ndarray  # float [rows, cols], oriented so the chosen side is positive; 0 off-graph
    seed: tuple[int, int]  # (row, col)
    eigenvalue: float  # second-largest eigenvalue of D^-1/2 A D^-1/2 (1 = perfectly separated)
    cut: int  # index of the cut that found it (0-based)
    saliency: float  # mean saliency inside the mask, NaN without a saliency map
    reversed: bool  # the side opposite to argmax |y| was taken
    source: str = "ncut"  # "ncut" (a Normalized Cut) or "rare" (a rare-patch proposal: no eigenvalue test)


def l2_normalise(x: np.ndarray, axis: int = -1) -> np.ndarray:
    n = np.linalg.norm(x, axis=axis, keepdims=True)
    return x / np.maximum(n, 1e-12)


def binary_affinity(similarity: np.ndarray, tau: float, eps: float) -> np.ndarray:
    """A_ij = 1 if S_ij > tau else eps (float32), from a cosine similarity matrix S."""
    return np.where(similarity > tau, np.float32(1.0), np.float32(eps))


def fiedler_vector(affinity: np.ndarray) -> tuple[np.ndarray, float]:
    """The generalised Fiedler vector y of (D - A) y = lambda D y, and the second-largest eigenvalue
    of D^-1/2 A D^-1/2 (= 1 - lambda). Single precision (|corr| to float64 > 0.99999, 3x faster)."""
    n = affinity.shape[0]
    d = affinity.sum(axis=1, dtype=np.float64)
    inv_sqrt = (1.0 / np.sqrt(d)).astype(np.float32)
    m = affinity * inv_sqrt[:, None]
    m *= inv_sqrt[None, :]
    if n <= DENSE_LIMIT:
        vals, vecs = linalg.eigh(m, subset_by_index=[n - 2, n - 1])
    else:
        # deterministic start near the top eigenvector D^1/2 1 (ARPACK's default start is random)
        v0 = (np.sqrt(d) * (1.0 + 1e-2 * np.cos(np.arange(n)))).astype(np.float32)
        try:
            vals, vecs = eigsh(m, k=2, which="LA", v0=v0, tol=1e-6, maxiter=100)  # bounded; dense fallback
        except ArpackNoConvergence:
            vals, vecs = linalg.eigh(m, subset_by_index=[n - 2, n - 1])
    order = np.argsort(vals)
    u = vecs[:, order[0]].astype(np.float64)
    return inv_sqrt.astype(np.float64) * u, float(vals[order[0]])


def _cell(flat_index: int | np.integer, shape: tuple[int, ...]) -> tuple[int, int]:
    """(row, col) of a flat index into a 2-D grid of ``shape``."""
    r, c = np.unravel_index(flat_index, shape)
    return int(r), int(c)


def _component(mask: np.ndarray, seed: tuple[int, int]) -> np.ndarray:
    labels, _ = ndimage.label(mask)  # 4-connectivity
    lab = labels[seed]
    return labels == lab if lab else np.zeros_like(mask)


def _mean_or_nan(values: np.ndarray | None, mask: np.ndarray) -> float:
    if values is None or not mask.any():
        return float("nan")
    return float(values[mask].mean())


def cut_once(
    similarity: np.ndarray,
    grid: tuple[int, int],
    active: np.ndarray,
    params: MaskCutParams,
    saliency: np.ndarray | None = None,
    cut: int = 0,
) -> PatchCut | None:
    """One Normalized Cut over the active patches. ``similarity`` [rows*cols, rows*cols] cosine
    similarity of the patch features, ``active`` bool [rows, cols]. None when too few patches remain."""
    rows, cols = grid
    idx = np.flatnonzero(active.reshape(-1))
    if idx.size < max(params.min_nodes, 3):
        return None
    sub = similarity if idx.size == rows * cols else similarity[np.ix_(idx, idx)]
    y_act, lam = fiedler_vector(binary_affinity(sub, params.tau, params.eps))
    y: np.ndarray = np.zeros(rows * cols)
    y[idx] = y_act
    y = y.reshape(rows, cols)
    fg = np.zeros((rows, cols), dtype=bool)
    fg.reshape(-1)[idx] = y_act > y_act.mean()
    bg = active & ~fg
    seed_flat = idx[np.argmax(np.abs(y_act))]
    seed = (int(seed_flat // cols), int(seed_flat % cols))
    corners = [(0, 0), (0, cols - 1), (rows - 1, 0), (rows - 1, cols - 1)]
    in_fg = sum(bool(fg[c]) for c in corners)
    reverse = in_fg >= params.corner_limit or not fg[seed]
    if reverse:
        fg, bg, y = bg, fg, -y
    y_masked = np.where(active, y, -np.inf)
    seed = _cell(np.argmax(y_masked), y.shape)
    comp = _component(fg, seed)
    if saliency is not None and bg.any():
        # The other side's best component; take it when it is clearly more salient.
        y_other = np.where(bg, -y, -np.inf)
        seed_o = _cell(np.argmax(y_other), y.shape)
        comp_o = _component(bg, seed_o)
        if comp_o.any() and _mean_or_nan(saliency, comp_o) > _mean_or_nan(saliency, comp) + params.saliency_margin:
            comp, seed, y, reverse = comp_o, seed_o, -y, not reverse
    y = np.where(active, y, 0.0)
    return PatchCut(
        mask=comp,
        fiedler=y,
        seed=seed,
        eigenvalue=lam,
        cut=cut,
        saliency=_mean_or_nan(saliency, comp),
        reversed=bool(reverse),
    )


def patch_rarity(similarity: np.ndarray, neighbours: int) -> np.ndarray:
    """Per patch, 1 - cosine to its ``neighbours``-th most similar other patch of the frame [n].

    The frame's background (water column, floor, surface) is most of its patches, so a background
    patch has many look-alikes and a low rarity; a patch of an object a few patches large has at
    most that many, so past them its neighbours are background and its rarity is high. A
    density-based background model: no colour or class assumption."""
    n = similarity.shape[0]
    k = int(np.clip(neighbours, 1, n - 1))
    kth = np.partition(similarity, n - 1 - k, axis=1)[:, n - 1 - k]  # the largest, n-1, is the patch itself
    return (1.0 - kth).astype(np.float64)


def rare_patch_proposals(
    similarity: np.ndarray,
    grid: tuple[int, int],
    params: MaskCutParams,
    saliency: np.ndarray | None = None,
) -> list[PatchCut]:
    """Connected groups of rare patches (:func:`patch_rarity` more than ``rare_z`` robust sigmas,
    1.4826 MAD, above the frame's median), rarest first, at most ``max_proposals``. Each is a
    :class:`PatchCut` with ``source = "rare"`` and, as eigenvalue, its mean robust z-score over
    ``2 * rare_z`` clipped to [0, 1] (1 = far out of the background)."""
    rows, cols = grid
    rarity = patch_rarity(similarity, params.rare_neighbours).reshape(rows, cols)
    med = float(np.median(rarity))
    sigma = 1.4826 * float(np.median(np.abs(rarity - med))) + 1e-6
    z = (rarity - med) / sigma
    labels, n = ndimage.label(z > params.rare_z, structure=np.ones((3, 3), bool))
    if n == 0:
        return []
    idx = np.arange(1, n + 1)
    strength = ndimage.mean(z, labels, idx)
    out = []
    for rank, k in enumerate(idx[np.argsort(-np.asarray(strength))][: params.max_proposals]):
        comp = labels == k
        seed = _cell(np.argmax(np.where(comp, z, -np.inf)), comp.shape)
        out.append(
            PatchCut(
                mask=comp,
                fiedler=np.where(comp, z, 0.0),
                seed=seed,
                eigenvalue=float(np.clip(strength[k - 1] / (2.0 * params.rare_z), 0.0, 1.0)),
                cut=rank,
                saliency=_mean_or_nan(saliency, comp),
                reversed=False,
                source="rare",
            )
        )
    return out


def maskcut(
    features: np.ndarray,
    grid: tuple[int, int],
    params: MaskCutParams = MaskCutParams(),
    saliency: np.ndarray | None = None,
    accept: Callable[[PatchCut], bool] | None = None,
    active: np.ndarray | None = None,
) -> list[PatchCut]:
    """Iterated MaskCut: the accepted components, in the order found.

    features: [rows*cols, D] patch features (any scale; normalised here), row-major over ``grid``.
    saliency: optional [rows, cols] foreground prior in [0, 1].
    accept: the caller's filter (area, border, duplicates); every component found is removed from
    the graph whether accepted or not. Default: accept all.
    active: optional bool [rows, cols] of patches to consider (default all).
    """
    rows, cols = grid
    feats = l2_normalise(np.asarray(features, dtype=np.float32).reshape(rows * cols, -1))
    similarity = feats @ feats.T  # once per frame; each cut takes the active sub-matrix
    if params.tau_quantile > 0:
        # adaptive threshold: a frame whose patches are all alike (open water, a tiled floor) would
        # otherwise be a nearly complete graph; the quantile keeps the same share of strong edges
        sample = similarity[::7, ::5].reshape(-1)
        tau = max(params.tau, float(np.quantile(sample, params.tau_quantile)))
        params = dataclasses.replace(params, tau=tau)
    act = np.ones((rows, cols), dtype=bool) if active is None else active.copy()
    found: list[PatchCut] = []
    for cut in range(params.max_cuts):
        if len(found) >= params.max_objects:
            break
        pc = cut_once(similarity, grid, act, params, saliency, cut)
        if pc is None or not pc.mask.any():
            break
        act &= ~pc.mask
        if accept is None or accept(pc):
            found.append(pc)
    if params.rare_neighbours > 0 and not (params.rare_fallback and found):
        # then small objects: a few patches unlike the frame's background, which a cut of the whole
        # graph splits off only with a region around them (the cuts' rejected regions do not hide them)
        taken = np.logical_or.reduce([pc.mask for pc in found]) if found else np.zeros((rows, cols), bool)
        if active is not None:
            taken |= ~active
        for pc in rare_patch_proposals(similarity, grid, params, saliency):
            if len(found) >= params.max_objects:
                break
            if (pc.mask & taken).any():
                continue
            taken |= pc.mask
            if accept is None or accept(pc):
                found.append(pc)
    return found
