"""The mask filters of discovery, on hand-made masks and cuts (no model): frame-spanning bands and weak cuts."""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from onboard.config import OasisConfig
from onboard.perception import discovery
from onboard.perception.backbone import PatchFeatures
from onboard.perception.discovery import ObjectDiscoverer, spans_frame
from onboard.perception.maskcut import PatchCut


def _mask(h: int, w: int, rows: slice, cols: slice) -> np.ndarray:
    m = np.zeros((h, w), bool)
    m[rows, cols] = True
    return m


def test_a_band_across_the_frame_spans_it_and_an_object_does_not():
    h, w = 48, 64
    band = _mask(h, w, slice(20, 28), slice(0, 64))  # 64 of 64 columns
    assert spans_frame(band, 0.75)
    wide = _mask(h, w, slice(20, 28), slice(4, 53))  # 49 columns > 0.75 * 64 = 48
    assert spans_frame(wide, 0.75)
    just = _mask(h, w, slice(20, 28), slice(4, 52))  # 48 columns: not more than 48
    assert not spans_frame(just, 0.75)
    tall = _mask(h, w, slice(2, 40), slice(30, 34))  # 38 rows > 0.75 * 48 = 36
    assert spans_frame(tall, 0.75)
    obj = _mask(h, w, slice(10, 30), slice(10, 40))
    assert not spans_frame(obj, 0.75)
    assert not spans_frame(band, 1.0)  # 1 = off
    assert not spans_frame(np.zeros((h, w), bool), 0.5)


class _Backbone:
    """Just what ``ObjectDiscoverer._cut`` reads of a backbone."""

    patch = 14
    has_saliency = False


def _cut_with(monkeypatch, cuts: list[PatchCut], **perception) -> tuple[list[np.ndarray], dict[str, int]]:
    """Run the discoverer's filter chain on the given patch cuts (maskcut replaced by a stub that offers them)."""
    cfg = OasisConfig().perception
    cfg = dataclasses.replace(cfg, **perception)
    rows, cols = cuts[0].mask.shape

    def fake_maskcut(feats, grid, params, saliency, accept):
        return [c for c in cuts if accept(c)]

    monkeypatch.setattr(discovery, "maskcut", fake_maskcut)
    det = ObjectDiscoverer.__new__(ObjectDiscoverer)
    det.cfg, det.backbone, det.use_saliency, det.params = cfg, _Backbone(), False, None
    feats = PatchFeatures(
        tokens=np.ones((rows * cols, 4), np.float32),
        keys=None,
        cls=np.ones(4, np.float32),
        norms=None,
        saliency=None,
        grid=(rows, cols),
        input_size=(cols * 14, rows * 14),
        image_size=(cols * 14, rows * 14),
        forward_s=0.0,
    )
    timing = discovery.DiscoveryTiming()
    kept, _, _ = det._cut(feats, np.zeros((rows * 14, cols * 14, 3), np.uint8), timing)
    return kept, timing.rejected


def _pc(mask: np.ndarray, eigenvalue: float) -> PatchCut:
    return PatchCut(
        mask=mask,
        fiedler=mask.astype(float),
        seed=(0, 0),
        eigenvalue=eigenvalue,
        cut=0,
        saliency=math.nan,
        reversed=False,
    )


def test_weak_cuts_and_bands_are_rejected_and_a_separated_object_kept(monkeypatch):
    rows, cols = 24, 32
    obj = _pc(_mask(rows, cols, slice(8, 12), slice(10, 14)), 0.6)
    weak = _pc(_mask(rows, cols, slice(16, 20), slice(20, 24)), 0.1)  # below min_eigenvalue 0.25
    band = _pc(_mask(rows, cols, slice(2, 5), slice(1, 31)), 0.6)  # 30 of 32 patch columns
    kept, rejected = _cut_with(monkeypatch, [obj, weak, band], min_eigenvalue=0.25, max_span_fraction=0.75)
    assert len(kept) == 1 and kept[0][8 * 14 + 7, 10 * 14 + 7]
    assert rejected == {"no_cluster": 1, "spans_frame": 1}
    kept, rejected = _cut_with(monkeypatch, [obj, weak, band], min_eigenvalue=0.05, max_span_fraction=1.0)
    assert len(kept) == 3 and not rejected


def test_a_rare_patch_proposal_skips_the_eigenvalue_test_but_not_the_others(monkeypatch):
    """A proposal's 'eigenvalue' is its rarity score, not a cut's: the no-cluster test does not apply."""
    rows, cols = 24, 32
    rare = dataclasses.replace(_pc(_mask(rows, cols, slice(8, 10), slice(10, 12)), 0.1), source="rare")
    rare_band = dataclasses.replace(_pc(_mask(rows, cols, slice(2, 4), slice(1, 31)), 0.9), source="rare")
    weak_cut = _pc(_mask(rows, cols, slice(16, 20), slice(20, 24)), 0.1)
    kept, rejected = _cut_with(
        monkeypatch, [rare, rare_band, weak_cut], min_eigenvalue=0.25, max_span_fraction=0.75, refine_masks=False
    )
    assert len(kept) == 1 and kept[0][8 * 14 + 7, 10 * 14 + 7]
    assert rejected == {"no_cluster": 1, "spans_frame": 1}
