"""Loaders of labelled real image sets (COCO boxes/masks/tracks, SUIM colour masks) on small made-up folders."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from onboard.harness.realdata import DatasetError, load_image_set, suim_objects


def _coco_folder(tmp_path: Path, annotations: list[dict], images: list[dict]) -> Path:
    (tmp_path / "images").mkdir()
    for im in images:
        cv2.imwrite(str(tmp_path / im["file_name"]), np.full((im["height"], im["width"], 3), 90, np.uint8))
    doc = {"images": images, "annotations": annotations, "categories": [{"id": 1, "name": "buoy"}]}
    (tmp_path / "annotations_coco.json").write_text(json.dumps(doc))
    return tmp_path


def test_coco_boxes_tracks_sequences_and_polygon_masks(tmp_path):
    images = [
        {"id": 7, "file_name": "images/a.jpg", "width": 64, "height": 48, "clip_id": 3, "upstream_index": 120},
        {"id": 2, "file_name": "images/b.jpg", "width": 64, "height": 48},
    ]
    anns = [
        {
            "image_id": 7,
            "category_id": 1,
            "bbox": [10, 5, 20, 10],
            "track_id": 4,
            "segmentation": [[10, 5, 30, 5, 30, 15, 10, 15]],
        },
        {"image_id": 2, "category_id": 1, "bbox": [1, 2, 3, 4]},
    ]
    s = load_image_set(_coco_folder(tmp_path, anns, images))
    assert s.kind == "coco" and len(s.images) == 2 and s.has_tracks and s.has_masks
    b, a = s.images  # sorted by image id
    assert (a.sequence, a.frame) == (3, 120) and (b.sequence, b.frame) == (0, 0)
    obj = a.objects[0]
    assert obj.bbox == (10.0, 5.0, 20.0, 10.0) and obj.label == "buoy" and obj.track_id == 4
    assert obj.mask.shape == (48, 64) and obj.mask[10, 20] and not obj.mask[30, 50]
    assert b.objects[0].mask is None and b.objects[0].track_id is None
    assert a.read().shape == (48, 64, 3) and a.jpeg_bytes()[:2] == b"\xff\xd8"


def test_coco_uncompressed_rle_is_column_major(tmp_path):
    images = [{"id": 1, "file_name": "images/a.jpg", "width": 4, "height": 3}]
    # column-major runs: 3 background (column 0), 2 object (column 1, rows 0-1), rest background
    anns = [
        {"image_id": 1, "category_id": 1, "bbox": [1, 0, 1, 2], "segmentation": {"counts": [3, 2, 7], "size": [3, 4]}}
    ]
    mask = load_image_set(_coco_folder(tmp_path, anns, images)).images[0].objects[0].mask
    assert np.argwhere(mask).tolist() == [[0, 1], [1, 1]]


def test_bad_folders_give_a_clear_error(tmp_path):
    with pytest.raises(DatasetError, match="not a folder"):
        load_image_set(tmp_path / "missing")
    with pytest.raises(DatasetError, match="neither a COCO set"):
        load_image_set(tmp_path)
    (tmp_path / "annotations_coco.json").write_text('{"images": [{"id": 1}]}')
    with pytest.raises(DatasetError, match="not a COCO detection file"):
        load_image_set(tmp_path)
    (tmp_path / "annotations_coco.json").write_text(
        json.dumps({"images": [{"id": 1, "file_name": "images/none.jpg", "width": 4, "height": 4}], "annotations": []})
    )
    with pytest.raises(DatasetError, match="missing"):
        load_image_set(tmp_path)


def test_suim_object_regions_are_connected_components_of_the_object_classes(tmp_path):
    rgb = np.zeros((60, 80, 3), np.uint8)
    rgb[5:25, 5:30] = (0, 0, 255)  # diver
    rgb[30:55, 45:75] = (255, 255, 0)  # fish, 750 px
    rgb[40:55, 5:20] = (255, 255, 255)  # sea floor: background
    rgb[0:3, 70:73] = (255, 0, 0)  # robot, 9 px: below the minimum region
    objs = suim_objects(rgb, min_region_px=50)
    assert sorted(o.label for o in objs) == ["diver", "fish"]
    diver = next(o for o in objs if o.label == "diver")
    assert diver.bbox == (5.0, 5.0, 25.0, 20.0) and diver.mask.sum() == 500
    (tmp_path / "images").mkdir()
    (tmp_path / "masks").mkdir()
    cv2.imwrite(str(tmp_path / "images" / "x.jpg"), np.zeros((60, 80, 3), np.uint8))
    cv2.imwrite(str(tmp_path / "masks" / "x.bmp"), rgb[:, :, ::-1])
    s = load_image_set(tmp_path)
    assert s.kind == "suim" and s.has_masks and not s.has_tracks
    assert sorted(o.label for o in s.images[0].objects) == ["diver", "fish"]
    assert len(s.subset(step=2, offset=1).images) == 0 and len(s.subset().images) == 1


def test_sequences_keep_the_given_clips_and_reject_unknown_ids(tmp_path):
    from onboard.harness.realdata import ImageSet, LabelledImage

    ims = tuple(LabelledImage(tmp_path / f"{k}.jpg", 8, 8, sequence=k % 3, frame=k, objects=()) for k in range(6))
    s = ImageSet("x", "coco", tmp_path, ims)
    assert [im.frame for im in s.sequences({0, 2}).images] == [0, 2, 3, 5]
    with pytest.raises(DatasetError, match=r"\[7\]"):
        s.sequences({1, 7})
