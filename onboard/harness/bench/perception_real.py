"""``oasis bench perception --dataset DIR``: discovery and re-identification on a labelled real image set.

Each image of the set (:mod:`onboard.harness.realdata`: COCO boxes with optional masks and track ids,
or SUIM colour-coded masks) is sent as a JPEG ``camera/image`` message through the onboard
:class:`~onboard.perception.component.PerceptionComponent` (the configuration as given, default
unless ``--config``/``--set``), and its ``perception/objects`` output (RLE masks, embeddings) is
scored against the labels:

- **recall at box IoU t** (t = 0.3, 0.5): share of labelled objects matched one-to-one (greedy, best
  IoU first) by a discovered object whose bounding box has IoU >= t with the label's box;
- **objects per image**, and the **share on a labelled box**: discovered objects whose box has IoU
  >= 0.3 with some labelled box (labels can be incomplete: an unmatched object is not necessarily
  false, the recall is the sound figure);
- **mask IoU** (sets with masks): per labelled object the IoU of the best-overlapping discovered
  mask (0 when none), mean and share >= 0.3 / 0.5;
- **re-identification ROC AUC** (sets with track ids): discovered objects matched to a labelled box
  at IoU >= 0.3 take its track id; cosine similarity of their embeddings over pairs from different
  frames, same track = positive, different track = negative (:func:`onboard.perception.quality.roc_auc`);
  and over pairs at least ``--min-gap`` frames apart (frame numbers of the source video; images of
  different clips count as far apart);
- **timing**: wall-clock and process CPU seconds per frame (decode + discovery, all threads), median;
  and the CPU of the discoverer's cut stage alone (artefacts + MaskCut + filters + refinement, single
  threaded), median, which a cached backbone does not change.

``--clips 1,5,8`` scores only those sequences (clip ids) of the set, so that parameters chosen on some
clips can be reported on the others. ``--diagnose`` records every cut's box and verdict and sorts each
labelled object into one cause (:func:`miss_causes`), per clip: found; a cut matching its box at IoU >=
0.3 rejected by a filter (by the filter's name); a kept cut matching it but matched one-to-one to
another label (``taken``); a cut covering the box but too large (``merged`` when
it also covers another labelled box, else ``too_large``); a cut inside the box but too small; no cut
there, with the frame's cut budget used up (``no_cut_budget``) or not (``no_cut``).

Backbone outputs of whole frames can be cached on disk (``--cache DIR``, keyed by the image content,
model file and input size) so that experiments with discovery settings do not re-run the network;
the forward timing is then meaningless and is reported as cached.
"""

from __future__ import annotations

import argparse
import hashlib
import os
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from onboard.bus.masks import rle_decode
from onboard.harness.eval import results_doc
from onboard.harness.eval.progress import Progress
from onboard.harness.realdata import DatasetError, ImageSet, LabelledImage, load_image_set
from onboard.harness.sim.messages import compressed_image
from onboard.perception import quality
from onboard.perception.backbone import DinoBackbone, PatchFeatures
from onboard.perception.component import IMAGE_STREAM, PerceptionComponent
from onboard.perception.discovery import ObjectDiscoverer

SECTION = "perception-real"
BOX_IOUS = (0.3, 0.5)
ON_BOX_IOU = 0.3
REID_IOU = 0.3


def box_iou(a: tuple[float, float, float, float], b: tuple[float, float, float, float]) -> float:
    """IoU of two (x, y, width, height) boxes in pixels."""
    ax1, ay1, bx1, by1 = a[0] + a[2], a[1] + a[3], b[0] + b[2], b[1] + b[3]
    iw = max(0.0, min(ax1, bx1) - max(a[0], b[0]))
    ih = max(0.0, min(ay1, by1) - max(a[1], b[1]))
    inter = iw * ih
    union = a[2] * a[3] + b[2] * b[3] - inter
    return inter / union if union > 0 else 0.0


def greedy_match(
    truth: list[tuple[float, float, float, float]], found: list[tuple[float, float, float, float]], min_iou: float
) -> dict[int, int]:
    """One-to-one matches {truth index: found index} with box IoU >= ``min_iou``, best IoU first."""
    pairs = sorted(((box_iou(t, f), i, j) for i, t in enumerate(truth) for j, f in enumerate(found)), reverse=True)
    used_t: set[int] = set()
    used_f: set[int] = set()
    out: dict[int, int] = {}
    for iou, i, j in pairs:
        if iou < min_iou:
            break
        if i not in used_t and j not in used_f:
            out[i] = j
            used_t.add(i)
            used_f.add(j)
    return out


