"""Object discovery in one camera frame: DINO patch features -> MaskCut -> masks -> embeddings.

``ObjectDiscoverer(config).discover(image_bgr)`` returns :class:`DiscoveredObject` s in pixels of the
image as given (distorted, as captured; x right, y down). Steps:

1. Backbone forward at ``perception.input_width x input_height`` (patch grid rows x cols).
2. DINOv2 high-norm artefact tokens flagged and in-painted (:mod:`onboard.perception.artefacts`).
3. Iterated MaskCut on ``perception.features`` (tokens or keys), saliency prior when the model has it.
4. Each component upsampled to the image (bilinear on the patch mask, threshold 0.5) and filtered:
   eigenvalue of the cut below ``min_eigenvalue`` (no cluster in the graph: the Fiedler vector of a
   nearly complete graph is noise; such masks were the false positives on tiled pool floors); area
   below ``min_area_fraction`` or above ``max_area_fraction`` of the image; a bounding box spanning more
   than ``max_span_fraction`` of the image width or height (a band of floor or wall); touching the image border
   with more than ``border_fraction`` of its area within one patch of it (``drop_border_masks``);
   IoU with an accepted mask above ``duplicate_iou``; mean saliency below ``min_saliency``.
   Rejected components are still removed from the graph before the next cut. With
   ``rare_patch_neighbours`` > 0, rare-patch proposals (:func:`onboard.perception.maskcut.rare_patch_proposals`)
   follow the cuts through the same filters, except the eigenvalue test (they are not cuts).
   ``affinity_tau_quantile`` > 0 raises tau per frame to that quantile of the frame's patch cosines
   (:func:`onboard.perception.maskcut.maskcut`), so a frame of look-alike patches (open water, a
   tiled floor) still has a sparse graph and its eigenvalue test means the same in every frame.
4b. With ``refine_masks``: each kept mask is refined at pixel level by a colour graph cut in a window
   around it (:mod:`onboard.perception.refine`, MaskCut's CRF step); a refined mask lying more than
   ``duplicate_cover`` in earlier objects is a part of one of them and is dropped. With
   ``min_colour_contrast`` > 0, a mask whose mean colour is that close to its surroundings' is
   dropped (a patch of water or floor has no colour of its own; lightness counts with weight
   ``colour_contrast_lightness``). With ``min_feature_contrast`` > 0, a mask whose mean DINO token is
   that close (1 - cosine) to the ring around it is dropped (:func:`feature_contrast`: the same stuff
   as its surroundings). Both are what lets the adaptive tau's extra cuts through on real water.
5. Embedding of each kept object (``perception.embedding``: pa, umap or crop).

Score in [0, 1]: the cut's eigenvalue (how separated the component is from the rest of the graph,
1 = disconnected), averaged with the mask's mean saliency when the model has a saliency output.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field
from typing import Any

import cv2
import numpy as np

from onboard.perception import artefacts, embeddings, refine
from onboard.perception.backbone import DinoBackbone, PatchFeatures
from onboard.perception.maskcut import MaskCutParams, PatchCut, l2_normalise, maskcut
from onboard.perception.threads import single_threaded_blas

log = logging.getLogger("oasis.perception.discovery")


@dataclass
class DiscoveredObject:
    """One object in image pixels (u right, v down)."""

    mask: np.ndarray  # bool [height, width]
    patch_mask: np.ndarray  # bool [rows, cols] on the backbone's patch grid
    centroid: tuple[float, float]  # (u, v) mask centroid, px
    bbox: tuple[int, int, int, int]  # (x, y, width, height), px
    area_px: int
    score: float
    saliency: float  # mean saliency in the mask, NaN without a saliency model
    embedding: np.ndarray  # float32 [rows, D], each row L2-normalised
    embedding_kind: str  # "pa", "umap" or "crop"


@dataclass
class DiscoveryTiming:
    """Seconds spent per stage on the last frame."""

    forward_s: float = 0.0  # preprocessing + model forward
    ncut_s: float = 0.0  # artefact handling + MaskCut + upsampling + filters
    embed_s: float = 0.0
    total_s: float = 0.0
    cuts: int = 0
    artefacts: int = 0
    rejected: dict[str, int] = field(default_factory=dict)
    # with ObjectDiscoverer.record_candidates: every cut's (pixel mask, reason or "kept", eigenvalue)
    candidates: list[tuple[np.ndarray, str, float]] = field(default_factory=list)


def upsample_mask(patch_mask: np.ndarray, image_size: tuple[int, int]) -> np.ndarray:
    """Bilinear upsampling of a patch-grid mask to (width, height) pixels, thresholded at 0.5."""
    w, h = image_size
    up = cv2.resize(patch_mask.astype(np.float32), (w, h), interpolation=cv2.INTER_LINEAR)
    return up >= 0.5


def mask_iou(a: np.ndarray, b: np.ndarray) -> float:
    inter = np.count_nonzero(a & b)
    union = np.count_nonzero(a | b)
    return inter / union if union else 0.0


def mask_geometry(mask: np.ndarray) -> tuple[tuple[float, float], tuple[int, int, int, int], int]:
    """(centroid (u, v), bbox (x, y, w, h), area) of a non-empty boolean mask."""
    ys, xs = np.nonzero(mask)
    x0, x1, y0, y1 = int(xs.min()), int(xs.max()), int(ys.min()), int(ys.max())
    return (float(xs.mean()), float(ys.mean())), (x0, y0, x1 - x0 + 1, y1 - y0 + 1), int(xs.size)


def touches_border(mask: np.ndarray, ring_px: int = 0, max_fraction: float = 0.0) -> bool:
    """Whether the mask reaches the image border. With ``ring_px`` > 0: whether more than
    ``max_fraction`` of its pixels lie within ``ring_px`` of the border (a cut-off object has much of
    its area there; a whole object whose mask leaks to the edge along a thin strip has little)."""
    if not (mask[0].any() or mask[-1].any() or mask[:, 0].any() or mask[:, -1].any()):
        return False
    if ring_px <= 0:
        return True
    inner = mask[ring_px:-ring_px, ring_px:-ring_px]
    total = np.count_nonzero(mask)
    return bool((total - np.count_nonzero(inner)) > max_fraction * total)


def spans_frame(mask: np.ndarray, max_fraction: float) -> bool:
    """Whether the mask's bounding box spans more than ``max_fraction`` of the image width or height
    (a band across the frame: floor/wall boundary, far wall). ``max_fraction >= 1`` never drops."""
    if max_fraction >= 1.0:
        return False
    rows = np.flatnonzero(mask.any(axis=1))
    cols = np.flatnonzero(mask.any(axis=0))
    if rows.size == 0:
        return False
    h, w = mask.shape
    return (cols[-1] - cols[0] + 1) > max_fraction * w or (rows[-1] - rows[0] + 1) > max_fraction * h


def feature_contrast(unit_tokens: np.ndarray, grid: tuple[int, int], mask: np.ndarray, patch_px: float) -> float:
    """How unlike its surroundings a mask is in DINO features: 1 - cosine between the mean
    L2-normalised token under the mask and under the ring one patch wide around it (each token
    weighted by the share of its patch the mask or ring covers). 0 = the same stuff as around it (a
    piece of water or floor the cut split off), up to 2. ``unit_tokens`` [rows*cols, D] normalised,
    ``mask`` bool [h, w] image pixels."""
    rows, cols = grid
    k = max(3, int(np.ceil(patch_px)) | 1)
    m8 = mask.astype(np.uint8)
    ring = cv2.dilate(m8, np.ones((k, k), np.uint8)) & ~mask
    inside = cv2.resize(m8.astype(np.float32), (cols, rows), interpolation=cv2.INTER_AREA).reshape(-1)
    around = cv2.resize(ring.astype(np.float32), (cols, rows), interpolation=cv2.INTER_AREA).reshape(-1)
    if inside.sum() <= 0 or around.sum() <= 0:
        return 0.0
    a = inside @ unit_tokens
    b = around @ unit_tokens
    return float(1.0 - a @ b / max(float(np.linalg.norm(a) * np.linalg.norm(b)), 1e-12))


class ObjectDiscoverer:
    """MaskCut object discovery with per-object embeddings, configured by ``[perception]``."""

    record_candidates: bool = False  # diagnostics: keep every cut's mask and verdict (the real-imagery bench)

    def __init__(self, config: Any, backbone: DinoBackbone | None = None) -> None:
        cfg = getattr(config, "perception", config)  # an OasisConfig or its PerceptionConfig
        self.cfg = cfg
        self.backbone = backbone or DinoBackbone.from_config(cfg)
        self.params = MaskCutParams(
            tau=cfg.affinity_tau,
            max_objects=cfg.max_objects,
            max_cuts=max(cfg.max_cuts, cfg.max_objects),
            tau_quantile=cfg.affinity_tau_quantile,
            rare_neighbours=cfg.rare_patch_neighbours,
            rare_z=cfg.rare_patch_z,
            max_proposals=cfg.max_rare_proposals,
            rare_fallback=cfg.rare_patch_fallback,
        )
        self.use_saliency = bool(cfg.saliency_prior and self.backbone.has_saliency)
        if cfg.saliency_prior and not self.backbone.has_saliency:
            log.info("model %s has no saliency output: saliency prior off", self.backbone.path.name)
        if cfg.min_saliency > 0 and not self.backbone.has_saliency:
            log.warning(
                "perception.min_saliency is set but %s has no saliency output: ignored", self.backbone.path.name
            )
        if cfg.embedding == "umap" and not embeddings.umap_available():
            raise RuntimeError(
                "perception.embedding = 'umap' needs the optional umap-learn package (pip install 'oasis-slam[umap]')"
            )
        self.timing = DiscoveryTiming()

    def warm_up(self) -> None:
        """One forward pass (and the UMAP JIT when configured) so the first frame is not slow."""
        self.discover(np.zeros((self.backbone.input_size[1], self.backbone.input_size[0], 3), np.uint8))
        if self.cfg.embedding == "umap":
            embeddings.warm_up_umap(self.backbone.dim, self.cfg.umap_random_state)

    def discover(self, image_bgr: np.ndarray, feats: PatchFeatures | None = None) -> list[DiscoveredObject]:
        """The objects in a BGR uint8 image (any size). ``feats``: this image's backbone features when
        they were computed beforehand (:mod:`onboard.perception.overlap`); its forward time is then the
        one recorded in them."""
        t0 = time.perf_counter()
        timing = DiscoveryTiming()
        if feats is None:
            feats = self.backbone.encode(image_bgr)
            t1 = time.perf_counter()
            timing.forward_s = t1 - t0
        else:
            t1 = time.perf_counter()
            timing.forward_s = feats.forward_s
        with single_threaded_blas():
            kept, cuts, tokens = self._cut(feats, image_bgr, timing)
            t2 = time.perf_counter()
            timing.ncut_s = t2 - t1
            objects = [self._object(image_bgr, tokens, pc, mask) for pc, mask in zip(cuts, kept)]
        t3 = time.perf_counter()
        timing.embed_s = t3 - t2
        timing.total_s = timing.forward_s + (t3 - t1)  # t3 - t0 when the forward ran here
        self.timing = timing
        return objects

    def features_for_cut(self, feats: PatchFeatures) -> tuple[np.ndarray, np.ndarray, int]:
        """(cut features, embedding tokens, number of artefact tokens), artefacts in-painted in both."""
        bad = (
            artefacts.high_norm_tokens(feats.norms, self.cfg.artefact_z)
            if feats.norms is not None
            else np.zeros(feats.tokens.shape[0], bool)
        )
        tokens = artefacts.inpaint_tokens(feats.tokens, feats.grid, bad) if bad.any() else feats.tokens
        if self.cfg.features == "keys" and feats.keys is not None:
            cut_feats = artefacts.inpaint_tokens(feats.keys, feats.grid, bad) if bad.any() else feats.keys
        else:
            cut_feats = tokens
        if self.cfg.centre_features:
            # DINOv2 tokens (and keys, through the key bias) share a large common component: raw
            # cosines of one frame sit around 0.9 and nearly every pair would exceed tau
            cut_feats = cut_feats - cut_feats.mean(axis=0, keepdims=True)
        return cut_feats, tokens, int(bad.sum())

    def _cut(
        self, feats: PatchFeatures, image_bgr: np.ndarray, timing: DiscoveryTiming
    ) -> tuple[list[np.ndarray], list[PatchCut], np.ndarray]:
        cut_feats, tokens, timing.artefacts = self.features_for_cut(feats)
        cfg = self.cfg
        height, width = image_bgr.shape[:2]
        area = float(width * height)
        kept_masks: list[np.ndarray] = []
        rejected = timing.rejected
        n_cuts = 0
        # the ring is one patch wide in image pixels
        patch_px = self.backbone.patch * max(width / feats.input_size[0], height / feats.input_size[1])
        ring = int(np.ceil(patch_px))

        lab: np.ndarray | None = None  # CIE Lab of the image, computed on first use
        unit_tokens: np.ndarray | None = None  # L2-normalised tokens, on first use

        def accept(pc: PatchCut) -> bool:
            nonlocal n_cuts, lab, unit_tokens
            n_cuts += 1
            mask = upsample_mask(pc.mask, (width, height))
            n = np.count_nonzero(mask)
            reason = None
            if pc.source == "ncut" and pc.eigenvalue < cfg.min_eigenvalue:
                reason = "no_cluster"
            elif n == 0 or n < cfg.min_area_fraction * area:
                reason = "small"
            elif n > cfg.max_area_fraction * area:
                reason = "large"
            elif spans_frame(mask, cfg.max_span_fraction):
                reason = "spans_frame"
            elif cfg.drop_border_masks and touches_border(mask, ring, cfg.border_fraction):
                reason = "border"
            elif cfg.min_saliency > 0 and self.use_saliency and not pc.saliency >= cfg.min_saliency:
                reason = "not_salient"
            elif any(mask_iou(mask, m) > cfg.duplicate_iou for m in kept_masks):
                reason = "duplicate"
            if reason:
                rejected[reason] = rejected.get(reason, 0) + 1
                if self.record_candidates:
                    timing.candidates.append((mask, reason, pc.eigenvalue))
                return False
            if cfg.refine_masks:
                mask = refine.refine_mask(image_bgr, mask, patch_px, iterations=cfg.refine_iterations)
                if kept_masks and np.count_nonzero(mask & np.logical_or.reduce(kept_masks)) > (
                    cfg.duplicate_cover * np.count_nonzero(mask)
                ):
                    reason = "duplicate"  # the refined pixels are mostly an earlier object's (a part of it)
            if reason is None and cfg.min_colour_contrast > 0:
                if lab is None:
                    lab = cv2.cvtColor(image_bgr, cv2.COLOR_BGR2LAB)
                if refine.colour_contrast(lab, mask, patch_px, cfg.colour_contrast_lightness) < cfg.min_colour_contrast:
                    reason = "low_contrast"
            if reason is None and cfg.min_feature_contrast > 0:
                if unit_tokens is None:
                    unit_tokens = l2_normalise(tokens.astype(np.float32))
                if feature_contrast(unit_tokens, feats.grid, mask, patch_px) < cfg.min_feature_contrast:
                    reason = "like_surroundings"
            if self.record_candidates:
                timing.candidates.append((mask, reason or "kept", pc.eigenvalue))
            if reason:
                rejected[reason] = rejected.get(reason, 0) + 1
                return False
            kept_masks.append(mask)
            return True

        cuts = maskcut(cut_feats, feats.grid, self.params, feats.saliency if self.use_saliency else None, accept)
        timing.cuts = n_cuts
        return kept_masks, cuts, tokens

    def _object(self, image_bgr: np.ndarray, tokens: np.ndarray, pc: PatchCut, mask: np.ndarray) -> DiscoveredObject:
        centroid, bbox, area = mask_geometry(mask)
        kind = self.cfg.embedding
        if kind == "umap":
            emb = embeddings.umap_embedding(tokens, pc.mask, random_state=self.cfg.umap_random_state)
        elif kind == "crop":
            emb = embeddings.crop_embedding(
                self.backbone, image_bgr, mask, bbox, size=self.cfg.crop_size, margin=self.cfg.crop_margin
            )
        else:
            emb = embeddings.patch_average(tokens, pc.mask)
        eig = float(np.clip(pc.eigenvalue, 0.0, 1.0))
        score = 0.5 * (eig + pc.saliency) if np.isfinite(pc.saliency) else eig
        return DiscoveredObject(
            mask=mask,
            patch_mask=pc.mask,
            centroid=centroid,
            bbox=bbox,
            area_px=area,
            score=float(np.clip(score, 0.0, 1.0)),
            saliency=pc.saliency,
            embedding=emb,
            embedding_kind=kind,
        )
