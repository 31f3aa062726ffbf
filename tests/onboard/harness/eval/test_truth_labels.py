"""Closed-set labels from the simulator's true masks (onboard/harness/eval/truth_labels.py)."""

from __future__ import annotations

import numpy as np

from onboard.bus import types as msgs
from onboard.bus.masks import rle_encode
from onboard.harness.eval.truth_labels import TruthLabeller, label_observations


def _obs(index, mask, truth_id=-1, class_id=-1, name=""):
    h, w = mask.shape
    return msgs.ObjectObservation(
        index=index,
        truth_id=truth_id,
        class_id=class_id,
        class_name=name,
        centroid_u=0.0,
        centroid_v=0.0,
        bbox_x=0,
        bbox_y=0,
        bbox_width=0,
        bbox_height=0,
        area_px=int(mask.sum()),
        score=1.0,
        mask_width=w,
        mask_height=h,
        mask_rle=rle_encode(mask),
        embedding_kind="pa",
        embedding_rows=1,
        embedding=np.ones(4, np.float32),
    )


def _frame(stamp, objs, w=40, h=30):
    return msgs.ObjectObservations(header=msgs.header(stamp, "camera"), image_width=w, image_height=h, objects=objs)


def _box(h, w, r0, r1, c0, c1):
    m = np.zeros((h, w), bool)
    m[r0:r1, c0:c1] = True
    return m


def test_labels_go_to_the_best_overlap_one_to_one_and_low_overlap_stays_unlabelled():
    truth = _frame(
        5, [_obs(0, _box(30, 40, 0, 10, 0, 10), 7, 2, "tire"), _obs(1, _box(30, 40, 15, 30, 20, 40), 8, 4, "cage")]
    )
    found = _frame(
        5,
        [
            _obs(0, _box(30, 40, 16, 30, 22, 40)),  # mostly the cage
            _obs(1, _box(30, 40, 0, 9, 0, 9)),  # mostly the tire
            _obs(2, _box(30, 40, 0, 10, 30, 40)),  # nothing there
        ],
    )
    out, n = label_observations(found, truth, 0.3)
    assert n == 2
    assert [(o.truth_id, o.class_id, o.class_name) for o in out.objects] == [
        (8, 4, "cage"),
        (7, 2, "tire"),
        (-1, -1, ""),
    ]
    np.testing.assert_array_equal(out.objects[0].embedding, found.objects[0].embedding)


def test_masks_on_a_downsampled_grid_are_compared_on_the_truth_grid():
    truth = _frame(1, [_obs(0, _box(30, 40, 0, 10, 0, 20), 3, 1, "pipe")])
    found = _frame(1, [_obs(0, _box(15, 20, 0, 5, 0, 10))])  # same region at half resolution
    out, n = label_observations(found, truth, 0.9)
    assert n == 1 and out.objects[0].class_id == 1


class _Perception:
    name = "perception"
    inputs = ("camera/image",)

    def handle(self, stream, msg):
        return [("perception/objects", _frame(msgs.stamp_ns(msg), [_obs(0, _box(30, 40, 0, 10, 0, 10))]))]


def test_the_output_of_a_frame_waits_for_its_truth_masks():
    lab = TruthLabeller(_Perception(), 0.3)
    assert lab.inputs == ("camera/image", "sim/truth_masks")
    image = msgs.CompressedImage(header=msgs.header(100, "camera"), format="jpeg", data=np.zeros(1, np.uint8))
    assert lab.handle("camera/image", image) == []  # held: the truth of stamp 100 has not come yet
    out = lab.handle("sim/truth_masks", _frame(100, [_obs(0, _box(30, 40, 0, 10, 0, 10), 9, 5, "net")]))
    assert len(out) == 1 and out[0][1].objects[0].class_name == "net"
    # a later frame whose truth is already known goes straight through
    image2 = msgs.CompressedImage(header=msgs.header(100, "camera"), format="jpeg", data=np.zeros(1, np.uint8))
    assert lab.handle("camera/image", image2)[0][1].objects[0].truth_id == 9


def test_per_object_view_discovery_and_partial_overlap_are_counted():
    """Per true object: the frames its mask is in view, those where it labelled a found mask, and those where a found
    mask only touched it (IoU under the threshold): what the front-end audit tells apart."""
    lab = TruthLabeller(_Perception(), 0.3)  # finds the box rows 0-10, cols 0-10 in every frame
    truth = [
        _obs(0, _box(30, 40, 0, 10, 0, 10), 9, 5, "net"),  # found exactly
        _obs(1, _box(30, 40, 8, 30, 8, 40), 4, 2, "tire"),  # the found box touches it: IoU 4 / 800
        _obs(2, _box(30, 40, 20, 30, 30, 40), 6, 1, "pipe"),  # nothing found there
    ]
    for stamp in (100, 200):
        lab.handle("sim/truth_masks", _frame(stamp, truth))
        image = msgs.CompressedImage(header=msgs.header(stamp, "camera"), format="jpeg", data=np.zeros(1, np.uint8))
        lab.handle("camera/image", image)
    assert lab.visible_ns == {9: [100, 200], 4: [100, 200], 6: [100, 200]}
    assert lab.discovered == {9: 2} and lab.overlapped == {4: 2} and lab.discovered_ns == {9: [100, 200]}