@dataclass
class FoundObject:
    """A discovered object as the component published it."""

    bbox: tuple[float, float, float, float]
    mask: np.ndarray
    embedding: np.ndarray  # [rows, D]


Box = tuple[float, float, float, float]


@dataclass(frozen=True)
class Candidate:
    """One cut of a frame (``--diagnose``): its mask's box (x, y, w, h) px, verdict ("kept" or the
    filter that rejected it) and eigenvalue."""

    bbox: Box
    verdict: str
    eigenvalue: float


@dataclass
class FrameResult:
    image: LabelledImage
    found: list[FoundObject]
    wall_s: float
    cpu_s: float
    rejected: dict[str, int] = field(default_factory=dict)  # discovery's rejected cuts by reason
    ncut_cpu_s: float = float("nan")  # CPU of the discoverer's cut stage
    candidates: list[Candidate] = field(default_factory=list)  # with diagnose: every cut
    budget_used: bool = False  # the frame used all its cuts or found max_objects


@dataclass
class RealImageryScore:
    """The bench's figures over one set (see the module docstring)."""

    images: int
    labelled: int
    discovered: int
    recall: dict[float, float]
    on_box: float
    mask_iou_mean: float | None = None
    mask_found: dict[float, float] = field(default_factory=dict)
    reid_auc: float | None = None
    reid_pairs: tuple[int, int] = (0, 0)
    reid_auc_gap: float | None = None
    reid_pairs_gap: tuple[int, int] = (0, 0)
    min_gap: int = 10
    wall_ms: float = float("nan")
    cpu_ms: float = float("nan")
    ncut_cpu_ms: float = float("nan")

    @property
    def objects_per_image(self) -> float:
        return self.discovered / max(1, self.images)


def _auc(same: list[float], diff: list[float]) -> float | None:
    return quality.roc_auc(same, diff) if same and diff else None


def score_frames(results: list[FrameResult], min_gap: int = 10) -> RealImageryScore:
    """Score discovered objects against the labels (see the module docstring)."""
    labelled = sum(len(r.image.objects) for r in results)
    discovered = sum(len(r.found) for r in results)
    hits = {t: 0 for t in BOX_IOUS}
    on_box = 0
    mask_best: list[float] = []
    reid: list[tuple[np.ndarray, int, int, int]] = []  # embedding, track, sequence, frame
    for r in results:
        truth = [o.bbox for o in r.image.objects]
        found = [f.bbox for f in r.found]
        for t in BOX_IOUS:
            hits[t] += len(greedy_match(truth, found, t))
        on_box += sum(1 for f in found if any(box_iou(f, b) >= ON_BOX_IOU for b in truth))
        for o in r.image.objects:
            if o.mask is not None:
                mask_best.append(
                    max((quality.iou(o.mask, f.mask) for f in r.found if f.mask.shape == o.mask.shape), default=0.0)
                )
        for i, j in greedy_match(truth, found, REID_IOU).items():
            track = r.image.objects[i].track_id
            if track is not None:
                reid.append((r.found[j].embedding, track, r.image.sequence, r.image.frame))
    score = RealImageryScore(
        images=len(results),
        labelled=labelled,
        discovered=discovered,
        recall={t: hits[t] / max(1, labelled) for t in BOX_IOUS},
        on_box=on_box / discovered if discovered else float("nan"),
        min_gap=min_gap,
    )
    if mask_best:
        score.mask_iou_mean = float(np.mean(mask_best))
        score.mask_found = {t: float(np.mean(np.asarray(mask_best) >= t)) for t in BOX_IOUS}
    if reid:
        same, diff, same_g, diff_g = reid_pairs(reid, min_gap)
        score.reid_auc, score.reid_pairs = _auc(same, diff), (len(same), len(diff))
        score.reid_auc_gap, score.reid_pairs_gap = _auc(same_g, diff_g), (len(same_g), len(diff_g))
    if results:
        score.wall_ms = 1e3 * float(np.median([r.wall_s for r in results]))
        score.cpu_ms = 1e3 * float(np.median([r.cpu_s for r in results]))
        score.ncut_cpu_ms = 1e3 * float(np.median([r.ncut_cpu_s for r in results]))
    return score


