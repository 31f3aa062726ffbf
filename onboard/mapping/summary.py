"""Marginalising old keyframes of the iSAM2 graph into one linear summary factor (fixed-lag smoothing).

The mapper keeps a live window of keyframes (``mapper.smoother_window_s``); older keyframe poses are
eliminated from the graph, and what their factors said about the variables that stay (the oldest
live pose and every landmark they observed, plus the previous summary's variables) becomes one
dense Gaussian factor on those variables (a ``HessianFactor`` in a ``LinearContainerFactor``,
linearised at the estimate at the time of marginalisation, i.e. first-estimate Jacobians for that
part). Landmarks are never marginalised, so a landmark seen an hour ago is still a variable with
everything the old keyframes knew about it: re-observing it corrects the live trajectory (a loop
closure); the marginalised poses themselves stay where they were when they left the window.

The summary is kept as plain arrays (keys, augmented information matrix ``[G g; g^T f]`` in the
order of ``keys``, linearisation point) so a checkpoint stores it without gtsam serialisation;
:func:`summary_factor` rebuilds the factor from them. Key dimensions: ``x`` keys are Pose3 (6, gtsam
tangent order rotation then translation), ``l`` keys Point3 (3, world NED metres).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import gtsam
import numpy as np

_X, _L = ord("x"), ord("l")


def key_dim(key: int) -> int:
    """Tangent dimension of a mapper key: 6 for a keyframe pose X(k), 3 for a landmark point L(j)."""
    c = gtsam.Symbol(key).chr()
    if c == _X:
        return 6
    if c == _L:
        return 3
    raise ValueError(f"not a mapper key: {gtsam.DefaultKeyFormatter(key)}")


@dataclass
class Summary:
    """The linear marginal of the keyframes already left the window, on the variables that remain."""

    keys: list[int]
    augmented: np.ndarray  # (n+1, n+1) [G g; g^T f] in the order of keys (n = sum of key dims)
    linpoint: gtsam.Values  # the linearisation point of keys

    def factor(self) -> gtsam.LinearContainerFactor:
        return summary_factor(self.keys, self.augmented, self.linpoint)


def summary_factor(keys: list[int], augmented: np.ndarray, linpoint: gtsam.Values) -> gtsam.LinearContainerFactor:
    """A ``LinearContainerFactor`` holding the quadratic 0.5 x^T G x - x^T g + 0.5 f on ``keys`` about ``linpoint``.

    The wrapper has no many-key HessianFactor constructor, so the quadratic is written as unary terms (the diagonal
    blocks and the linear term) and pairwise terms (the off-diagonal blocks) and summed by ``HessianFactor(graph)``:
    exactly the same quadratic.
    """
    dims = [key_dim(k) for k in keys]
    off = np.concatenate([[0], np.cumsum(dims)])
    n = int(off[-1])
    if augmented.shape != (n + 1, n + 1):
        raise ValueError(f"summary matrix {augmented.shape} does not match keys of total dimension {n}")
    G, g, f = augmented[:n, :n], augmented[:n, n], float(augmented[n, n])
    parts = gtsam.GaussianFactorGraph()
    for i, ki in enumerate(keys):
        si = slice(off[i], off[i + 1])
        parts.add(gtsam.HessianFactor(ki, G[si, si], g[si].reshape(-1, 1), f if i == 0 else 0.0))
        for j in range(i + 1, len(keys)):
            sj = slice(off[j], off[j + 1])
            Gij = G[si, sj]
            if not np.any(Gij):
                continue
            zi, zj = np.zeros((dims[i], dims[i])), np.zeros((dims[j], dims[j]))
            parts.add(
                gtsam.HessianFactor(ki, keys[j], zi, Gij, np.zeros((dims[i], 1)), zj, np.zeros((dims[j], 1)), 0.0)
            )
    return gtsam.LinearContainerFactor(gtsam.HessianFactor(parts), linpoint)


def augmented_in_order(factor: Any, keys: list[int]) -> np.ndarray:
    """The augmented information ``[G g; g^T f]`` of a Gaussian factor, its blocks permuted into the order of ``keys``."""
    hf = gtsam.HessianFactor(factor)
    own = [int(k) for k in hf.keys()]
    aug = np.asarray(hf.augmentedInformation(), dtype=float)
    own_off = np.concatenate([[0], np.cumsum([key_dim(k) for k in own])])
    idx: list[int] = []
    for k in keys:
        i = own.index(k)
        idx.extend(range(own_off[i], own_off[i + 1]))
    idx.append(aug.shape[0] - 1)
    return aug[np.ix_(idx, idx)]


def marginalise(factors: gtsam.NonlinearFactorGraph, estimate: gtsam.Values, drop: list[int]) -> Summary:
    """The marginal on the other variables of ``factors`` (every factor touching a key in ``drop``) after
    eliminating the ``drop`` keys, linearised at ``estimate``."""
    linear = factors.linearize(estimate)
    ordering = gtsam.Ordering()
    for k in drop:
        ordering.push_back(k)
    _, remaining = linear.eliminatePartialSequential(ordering)
    dropped = set(drop)
    keys = sorted(
        {int(k) for i in range(remaining.size()) if remaining.at(i) is not None for k in remaining.at(i).keys()}
        - dropped
    )
    aug = augmented_in_order(gtsam.HessianFactor(remaining), keys)
    linpoint = gtsam.Values()
    for k in keys:
        if gtsam.Symbol(k).chr() == _X:
            linpoint.insert(k, estimate.atPose3(k))
        else:
            linpoint.insert(k, estimate.atPoint3(k))
    return Summary(keys, 0.5 * (aug + aug.T), linpoint)
