"""Discovery quality with the real DINOv2 model: synthetic views with ground truth, SUIM photos.

Thresholds (measured values in the comments, int8 model, input 448x336, default config):
- median IoU per class >= 0.6 on synthetic frames (measured 0.71-0.84): a discovered mask has to
  cover the object at patch resolution (14 px patches at 0.7 scale = 20 px in the image), so edge
  quantisation alone costs ~0.1-0.2 IoU on 90-150 px objects; 0.6 still rejects wrong or merged masks.
- re-identification ROC AUC: PA >= 0.75 (measured 0.81), crop re-encoding >= 0.85 (0.93) and above PA;
  chance is 0.5. Negatives include objects of the same class with other colours, so 1.0 is not expected.
- SUIM: photos are cropped at the border and the classes include "stuff" (reef, sea floor), so the
  check is that the objects (divers, wrecks, robots, fish) are found at all: mean best IoU >= 0.3.
"""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from onboard.config import OasisConfig
from onboard.harness.synthetic import perception as synthetic
from onboard.perception import embeddings, quality
from onboard.perception.discovery import ObjectDiscoverer

SUIM_COLOURS = {  # RGB colour code of the SUIM masks
    "HD": (0, 0, 255),
    "PF": (0, 255, 0),
    "WR": (0, 255, 255),
    "RO": (255, 0, 0),
    "RI": (255, 0, 255),
    "FV": (255, 255, 0),
    "SR": (255, 255, 255),
}
SUIM_OBJECTS = ("HD", "WR", "RO", "FV")  # divers, wrecks/ruins, robots/instruments, fish/vertebrates


@pytest.fixture(scope="module")
def synthetic_results(default_discoverer, synthetic_views):
    """Per frame: (frame, discovered objects)."""
    return [(f, default_discoverer.discover(f.image)) for f in synthetic_views]


def test_objects_have_consistent_geometry(synthetic_results):
    f, objs = synthetic_results[0]
    assert objs
    for o in objs:
        assert o.mask.shape == f.image.shape[:2] and o.mask.dtype == bool
        ys, xs = np.nonzero(o.mask)
        assert o.area_px == xs.size
        assert o.centroid == pytest.approx((xs.mean(), ys.mean()))
        x, y, w, h = o.bbox
        assert (x, y, x + w - 1, y + h - 1) == (xs.min(), ys.min(), xs.max(), ys.max())
        assert 0.0 <= o.score <= 1.0
        assert o.embedding.shape == (1, 384) and o.embedding_kind == "pa"
        assert np.linalg.norm(o.embedding) == pytest.approx(1.0, abs=1e-5)


def test_median_iou_per_class_on_synthetic_views(synthetic_results):
    per_class: dict[str, list[float]] = {}
    for f, objs in synthetic_results:
        for oid, v in quality.best_iou(f.masks, [o.mask for o in objs]).items():
            per_class.setdefault(f.classes[oid], []).append(v)
    medians = {k: float(np.median(v)) for k, v in per_class.items()}
    print("\nmedian IoU per class (synthetic, 15 frames):", {k: round(v, 3) for k, v in medians.items()})
    assert set(medians) == set(synthetic.CLASSES)
    assert min(medians.values()) >= 0.6


def _matched_embeddings(results, backbone=None):
    pa, crop, ids, frames = [], [], [], []
    for fi, (f, objs) in enumerate(results):
        for oid, truth in f.masks.items():
            scores = [quality.iou(o.mask, truth) for o in objs]
            if not scores or max(scores) < 0.3:
                continue
            o = objs[int(np.argmax(scores))]
            pa.append(o.embedding)
            if backbone is not None:
                crop.append(embeddings.crop_embedding(backbone, f.image, o.mask, o.bbox))
            ids.append(oid)
            frames.append(fi)
    return pa, crop, ids, frames


def test_same_object_other_view_is_more_similar_than_other_objects(synthetic_results, default_discoverer):
    pa, crop, ids, frames = _matched_embeddings(synthetic_results, default_discoverer.backbone)
    assert len(set(ids)) >= 12  # most of the 15 identities were discovered in several views
    same, diff = quality.pair_scores(pa, ids, frames)
    auc_pa = quality.roc_auc(same, diff)
    same_c, diff_c = quality.pair_scores(crop, ids, frames)
    auc_crop = quality.roc_auc(same_c, diff_c)
    print(
        f"\nre-identification ROC AUC: PA {auc_pa:.3f} (same {np.mean(same):.3f}, different {np.mean(diff):.3f}, "
        f"{len(same)}/{len(diff)} pairs); crop re-encoding {auc_crop:.3f} "
        f"(same {np.mean(same_c):.3f}, different {np.mean(diff_c):.3f})"
    )
    assert np.mean(same) > np.mean(diff)
    assert auc_pa >= 0.75
    assert auc_crop >= 0.85 and auc_crop > auc_pa


