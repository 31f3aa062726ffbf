"""The real-imagery bench's scoring (box matching, on-box share, mask IoU, re-identification pairs)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from onboard.harness.bench.perception_real import (
    FoundObject,
    FrameResult,
    box_iou,
    greedy_match,
    reid_pairs,
    score_frames,
)
from onboard.harness.realdata import LabelledImage, LabelledObject


def test_box_iou():
    assert box_iou((0, 0, 10, 10), (0, 0, 10, 10)) == pytest.approx(1.0)
    assert box_iou((0, 0, 10, 10), (5, 0, 10, 10)) == pytest.approx(50 / 150)
    assert box_iou((0, 0, 10, 10), (20, 20, 5, 5)) == 0.0


def test_greedy_match_is_one_to_one_best_first():
    truth = [(0, 0, 10, 10), (2, 0, 10, 10)]
    found = [(1, 0, 10, 10)]  # overlaps both labels equally: matched to one only
    m = greedy_match(truth, found, 0.3)
    assert len(m) == 1 and list(m.values()) == [0]
    assert greedy_match(truth, [(0, 0, 10, 10), (2, 0, 10, 10)], 0.3) == {0: 0, 1: 1}
    assert greedy_match(truth, [(50, 50, 4, 4)], 0.3) == {}


def _img(frame: int, boxes: list[tuple], sequence: int = 1, masks: list | None = None) -> LabelledImage:
    objs = tuple(
        LabelledObject(bbox=b, label="x", track_id=t, mask=None if masks is None else masks[i])
        for i, (b, t) in enumerate(boxes)
    )
    return LabelledImage(path=Path("none.jpg"), width=40, height=40, sequence=sequence, frame=frame, objects=objs)


def _found(box: tuple, emb: list[float], shape=(40, 40)) -> FoundObject:
    m = np.zeros(shape, bool)
    x, y, w, h = box
    m[y : y + h, x : x + w] = True
    return FoundObject(bbox=box, mask=m, embedding=np.asarray([emb], np.float32))


def test_score_counts_recall_on_box_share_and_reid():
    a, b = (2, 2, 10, 10), (20, 20, 10, 10)
    frames = [
        FrameResult(_img(0, [(a, 1), (b, 2)]), [_found(a, [1, 0]), _found((30, 0, 8, 8), [0, 1])], 0.1, 0.2),
        FrameResult(_img(12, [(a, 1), (b, 2)]), [_found((3, 2, 10, 10), [0.9, 0.1]), _found(b, [0.1, 0.9])], 0.3, 0.4),
        FrameResult(_img(13, [(b, 2)]), [], 0.2, 0.3),
    ]
    s = score_frames(frames, min_gap=10)
    assert s.labelled == 5 and s.discovered == 4 and s.objects_per_image == pytest.approx(4 / 3)
    assert s.recall[0.3] == pytest.approx(3 / 5)
    assert s.on_box == pytest.approx(3 / 4)  # the (30, 0) object lies on no label
    # matched: frame 0 track 1 [1,0]; frame 12 track 1 [.9,.1], track 2 [.1,.9]: 1 same pair, 2 different
    assert s.reid_pairs == (1, 1) and s.reid_auc == pytest.approx(1.0)
    assert s.reid_pairs_gap == (1, 1)
    assert s.wall_ms == pytest.approx(200.0) and s.cpu_ms == pytest.approx(300.0)
    assert s.mask_iou_mean is None


def test_mask_iou_uses_the_best_overlapping_found_mask():
    truth = np.zeros((40, 40), bool)
    truth[0:10, 0:10] = True
    frames = [FrameResult(_img(0, [((0, 0, 10, 10), None)], masks=[truth]), [_found((0, 0, 10, 5), [1, 0])], 0, 0)]
    s = score_frames(frames)
    assert s.mask_iou_mean == pytest.approx(0.5) and s.mask_found[0.3] == 1.0 and s.mask_found[0.5] == 1.0
    assert s.reid_auc is None


def test_reid_pairs_by_frame_gap_and_sequence():
    e1, e2 = np.array([[1.0, 0.0]]), np.array([[0.0, 1.0]])
    items = [(e1, 1, 1, 0), (e1, 1, 1, 3), (e2, 2, 1, 3), (e1, 1, 1, 20), (e2, 3, 2, 3)]
    same, diff, same_g, diff_g = reid_pairs(items, min_gap=10)
    # pairs in the same frame (items 1 and 2) are skipped: 10 - 1 = 9 pairs
    assert len(same) + len(diff) == 9 and len(same) == 3
    # >= 10 frames apart: (0,3), (1,3), (2,3) within sequence 1, and every pair with sequence 2
    assert len(same_g) == 2 and len(diff_g) == 1 + 4


def test_miss_causes_sort_each_label_into_one_cause():
    """Hand-placed cuts, one per cause, on a 40x40 frame with 6 labelled boxes."""
    from onboard.harness.bench.perception_real import Candidate, miss_causes

    labels = [(0, 0, 4, 4), (10, 0, 4, 4), (20, 0, 4, 4), (26, 0, 4, 4), (0, 20, 10, 10), (30, 30, 4, 4)]
    found = [(0, 0, 4, 4)]
    cands = [
        Candidate((0, 0, 4, 4), "kept", 0.9),  # label 0: found
        Candidate((10, 0, 4, 5), "border", 0.8),  # label 1: IoU 0.8, rejected by the border filter
        Candidate((19, 0, 12, 6), "no_cluster", 0.1),  # labels 2, 3: covered by one larger cut: merged
        Candidate((2, 22, 2, 2), "small", 1.0),  # label 4: a cut inside it, too small
    ]
    frame = FrameResult(_img(0, [(b, None) for b in labels]), [_found(b, [1.0]) for b in found], 0, 0)
    frame.candidates = cands
    # label 5: nothing there; the frame did not use up its cuts
    assert miss_causes(frame) == ["found", "rejected:border", "merged", "merged", "too_small", "no_cut"]
    frame.budget_used = True
    frame.candidates = [Candidate((0, 0, 4, 4), "kept", 0.9), Candidate((9, 0, 10, 10), "large", 0.5)]
    assert miss_causes(frame)[1:3] == ["too_large", "no_cut_budget"]