MISS_CAUSE_ORDER = ("found", "taken", "rejected:*", "merged", "too_large", "too_small", "no_cut_budget", "no_cut")


def _cover(inner: Box, outer: Box) -> float:
    """Share of box ``inner``'s area inside box ``outer``."""
    iw = max(0.0, min(inner[0] + inner[2], outer[0] + outer[2]) - max(inner[0], outer[0]))
    ih = max(0.0, min(inner[1] + inner[3], outer[1] + outer[3]) - max(inner[1], outer[1]))
    return iw * ih / max(inner[2] * inner[3], 1e-9)


def miss_causes(result: FrameResult, min_iou: float = 0.3, cover: float = 0.5) -> list[str]:
    """One cause per labelled object of a frame (see the module docstring), from the frame's
    recorded candidates. ``cover``: share of a box that counts as covered/inside."""
    truth = [o.bbox for o in result.image.objects]
    matched = greedy_match(truth, [f.bbox for f in result.found], min_iou)
    causes = []
    for i, t in enumerate(truth):
        if i in matched:
            causes.append("found")
            continue
        best = max(
            ((box_iou(t, c.bbox), c) for c in result.candidates if c.verdict != "kept"),
            default=(0.0, None),
            key=lambda p: p[0],
        )
        if best[1] is not None and best[0] >= min_iou:
            causes.append(f"rejected:{best[1].verdict}")
            continue
        if any(box_iou(t, c.bbox) >= min_iou for c in result.candidates):
            causes.append("taken")  # a kept cut matches it, one-to-one matched to another label instead
            continue
        large = [c for c in result.candidates if _cover(t, c.bbox) >= cover and c.bbox[2] * c.bbox[3] > t[2] * t[3]]
        if large:
            others = [b for j, b in enumerate(truth) if j != i]
            merged = any(_cover(b, c.bbox) >= cover for c in large for b in others)
            causes.append("merged" if merged else "too_large")
        elif any(_cover(c.bbox, t) >= cover for c in result.candidates):
            causes.append("too_small")
        else:
            causes.append("no_cut_budget" if result.budget_used else "no_cut")
    return causes


def miss_cause_table(results: list[FrameResult]) -> str:
    """Counts of :func:`miss_causes` per sequence (clip) and in total, as a markdown table."""
    per: dict[int, dict[str, int]] = {}
    for r in results:
        row = per.setdefault(r.image.sequence, {})
        for c in miss_causes(r):
            row[c] = row.get(c, 0) + 1
    names = sorted({c for row in per.values() for c in row}, key=_cause_rank)
    total = {c: sum(row.get(c, 0) for row in per.values()) for c in names}
    lines = [
        "| clip | labelled | " + " | ".join(names) + " |",
        "|---" * (len(names) + 2) + "|",
    ]
    for seq, row in sorted(per.items()) + [("all", total)]:  # type: ignore[list-item]
        lines.append(f"| {seq} | {sum(row.values())} | " + " | ".join(str(row.get(c, 0)) for c in names) + " |")
    return "\n".join(lines)


def _cause_rank(cause: str) -> tuple[int, str]:
    key = "rejected:*" if cause.startswith("rejected:") else cause
    return (MISS_CAUSE_ORDER.index(key) if key in MISS_CAUSE_ORDER else len(MISS_CAUSE_ORDER), cause)


def reid_pairs(
    items: list[tuple[np.ndarray, int, int, int]], min_gap: int
) -> tuple[list[float], list[float], list[float], list[float]]:
    """Cosines of (same track, different track) pairs from different frames, and the same restricted
    to pairs at least ``min_gap`` frames apart (different sequences count as far apart)."""
    embs = [np.atleast_2d(e).astype(np.float64) for e, *_ in items]
    embs = [e / np.maximum(np.linalg.norm(e, axis=1, keepdims=True), 1e-12) for e in embs]
    same, diff, same_g, diff_g = [], [], [], []
    for i in range(len(items)):
        _, ti, si, fi = items[i]
        for j in range(i + 1, len(items)):
            _, tj, sj, fj = items[j]
            if si == sj and fi == fj:
                continue
            cos = float(np.mean(np.sum(embs[i] * embs[j], axis=1)))
            positive = ti == tj
            (same if positive else diff).append(cos)
            if si != sj or abs(fi - fj) >= min_gap:
                (same_g if positive else diff_g).append(cos)
    return same, diff, same_g, diff_g


