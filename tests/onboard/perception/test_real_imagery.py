"""Discovery on a few real underwater frames stays in its measured range (real-imagery regressions fail).

Scored as ``oasis bench perception --dataset`` does (onboard/harness/bench/perception_real.py).

The frames are picked by a fixed rule, not by hand: robosub_transdec images 91-134 (the span
of the set's longest track, a red buoy re-seen over 44 frames, with other props around it: for
re-identification, also over pairs at least 8 frames apart) and every 61st image of the set (8 other pools and
lighting), plus the 4 SUIM photos. They go through the bench's own path (JPEG -> PerceptionComponent -> scoring)
twice: with the defaults (what ships) and with the real-water settings (REAL_WATER: adaptive tau, 6 objects / 12
cuts, colour and feature contrast filters; documented at perception.affinity_tau_quantile), which are off by default
because they cost the simulator's map precision. Each profile has its own measured ranges.
Expected ranges: measured values with a margin for int8/onnxruntime differences between machines
(the bench over the whole set is the yardstick: ``oasis bench perception --dataset ...``).
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import pytest

from onboard.config import OasisConfig
from onboard.harness.bench.perception_real import run_frames, score_frames
from onboard.harness.realdata import load_image_set

pytestmark = pytest.mark.slow(seconds=60)  # runs the real model over ~56 real frames, twice


# measured 2026-12-20 (REAL_WATER: adaptive tau, 6 objects / 12 cuts, colour and feature contrast filters;
# int8 model, 448x336, 52 frames): recall 0.45 / 0.25, 1.69 objects per image, 31 % on a labelled box (these frames'
# labels are sparse: one box per frame on much of the red-buoy span), re-ID AUC at >= 8 frames 0.99 (170 same-track /
# 97 other pairs). Before (3 objects, fixed tau): recall 0.17 / 0.10, 0.54 objects per image, 36 % on a box
REAL_WATER: dict[str, Any] = dict(
    affinity_tau_quantile=0.5,
    max_objects=6,
    max_cuts=12,
    min_colour_contrast=8.0,
    colour_contrast_lightness=0.25,
    min_feature_contrast=0.05,
)


@dataclass(frozen=True)
class Ranges:
    """What one settings profile must keep on these frames (measured values minus a margin)."""

    recall_03_min: float
    recall_05_min: float
    on_box_min: float
    objects_per_image: tuple[float, float]  # far fewer: discovery broke; far more: the filters let background through
    reid_auc_min: float  # all pairs: only a collapse of the embeddings is caught here (the bench has 300+)
    reid_auc_gap_min: float
    suim_mask_iou_min: float


PROFILES: dict[str, tuple[dict[str, Any], Ranges]] = {
    # measured 2026-12-19 (defaults): recall 0.17 / 0.10, 0.54 objects per image, 36 % on a labelled box, re-ID AUC
    # 0.84 (21 same-track / 24 other pairs; 0.81 at >= 8 frames); SUIM mask IoU 0.27
    "defaults": ({}, Ranges(0.08, 0.04, 0.2, (0.2, 1.5), 0.6, 0.6, 0.15)),
    # measured 2026-12-20 (REAL_WATER): see above; SUIM mask IoU 0.17
    "real_water": (REAL_WATER, Ranges(0.3, 0.15, 0.2, (0.8, 3.0), 0.6, 0.8, 0.12)),
}


def _config(profile: str) -> OasisConfig:
    cfg = OasisConfig()
    return replace(cfg, perception=replace(cfg.perception, **PROFILES[profile][0]))


def _set_or_skip(path: Path):
    if not path.is_dir():
        pytest.skip(f"real image set {path} not present (expected in ../shared/data beside the project)")
    return load_image_set(path)


@pytest.fixture(scope="module", params=sorted(PROFILES))
def profile(request) -> str:
    return request.param


@pytest.fixture(scope="module")
def robosub_score(model_dir, shared_data, profile):
    s = _set_or_skip(shared_data / "robosub_transdec")
    picked = s.images[91:135] + s.images[::61]
    results = run_frames(replace(s, images=picked), _config(profile), progress=False)
    return score_frames(results, min_gap=8)


def test_pool_frames_objects_found_and_on_labelled_boxes(robosub_score, profile):
    s, r = robosub_score, PROFILES[profile][1]
    print(
        f"\nrobosub ({profile}) {s.images} frames: recall@0.3 {s.recall[0.3]:.2f} @0.5 {s.recall[0.5]:.2f}, "
        f"{s.objects_per_image:.2f} objects/image, {100 * s.on_box:.0f} % on a labelled box, "
        f"re-ID AUC {s.reid_auc} {s.reid_pairs}, >= 8 frames {s.reid_auc_gap} {s.reid_pairs_gap}"
    )
    assert s.recall[0.3] >= r.recall_03_min
    assert s.recall[0.5] >= r.recall_05_min
    assert s.on_box >= r.on_box_min
    assert r.objects_per_image[0] <= s.objects_per_image <= r.objects_per_image[1]


def test_pool_frames_reidentification(robosub_score, profile):
    s, r = robosub_score, PROFILES[profile][1]
    assert s.reid_pairs[0] >= 5 and s.reid_auc is not None
    assert s.reid_auc >= r.reid_auc_min
    assert s.reid_auc_gap is not None and s.reid_auc_gap >= r.reid_auc_gap_min


def test_suim_photos_mask_iou(model_dir, shared_data, profile):
    s = _set_or_skip(shared_data / "suim_sample")
    score = score_frames(run_frames(s, _config(profile), progress=False))
    print(f"\nSUIM ({profile}): mask IoU mean {score.mask_iou_mean:.2f}, {100 * score.mask_found[0.3]:.0f} % >= 0.3")
    assert score.mask_iou_mean >= PROFILES[profile][1].suim_mask_iou_min
