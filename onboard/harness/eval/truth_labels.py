"""Ground-truth labels for discovered objects, in simulated evaluations only.

The closed-set oracle baseline (the paper's YOLOv8 one-hot run) needs a class per observation.
On a simulated dive the simulator publishes the true instance masks of every camera frame
(``sim/truth_masks``, same stamp as the image); :class:`TruthLabeller` wraps the perception
component and gives each discovered mask the ``truth_id``, ``class_id`` and ``class_name`` of the
true mask it overlaps best (IoU at least ``eval.truth_label_min_iou``), leaving the others at -1
(what a closed-set detector would not report). Only labels change: masks, centroids and
embeddings are the perception's own, and the embedding-based methods never read the labels.

In the offline recording the image precedes its truth masks at the same stamp, so the
perception's output of a frame is held until that frame's masks arrive (or a later frame's do).
"""

from __future__ import annotations

import dataclasses
from collections import Counter, OrderedDict
from typing import Any

import numpy as np

from onboard.bus import types as msgs
from onboard.bus.masks import MaskError, rle_decode

TRUTH_MASKS = "sim/truth_masks"
OBJECTS = "perception/objects"
_KEEP = 64  # truth frames remembered


def _mask(obs: Any, height: int, width: int) -> np.ndarray | None:
    """The observation's mask on a height x width grid (nearest-neighbour resampled when needed)."""
    try:
        m = rle_decode(obs.mask_rle, obs.mask_height, obs.mask_width)
    except (MaskError, ValueError):
        return None
    if m.shape != (height, width):
        rows = (np.arange(height) * m.shape[0] // max(height, 1)).clip(0, m.shape[0] - 1)
        cols = (np.arange(width) * m.shape[1] // max(width, 1)).clip(0, m.shape[1] - 1)
        m = m[rows][:, cols]
    return m


def label_observations(found: Any, truth: Any, min_iou: float) -> tuple[Any, int]:
    """``found`` (ObjectObservations) with labels from ``truth`` (ObjectObservations of true masks).

    Returns the relabelled message and how many observations got a label. One-to-one: each true
    object labels at most one observation (the best overlapping one).
    """
    labelled, n, _ = label_observations_iou(found, truth, min_iou)
    return labelled, n


def label_observations_iou(found: Any, truth: Any, min_iou: float) -> tuple[Any, int, np.ndarray]:
    """:func:`label_observations`, and the IoU matrix (found x true masks; zeros without masks)."""
    if not found.objects or not truth.objects:
        return found, 0, np.zeros((len(found.objects), len(truth.objects)))
    ref = truth.objects[0]
    h, w = int(ref.mask_height), int(ref.mask_width)
    true_masks = [_mask(t, h, w) for t in truth.objects]
    iou = np.zeros((len(found.objects), len(truth.objects)))
    for i, o in enumerate(found.objects):
        m = _mask(o, h, w)
        if m is None or not m.any():
            continue
        for j, t in enumerate(true_masks):
            if t is None:
                continue
            inter = np.logical_and(m, t).sum()
            if inter:
                iou[i, j] = inter / np.logical_or(m, t).sum()
    from scipy.optimize import linear_sum_assignment

    rows, cols = linear_sum_assignment(-iou)
    best = {int(r): int(c) for r, c in zip(rows, cols) if iou[r, c] >= min_iou}
    objects = []
    for i, o in enumerate(found.objects):
        if i in best:
            t = truth.objects[best[i]]
            o = dataclasses.replace(o, truth_id=int(t.truth_id), class_id=int(t.class_id), class_name=str(t.class_name))
        objects.append(o)
    return dataclasses.replace(found, objects=objects), len(best), iou


class TruthLabeller:
    """Wraps the perception component (same name and outputs) and labels its observations."""

    def __init__(self, inner: Any, min_iou: float = 0.3) -> None:
        self.inner = inner
        self.name = inner.name
        self.inputs = tuple(inner.inputs) + ((TRUTH_MASKS,) if TRUTH_MASKS not in inner.inputs else ())
        self.min_iou = min_iou
        self._truth: OrderedDict[int, Any] = OrderedDict()
        self._held: list[tuple[int, str, Any]] = []
        self.labelled = 0
        self.observations = 0
        # per true object id, over the frames perception processed (front-end audit, onboard/harness/eval/audit.py):
        # stamps of the frames with its true mask in view; frames where a found mask overlaps it (IoU > 0) without
        # labelling it (IoU under min_iou, or another object's mask won it); frames where it labelled an observation
        self.visible_ns: dict[int, list[int]] = {}
        self.overlapped: Counter = Counter()
        self.discovered: Counter = Counter()
        self.discovered_ns: dict[int, list[int]] = {}
        if callable(getattr(inner, "tick", None)):
            self.tick = lambda now_ns: self._route(inner.tick(now_ns))
        if callable(getattr(inner, "health_status", None)):
            self.health_status = inner.health_status

    def handle(self, stream: str, msg: Any) -> list:
        if stream == TRUTH_MASKS:
            stamp = msgs.stamp_ns(msg)
            self._truth[stamp] = msg
            while len(self._truth) > _KEEP:
                self._truth.popitem(last=False)
            ready = [h for h in self._held if h[0] <= stamp]
            self._held = [h for h in self._held if h[0] > stamp]
            return [(name, self._label(out)) for _, name, out in ready]
        out = self._route(self.inner.handle(stream, msg))
        if self._held:  # a frame whose truth never came (end of a recording): pass it on unlabelled
            try:
                now = msgs.stamp_ns(msg)
            except (AttributeError, TypeError, ValueError):
                now = None
            if now is not None:
                stale = [h for h in self._held if h[0] < now - 1_000_000_000]
                self._held = [h for h in self._held if h[0] >= now - 1_000_000_000]
                out += [(name, o) for _, name, o in stale]
        return out

    def _route(self, outputs: list) -> list:
        result = []
        for name, out in outputs:
            if name != OBJECTS:
                result.append((name, out))
                continue
            stamp = msgs.stamp_ns(out)
            if stamp in self._truth:
                result.append((name, self._label(out)))
            else:
                self._held.append((stamp, name, out))
        return result

    def _label(self, out: Any) -> Any:
        truth = self._truth.get(msgs.stamp_ns(out))
        self.observations += len(out.objects)
        if truth is None:
            return out
        labelled, n, iou = label_observations_iou(out, truth, self.min_iou)
        self.labelled += n
        stamp = msgs.stamp_ns(out)
        got = {int(o.truth_id) for o in labelled.objects}
        for j, t in enumerate(truth.objects):
            tid = int(t.truth_id)
            self.visible_ns.setdefault(tid, []).append(stamp)
            if tid in got:
                self.discovered[tid] += 1
                self.discovered_ns.setdefault(tid, []).append(stamp)
            elif iou.shape[0] and iou[:, j].max() > 0:
                self.overlapped[tid] += 1
        return labelled