class CachedBackbone:
    """A :class:`DinoBackbone` whose whole-frame outputs are cached on disk (other sizes, e.g. the
    crop embedding's re-encodings, run the network). Attributes are the wrapped backbone's."""

    def __init__(self, inner: DinoBackbone, cache_dir: Path) -> None:
        self.inner = inner
        self.cache_dir = Path(cache_dir)
        self.cache_dir.mkdir(parents=True, exist_ok=True)
        self.hits = 0
        self.misses = 0
        digest = hashlib.sha1()
        with open(inner.path, "rb") as f:  # the model's content (a rebuilt identical model keeps its cache)
            for chunk in iter(lambda: f.read(1 << 20), b""):
                digest.update(chunk)
        self._model_key = digest.hexdigest()

    def __getattr__(self, name: str) -> Any:
        return getattr(self.inner, name)

    def encode(self, image_bgr: np.ndarray, size: tuple[int, int] | None = None) -> PatchFeatures:
        if size is not None and tuple(size) != tuple(self.inner.input_size):
            return self.inner.encode(image_bgr, size)
        h = hashlib.sha1(image_bgr.tobytes())
        h.update(f"{image_bgr.shape}|{self._model_key}|{self.inner.input_size}".encode())
        path = self.cache_dir / f"{h.hexdigest()}.npz"
        if path.is_file():
            self.hits += 1
            with np.load(path) as z:
                opt = {k: (z[k] if z[k].size else None) for k in ("keys", "norms", "saliency")}
                return PatchFeatures(
                    tokens=z["tokens"],
                    keys=opt["keys"],
                    cls=z["cls"],
                    norms=opt["norms"],
                    saliency=opt["saliency"],
                    grid=tuple(int(v) for v in z["grid"]),
                    input_size=tuple(int(v) for v in z["input_size"]),
                    image_size=tuple(int(v) for v in z["image_size"]),
                    forward_s=0.0,
                )
        self.misses += 1
        pf = self.inner.encode(image_bgr, size)
        empty = np.zeros(0, np.float32)
        tmp = path.with_suffix(".tmp.npz")
        np.savez(
            tmp,
            tokens=pf.tokens,
            keys=pf.keys if pf.keys is not None else empty,
            cls=pf.cls,
            norms=pf.norms if pf.norms is not None else empty,
            saliency=pf.saliency if pf.saliency is not None else empty,
            grid=np.array(pf.grid),
            input_size=np.array(pf.input_size),
            image_size=np.array(pf.image_size),
        )
        os.replace(tmp, path)
        return pf


def _mask_box(mask: np.ndarray) -> Box:
    ys, xs = np.nonzero(mask)
    if ys.size == 0:
        return (0.0, 0.0, 0.0, 0.0)
    return (float(xs.min()), float(ys.min()), float(xs.max() - xs.min() + 1), float(ys.max() - ys.min() + 1))


