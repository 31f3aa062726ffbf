"""Discovery and re-identification on simulator frames with ground-truth masks (onboard/harness/sim).

Frames of the run1 pool scenario (Table I's 12 objects on a tiled floor, 2 laps on offset paths, so lap 2
sees the objects from other viewpoints), one every 4.6 s over the whole dive, go through the simulator's own message
path (camera/image JPEG + sim/truth_masks RLE, onboard/harness/sim/messages.py) and the PerceptionComponent in a
LockstepPipeline, exactly as an offline evaluation of a recording does. Evaluated objects: ground truth of at least
1500 px not touching the image border (border masks are dropped by design).

Thresholds: median IoU >= 0.4 and >= 40 % found at IoU >= 0.5 (measured 2026-12-12: 0.46, 48 %). Re-identification:
PA (the mean token under the mask) ROC AUC >= 0.6 and the crop re-encoding >= 0.8 (chance is 0.5). Measured
2026-12-20: this sample (38 frames, 15 same-object pairs) PA 0.65, crop 0.91; frames every 4 s (43 frames, 17-18
pairs) PA 0.71 with the current camera model and 0.74 with the previous one. So PA separates the pool's objects
across views only weakly (the earlier 20-frame sample, 4-6 same-object pairs, had measured 0.98 and then 0.64: too
few pairs to gate on). The pool
is harder than the synthetic sand: the regular tiles make the DINOv2 patch graph nearly complete (what the
min_eigenvalue filter guards against), and the thin pipe and see-through mesh cages are cut together with the tiles
behind them or leak to the image border.
"""

from __future__ import annotations

import numpy as np
import pytest

from onboard.bus.masks import rle_decode
from onboard.config import OasisConfig
from onboard.perception import embeddings, quality
from onboard.perception.component import PerceptionComponent, decode_image
from onboard.runtime import LockstepPipeline

FRAME_PERIOD_S = 4.6  # one frame every 4.6 s of the dive, both laps
MIN_AREA_PX = 1500

pytestmark = pytest.mark.slow(seconds=60)  # renders ~38 simulator frames (about 20 s) and runs the model on them


@pytest.fixture(scope="module")
def sim_messages():
    """[(stamp_ns, CompressedImage, truth ObjectObservations)] of run1 frames in both laps."""
    try:
        from onboard.harness.sim import messages as sm
        from onboard.harness.sim.camera import encode_jpeg
        from onboard.harness.sim.core import Simulation
        from onboard.harness.sim.scenario import load_scenario
    except ImportError as exc:
        pytest.skip(f"simulator (onboard/harness/sim) not usable here: {exc}")
    sc = load_scenario("run1")
    sim = Simulation(sc)
    out = []
    for k, t in enumerate(np.arange(FRAME_PERIOD_S, sim.duration_s - 1.0, FRAME_PERIOD_S)):
        frame = sim.render_frame(float(t), k)
        visible = sim.visible_objects(float(t), frame)
        s = sim.stamp_ns(float(t))
        out.append(
            (
                s,
                sm.compressed_image(s, encode_jpeg(frame.bgr, sc.camera.jpeg_quality)),
                sm.truth_masks(s, sim.camera.model.width, sim.camera.model.height, visible),
            )
        )
    return out


@pytest.fixture(scope="module")
def sim_results(sim_messages, default_discoverer):
    """{stamp: (discovered ObjectObservations, truth ObjectObservations)} via the LockstepPipeline."""
    cfg = OasisConfig()
    cfg.perception.rate_hz = 10.0
    comp = PerceptionComponent(cfg, discoverer=default_discoverer)
    found = {}
    pipe = LockstepPipeline([comp], tick_hz=0)
    pipe.taps.append(lambda s, t, m: found.__setitem__(t, m) if s == "perception/objects" else None)
    pipe.run([("camera/image", s, img) for s, img, _ in sim_messages])
    truth = {s: tm for s, _, tm in sim_messages}
    assert set(found) == set(truth)
    return {s: (found[s], truth[s]) for s in truth}


def _masks(obs):
    return [rle_decode(o.mask_rle, o.mask_height, o.mask_width) for o in obs.objects]


def _evaluable(mask):
    return mask.sum() >= MIN_AREA_PX and not (mask[0].any() or mask[-1].any() or mask[:, 0].any() or mask[:, -1].any())


def test_sim_median_iou_per_class(sim_results):
    per_class: dict[str, list[float]] = {}
    for found, truth in sim_results.values():
        masks = _masks(found)
        for o, m in zip(truth.objects, _masks(truth)):
            if _evaluable(m):
                per_class.setdefault(o.class_name, []).append(max((quality.iou(m, f) for f in masks), default=0.0))
    allv = [v for vs in per_class.values() for v in vs]
    print(
        f"\nsimulator run1, {len(sim_results)} frames, {len(allv)} evaluated objects: median IoU per class "
        f"{ {k: (round(float(np.median(v)), 2), len(v)) for k, v in sorted(per_class.items())} }, "
        f"overall {np.median(allv):.2f}, found (IoU >= 0.5) {np.mean(np.array(allv) >= 0.5):.0%}"
    )
    assert len(per_class) >= 4 and len(allv) >= 12
    assert float(np.median(allv)) >= 0.4
    assert float(np.mean(np.array(allv) >= 0.5)) >= 0.4


def test_sim_reidentification_across_views(sim_results, sim_messages, default_discoverer):
    images = {s: img for s, img, _ in sim_messages}
    embs, crops, ids, frames = [], [], [], []
    for fi, (stamp, (found, truth)) in enumerate(sim_results.items()):
        masks = _masks(found)
        image = None
        for o, m in zip(truth.objects, _masks(truth)):
            if not _evaluable(m) or not masks:
                continue
            scores = [quality.iou(m, f) for f in masks]
            j = int(np.argmax(scores))
            if scores[j] >= 0.3:
                ob = found.objects[j]
                embs.append(np.asarray(ob.embedding, np.float32))
                if image is None:
                    image = decode_image(images[stamp])
                bbox = (ob.bbox_x, ob.bbox_y, ob.bbox_width, ob.bbox_height)
                crops.append(embeddings.crop_embedding(default_discoverer.backbone, image, masks[j], bbox))
                ids.append(o.truth_id)
                frames.append(fi)
    same, diff = quality.pair_scores(embs, ids, frames)
    if not same or not diff:
        pytest.fail(f"too few re-sightings to measure re-identification ({len(embs)} matched objects)")
    auc = quality.roc_auc(same, diff)
    same_c, diff_c = quality.pair_scores(crops, ids, frames)
    auc_c = quality.roc_auc(same_c, diff_c)
    print(
        f"\nsimulator re-identification: PA ROC AUC {auc:.3f} (same {np.mean(same):.3f}, {len(same)} pairs; "
        f"different {np.mean(diff):.3f}, {len(diff)} pairs; {len(set(ids))} identities); crop re-encoding "
        f"ROC AUC {auc_c:.3f} (same {np.mean(same_c):.3f}, different {np.mean(diff_c):.3f})"
    )
    assert len(same) >= 8, f"only {len(same)} same-object pairs: too few to measure re-identification"
    assert np.mean(same) > np.mean(diff)
    assert auc >= 0.6
    assert auc_c >= 0.8
