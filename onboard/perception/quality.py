"""Quality measures of discovery and re-identification (used by tests and evaluations).

- :func:`best_iou`: for each ground-truth mask, the IoU of the discovered mask that overlaps it best
  (0 when nothing was found): a recall-style segmentation score per object.
- :func:`roc_auc`: area under the ROC curve of scores for positive vs negative pairs (the probability
  that a random same-object pair scores higher than a random different-object pair; ties count 1/2),
  computed exactly from ranks (Mann-Whitney U).
- :func:`pair_scores`: cosine similarities of all embedding pairs split into same-identity and
  different-identity pairs (pairs from one frame are skipped: re-identification is across views).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from scipy.stats import rankdata


def iou(a: np.ndarray, b: np.ndarray) -> float:
    union = np.count_nonzero(a | b)
    return np.count_nonzero(a & b) / union if union else 0.0


def best_iou(truth: dict[int, np.ndarray], found: Sequence[np.ndarray]) -> dict[int, float]:
    return {k: max((iou(m, f) for f in found), default=0.0) for k, m in truth.items() if m.any()}


def roc_auc(positive: Sequence[float], negative: Sequence[float]) -> float:
    pos, neg = np.asarray(positive, float), np.asarray(negative, float)
    if pos.size == 0 or neg.size == 0:
        raise ValueError("need at least one positive and one negative score")
    ranks = rankdata(np.concatenate([pos, neg]))
    u = ranks[: pos.size].sum() - pos.size * (pos.size + 1) / 2.0
    return float(u / (pos.size * neg.size))


def pair_scores(
    embeddings: Sequence[np.ndarray], identities: Sequence[int], frames: Sequence[int]
) -> tuple[list[float], list[float]]:
    """(same-identity cosines, different-identity cosines) over pairs from different frames.
    Multi-row embeddings (UMAP 3 x D) are compared row by row and averaged."""
    same: list[float] = []
    diff: list[float] = []
    for i in range(len(embeddings)):
        for j in range(i + 1, len(embeddings)):
            if frames[i] == frames[j]:
                continue
            a, b = np.atleast_2d(embeddings[i]), np.atleast_2d(embeddings[j])
            cos = float(np.mean(np.sum(a * b, axis=1) / (np.linalg.norm(a, axis=1) * np.linalg.norm(b, axis=1))))
            (same if identities[i] == identities[j] else diff).append(cos)
    return same, diff