def run_frames(
    image_set: ImageSet,
    cfg: Any,
    *,
    cache_dir: Path | None = None,
    progress: bool = True,
    diagnose: bool = False,
) -> list[FrameResult]:
    """Each image through the PerceptionComponent; the published objects per image (with
    ``diagnose``: every cut's box and verdict too)."""

    backbone: Any = DinoBackbone.from_config(cfg.perception)
    if cache_dir is not None:
        backbone = CachedBackbone(backbone, cache_dir)
    discoverer = ObjectDiscoverer(cfg, backbone=backbone)
    cut_cpu: list[float] = []
    cut = discoverer._cut

    def timed_cut(*a: Any, **k: Any) -> Any:  # the cut stage's CPU time (it runs single-threaded)
        c = time.process_time()
        try:
            return cut(*a, **k)
        finally:
            cut_cpu.append(time.process_time() - c)

    discoverer._cut = timed_cut  # type: ignore[method-assign]
    discoverer.record_candidates = diagnose
    component = PerceptionComponent(cfg, discoverer)
    component.warm_up()
    max_cuts = max(cfg.perception.max_cuts, cfg.perception.max_objects)
    period_ns = int(1e9 / cfg.perception.rate_hz) + 1
    bar = Progress(len(image_set.images), f"perception {image_set.name}", enabled=progress)
    out: list[FrameResult] = []
    found_total = 0
    for k, im in enumerate(image_set.images):
        msg = compressed_image((k + 1) * period_ns, im.jpeg_bytes())
        cut_cpu.clear()
        c0, t0 = time.process_time(), time.perf_counter()
        outputs = component.handle(IMAGE_STREAM, msg)
        wall, cpu = time.perf_counter() - t0, time.process_time() - c0
        found = []
        for _, obs in outputs:
            for o in obs.objects:
                mask = rle_decode(o.mask_rle, o.mask_height, o.mask_width)
                emb = np.asarray(o.embedding, np.float32).reshape(int(o.embedding_rows), -1)
                found.append(
                    FoundObject(
                        bbox=(float(o.bbox_x), float(o.bbox_y), float(o.bbox_width), float(o.bbox_height)),
                        mask=mask,
                        embedding=emb,
                    )
                )
        found_total += len(found)
        timing = component.discoverer.timing
        out.append(
            FrameResult(
                image=im,
                found=found,
                wall_s=wall,
                cpu_s=cpu,
                rejected=dict(timing.rejected),
                ncut_cpu_s=sum(cut_cpu) if cut_cpu else float("nan"),
                candidates=[Candidate(_mask_box(m), v, float(e)) for m, v, e in timing.candidates],
                budget_used=timing.cuts >= max_cuts or len(found) >= cfg.perception.max_objects,
            )
        )
        bar.update(k + 1, f"{found_total / (k + 1):.2f} objects/image")
    bar.close()
    return out


def _fmt(v: float | None, digits: int = 2) -> str:
    return "n/a" if v is None or v != v else f"{v:.{digits}f}"


def markdown_table(name: str, score: RealImageryScore, cached: bool) -> list[str]:
    """One row per set (a header is added by :func:`markdown`)."""
    auc = (
        f"{_fmt(score.reid_auc)} ({score.reid_pairs[0]}/{score.reid_pairs[1]})" if score.reid_auc is not None else "n/a"
    )
    aucg = (
        f"{_fmt(score.reid_auc_gap)} ({score.reid_pairs_gap[0]}/{score.reid_pairs_gap[1]})"
        if score.reid_auc_gap is not None
        else "n/a"
    )
    mask = (
        f"{_fmt(score.mask_iou_mean)} ({100 * score.mask_found[0.3]:.0f} % >= 0.3)"
        if score.mask_iou_mean is not None
        else "n/a"
    )
    timing = "cached" if cached else f"{score.wall_ms:.0f} / {score.cpu_ms:.0f}"
    return [
        f"| {name} | {score.images} | {score.labelled} | {_fmt(score.recall[0.3])} | {_fmt(score.recall[0.5])} | "
        f"{score.objects_per_image:.2f} | {100 * score.on_box:.0f} % | {mask} | {auc} | {aucg} | {timing} | "
        f"{score.ncut_cpu_ms:.0f} |"
    ]