SMALL_OBJECTS = [
    (0, (200, 150)),
    (1, (420, 300)),
    (2, (330, 210)),
    (4, (150, 360)),
    (5, (300, 400)),
    (7, (100, 100)),
    (8, (550, 380)),
    (10, (480, 120)),
]


def test_objects_of_40_px_are_found_at_the_default_input(default_discoverer):
    """A 40 x 40 px object (546-1000 px of silhouette) spans 2 x 2 patches at 448x336 (20 px image
    patches): found = a mask with IoU >= 0.3 whose centroid is within 10 px of the object's (patch
    quantisation of the boundary alone caps the IoU near 0.6)."""
    cfg = OasisConfig().perception
    assert (cfg.input_width, cfg.input_height) == default_discoverer.backbone.input_size == (448, 336)
    lines, found = [], 0
    for object_id, center in SMALL_OBJECTS:
        frame = synthetic.render([synthetic.Placement(object_id, center, 40.0, 15.0)], view_seed=object_id)
        truth = frame.masks[object_id]
        ys, xs = np.nonzero(truth)
        objs = default_discoverer.discover(frame.image)
        best, dist = 0.0, float("inf")
        for o in objs:
            v = quality.iou(o.mask, truth)
            if v > best:
                best, dist = v, float(np.hypot(o.centroid[0] - xs.mean(), o.centroid[1] - ys.mean()))
        ok = best >= 0.3 and dist <= 10.0
        found += ok
        lines.append(
            f"  {synthetic.class_of(object_id):5s} at {center}: {truth.sum():4d} px, best IoU {best:.2f}, "
            f"centroid error {dist:.1f} px, {'found' if ok else 'MISSED'}"
        )
    print(f"\n40 px objects at input 448x336: {found}/{len(SMALL_OBJECTS)} found\n" + "\n".join(lines))
    assert found >= len(SMALL_OBJECTS) - 1  # one miss allowed: a 40 px tyre is mostly its hole


def test_non_square_frames_and_inputs(model_dir):
    cfg = OasisConfig()
    cfg.perception.input_width, cfg.perception.input_height = 504, 280  # 36 x 20 patches, 16:9
    d = ObjectDiscoverer(cfg)
    frame = synthetic.render(
        [synthetic.Placement(2, (300, 220), 120.0), synthetic.Placement(0, (560, 250), 110.0)], width=800, height=450
    )
    objs = d.discover(frame.image)
    assert d.backbone.input_size == (504, 280)
    assert all(o.mask.shape == (450, 800) for o in objs)
    ious = quality.best_iou(frame.masks, [o.mask for o in objs])
    assert min(ious.values()) >= 0.6


def _suim_class_masks(path):
    bgr = cv2.imread(str(path))
    rgb = bgr[:, :, ::-1] >= 128
    out = {}
    for name, colour in SUIM_COLOURS.items():
        m = np.all(rgb == np.array(colour, bool), axis=-1)
        if m.sum() > 0.002 * m.size:
            out[name] = m
    return out


def test_suim_real_photos(shared_data, model_dir):
    folder = shared_data / "suim_sample"
    if not folder.is_dir():
        pytest.skip(f"{folder} missing")
    cfg = OasisConfig()
    cfg.perception.drop_border_masks = False  # SUIM photos crop their objects at the frame edge
    cfg.perception.max_objects = 4
    d = ObjectDiscoverer(cfg)
    per_class: dict[str, list[float]] = {}
    lines = []
    for img_path in sorted((folder / "images").glob("*.jpg")):
        image = cv2.imread(str(img_path))
        classes = _suim_class_masks(folder / "masks" / (img_path.stem + ".bmp"))
        classes = {
            k: cv2.resize(v.astype(np.uint8), image.shape[1::-1], interpolation=cv2.INTER_NEAREST) > 0
            for k, v in classes.items()
        }
        objs = d.discover(image)
        best = {k: max((quality.iou(o.mask, m) for o in objs), default=0.0) for k, m in classes.items()}
        fg = (
            np.any([m for k, m in classes.items() if k in SUIM_OBJECTS], axis=0)
            if any(k in SUIM_OBJECTS for k in classes)
            else None
        )
        union = np.any([o.mask for o in objs], axis=0) if objs else np.zeros(image.shape[:2], bool)
        fg_iou = quality.iou(union, fg) if fg is not None else float("nan")
        for k, v in best.items():
            per_class.setdefault(k, []).append(v)
        lines.append(
            f"  {img_path.name}: {len(objs)} masks, best IoU per class "
            f"{ {k: round(float(v), 2) for k, v in best.items()} }, union vs object classes {fg_iou:.2f}"
        )
    print("\nSUIM sample (border masks kept):\n" + "\n".join(lines))
    print("  median best IoU per class:", {k: round(float(np.median(v)), 2) for k, v in per_class.items()})
    objects = [v for k, vs in per_class.items() if k in SUIM_OBJECTS for v in vs]
    assert objects and float(np.mean(objects)) >= 0.3