def markdown(rows: list[str], min_gap: int, header_note: str) -> str:
    head = [
        header_note,
        "",
        f"| set | images | labelled | recall @0.3 | recall @0.5 | objects/image | on a labelled box | "
        f"mask IoU (mean) | re-ID AUC (pos/neg pairs) | re-ID AUC >= {min_gap} frames | wall / CPU ms per frame | "
        "cut stage CPU ms per frame |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    return "\n".join(head + rows) + "\n"


def run_dataset(args: argparse.Namespace, cfg: Any) -> int:
    """The ``--dataset`` mode of ``oasis bench perception``."""

    rows: list[str] = []
    cached = args.cache is not None
    load0 = os.getloadavg()[0]
    for d in args.dataset:
        try:
            image_set = load_image_set(d)
            clips = parse_clips(getattr(args, "clips", None))
            if clips:
                image_set = image_set.sequences(clips)
            image_set = image_set.subset(args.every, args.offset, args.limit)
        except DatasetError as exc:
            print(f"error: {exc}")
            return 2
        diagnose = bool(getattr(args, "diagnose", False))
        results = run_frames(
            image_set,
            cfg,
            cache_dir=Path(args.cache) if cached else None,
            progress=not getattr(args, "quiet", False),
            diagnose=diagnose,
        )
        score = score_frames(results, args.min_gap)
        print_score(image_set, score, cached)
        rejected: dict[str, int] = {}
        for r in results:
            for k, v in r.rejected.items():
                rejected[k] = rejected.get(k, 0) + v
        print("  rejected cuts: " + (", ".join(f"{k} {v}" for k, v in sorted(rejected.items())) or "none"))
        if diagnose:
            print("  labelled objects by cause (--diagnose; see onboard/harness/bench/perception_real.py):")
            print(miss_cause_table(results))
        name = image_set.name if args.every == 1 else f"{image_set.name} (every {args.every}, from {args.offset})"
        if clips:
            name += f" clips {','.join(str(c) for c in sorted(clips))}"
        rows += markdown_table(name, score, cached)
    load1 = os.getloadavg()[0]
    pc = cfg.perception
    note = (
        f"Discovery on real images: `oasis bench perception --dataset DIR` ({', '.join(args.dataset)}), "
        f"model {Path(pc.model).name} at {pc.input_width}x{pc.input_height}, embedding {pc.embedding}, "
        f"{os.cpu_count()} CPUs, load average {load0:.1f} -> {load1:.1f} (shared machine). Recall: labelled "
        f"boxes matched one-to-one at box IoU >= 0.3 / 0.5; on a labelled box: discovered boxes with IoU >= "
        f"{ON_BOX_IOU} to a label; re-ID: cosine of embeddings of matched objects, same track vs different "
        f"track, pairs from different frames; timing: decode + discovery per frame, median; cut stage: "
        f"artefacts + MaskCut + filters + refinement (one thread)."
    )
    table = markdown(rows, args.min_gap, note)
    print(table)
    if args.write_docs:
        results_doc.write_section(Path("docs/RESULTS.md"), SECTION, "## Perception on real images\n\n" + table)
        print(f"wrote section {SECTION} of docs/RESULTS.md")
    return 0


def parse_clips(text: str | None) -> frozenset[int]:
    """``"1,5,8"`` -> {1, 5, 8} (empty for None or "")."""
    if not text:
        return frozenset()
    try:
        return frozenset(int(v) for v in text.split(",") if v.strip())
    except ValueError as exc:
        raise DatasetError(f"--clips {text!r}: comma-separated integer clip ids expected") from exc


def print_score(image_set: ImageSet, s: RealImageryScore, cached: bool) -> None:
    print(
        f"{image_set.name} ({image_set.kind}): {s.images} images, {s.labelled} labelled objects, "
        f"{s.discovered} discovered ({s.objects_per_image:.2f}/image)"
    )
    print(
        f"  recall @box IoU 0.3: {_fmt(s.recall[0.3], 3)}   @0.5: {_fmt(s.recall[0.5], 3)}   "
        f"on a labelled box: {_fmt(100 * s.on_box, 1)} %"
    )
    if s.mask_iou_mean is not None:
        print(
            f"  mask IoU mean {s.mask_iou_mean:.3f}, found at >= 0.3: {100 * s.mask_found[0.3]:.0f} %, "
            f">= 0.5: {100 * s.mask_found[0.5]:.0f} %"
        )
    if s.reid_auc is not None or s.reid_pairs != (0, 0):
        print(
            f"  re-ID ROC AUC {_fmt(s.reid_auc, 3)} ({s.reid_pairs[0]} same / {s.reid_pairs[1]} different pairs); "
            f">= {s.min_gap} frames apart {_fmt(s.reid_auc_gap, 3)} ({s.reid_pairs_gap[0]} / {s.reid_pairs_gap[1]})"
        )
    print(
        "  timing: cached backbone outputs (not a timing)"
        if cached
        else f"  timing per frame: wall {s.wall_ms:.0f} ms, CPU {s.cpu_ms:.0f} ms (median)"
    )
    print(f"  cut stage CPU per frame: {s.ncut_cpu_ms:.1f} ms (median; artefacts + MaskCut + filters + refinement)")
