"""``oasis bench sim-realism``: the same image statistics on real underwater sets and on simulator renders.

The point is to measure where the simulator's camera differs from real water, so that tuning the
front end on the simulator transfers. Every image, real or rendered, is reduced to a common working
size (``WORK_W`` x ``WORK_H``, area interpolation: the real sets are 480x360 to 640x480, the
simulator 640x480) and converted to CIE L*a*b* (OpenCV's 8-bit sRGB conversion, rescaled to L in
0..100 and a*, b* in about -128..127). Per image:

- **colour cast**: mean L*, a*, b*; **chroma** mean sqrt(a*^2 + b*^2); HSV **saturation** mean (0..1);
- **contrast**: RMS contrast = std of L*; **local contrast** = mean of the 7x7 local std of L*;
- **haze**: mean of the dark channel (min of R, G, B over 15x15 px, 0..1): veiling light lifts it
  (He et al.'s dark channel prior: in clear air it is near 0);
- **brightness vs image row**: mean L* of the bottom third minus the top third (attenuation with
  range and the light from above), and a* / b* of the bottom third minus the top (the colour shift
  with range);
- **vignetting**: mean L* of the pixels beyond 90 % of the half-diagonal over the pixels within 30 %;
- **sharpness**: std of the Laplacian of L*; **noise**: Immerkaer's estimator of the noise sigma of L*
  (the 3x3 ``[1 -2 1; -2 4 -2; 1 -2 1]`` response, mean absolute value * sqrt(pi/2) / 6);
- **particles**: small bright specks per 10^4 px (white top-hat of L* over 7x7 > 6 L* units,
  connected components of 1..6 px);
- **object vs surround**, per labelled object whose box is at least ``MIN_OBJECT_PX`` px (working
  size): the object = its mask when the set has masks (SUIM, the simulator's instance masks), else
  the inner 60 % of its box (boxes only: RoboSub); the surround = a ring around it (the box grown by
  ~35 % and at least 4 px, minus the box grown by 10 % and 2 px, minus every labelled object). dL =
  |mean L* inside - mean L* ring|, dab = |mean (a*, b*) inside - mean ring| (the hue/colour contrast a
  colour-contrast filter sees); for the simulator also the box-based variant (``sim box``), the like
  of what boxes allow on RoboSub.

Real sets: ../shared/data/robosub_transdec (COCO boxes; the clips with an on-screen timestamp and a
picture-in-picture inset, upstream 1019-1368, are left out: their black frame and inset are no water),
split into two halves by clip (even / odd clip id) so that a choice made on one half is checked on
the other; ../shared/data/suim_sample (sea water, masks). Simulator: ``--frames`` renders of each
built-in scenario spread over its dive, at the times with the most objects in view, JPEG-encoded at the
scenario's quality and decoded (what perception gets; the real sets are JPEGs too). The table shows
medians over images (and over objects for the object rows) with the inter-quartile range. The
renderer's CPU time per frame (median, all threads) is printed too.

``--json FILE`` writes the numbers; ``--baseline FILE`` adds such a file's simulator column (e.g. of
the renderer before a change) to the table; ``--save DIR`` writes a few renders and real frames side by
side; ``--write-docs`` writes the table to docs/RESULTS.md (section ``sim-realism``).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import time
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from onboard.harness.eval import results_doc

# The simulator and the real-set loader are imported inside the functions that use them: `oasis bench --help`
# imports every benchmark module (start-up time).

SECTION = "sim-realism"
WORK_W, WORK_H = 320, 240
MIN_OBJECT_PX = 64  # object box area at the working size
PIP_CLIPS = range(1019, 1369)  # RoboSub upstream frames with an OSD and a picture-in-picture inset

# (key, label, digits) in table order
METRICS: tuple[tuple[str, str, int], ...] = (
    ("L_mean", "L* mean (0..100)", 1),
    ("a_mean", "a* mean (green - / red +)", 1),
    ("b_mean", "b* mean (blue - / yellow +)", 1),
    ("chroma", "chroma sqrt(a*^2+b*^2) mean", 1),
    ("saturation", "HSV saturation mean (0..1)", 2),
    ("L_std", "RMS contrast: std L*", 1),
    ("local_contrast", "local contrast: 7x7 std L* mean", 2),
    ("dark_channel", "haze: dark channel mean (0..1)", 3),
    ("L_bottom_minus_top", "L* bottom third - top third", 1),
    ("a_bottom_minus_top", "a* bottom third - top third", 1),
    ("b_bottom_minus_top", "b* bottom third - top third", 1),
    ("vignetting", "vignetting: L* corners / centre", 2),
    ("sharpness", "sharpness: std Laplacian L*", 1),
    ("noise", "noise sigma L* (Immerkaer)", 2),
    ("particles", "bright specks per 10^4 px", 2),
    ("obj_dL", "object vs ring: dL*", 1),
    ("obj_dab", "object vs ring: d(a*,b*)", 1),
    ("obj_chroma", "object chroma", 1),
    ("obj_dab_gt10", "objects with d(a*,b*) > 10 (share)", 2),
)
OBJECT_KEYS = ("obj_dL", "obj_dab", "obj_chroma")

HELP = "simulator realism: the same image statistics (colour cast, contrast, haze, noise, object contrast) real vs sim"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--robosub", default="../shared/data/robosub_transdec", help="COCO set of real pool frames")
    p.add_argument("--suim", default="../shared/data/suim_sample", help="SUIM set (sea water); '' to skip")
    p.add_argument("--every", type=int, default=2, help="use every N-th RoboSub image")
    p.add_argument("--scenarios", default="run1,run2,run3,run4,run5", help="simulator scenarios")
    p.add_argument("--frames", type=int, default=8, help="renders per scenario")
    p.add_argument("--json", metavar="FILE", help="write the numbers as JSON")
    p.add_argument("--baseline", metavar="FILE", help="a --json file whose simulator columns are shown as 'before'")
    p.add_argument("--save", metavar="DIR", help="write renders and real frames side by side (PNG)")
    p.add_argument("--write-docs", action="store_true", help="write the table to docs/RESULTS.md")


# --- statistics ---------------------------------------------------------------------------------


def to_lab(bgr: np.ndarray) -> np.ndarray:
    """8-bit BGR -> float32 (H, W, 3) L* in 0..100, a*, b* about -128..127."""
    lab = cv2.cvtColor(bgr, cv2.COLOR_BGR2LAB).astype(np.float32)
    lab[..., 0] *= 100.0 / 255.0
    lab[..., 1:] -= 128.0
    return lab


def work_size(
    bgr: np.ndarray, masks: list[np.ndarray | None], boxes: list[tuple[float, float, float, float]]
) -> tuple[np.ndarray, list[np.ndarray | None], list[tuple[float, float, float, float]]]:
    """Image, masks and (x, y, w, h) boxes scaled to the working size."""
    h, w = bgr.shape[:2]
    sx, sy = WORK_W / w, WORK_H / h
    img = cv2.resize(bgr, (WORK_W, WORK_H), interpolation=cv2.INTER_AREA)
    ms = [
        None if m is None else cv2.resize(m.astype(np.uint8), (WORK_W, WORK_H), interpolation=cv2.INTER_NEAREST) > 0
        for m in masks
    ]
    bs = [(x * sx, y * sy, bw * sx, bh * sy) for x, y, bw, bh in boxes]
    return img, ms, bs


def _rect(box: tuple[float, float, float, float], grow: float, pad: float) -> tuple[int, int, int, int]:
    x, y, w, h = box
    cx, cy = x + w / 2, y + h / 2
    hw, hh = w / 2 * (1 + grow) + pad, h / 2 * (1 + grow) + pad
    return (
        max(0, int(round(cx - hw))),
        max(0, int(round(cy - hh))),
        min(WORK_W, int(round(cx + hw))),
        min(WORK_H, int(round(cy + hh))),
    )


def object_contrast(
    lab: np.ndarray,
    masks: list[np.ndarray | None],
    boxes: list[tuple[float, float, float, float]],
    use_masks: bool = True,
) -> list[dict[str, float]]:
    """Per object (box area >= MIN_OBJECT_PX): dL, d(a*, b*) and chroma of the object against a ring around it."""
    taken = np.zeros((WORK_H, WORK_W), dtype=bool)
    for m, b in zip(masks, boxes, strict=True):
        x0, y0, x1, y1 = _rect(b, 0.0, 0.0)
        taken[y0:y1, x0:x1] = True
        if m is not None:
            taken |= m
    out = []
    for m, b in zip(masks, boxes, strict=True):
        if b[2] * b[3] < MIN_OBJECT_PX:
            continue
        inside = np.zeros((WORK_H, WORK_W), dtype=bool)
        if use_masks and m is not None:
            inside = m
        else:
            x0, y0, x1, y1 = _rect(b, -0.4, 0.0)
            inside[y0 : max(y1, y0 + 1), x0 : max(x1, x0 + 1)] = True
        ring = np.zeros_like(inside)
        x0, y0, x1, y1 = _rect(b, 0.35, 4.0)
        ring[y0:y1, x0:x1] = True
        x0, y0, x1, y1 = _rect(b, 0.1, 2.0)
        ring[y0:y1, x0:x1] = False
        ring &= ~taken
        if inside.sum() < 8 or ring.sum() < 8:
            continue
        mi = lab[inside].mean(axis=0)
        mr = lab[ring].mean(axis=0)
        out.append(
            {
                "obj_dL": float(abs(mi[0] - mr[0])),
                "obj_dab": float(np.hypot(mi[1] - mr[1], mi[2] - mr[2])),
                "obj_chroma": float(np.hypot(mi[1], mi[2])),
            }
        )
    return out


_IMMERKAER = np.array([[1, -2, 1], [-2, 4, -2], [1, -2, 1]], dtype=np.float32)


def image_stats(bgr: np.ndarray) -> dict[str, float]:
    """Global statistics of one working-size 8-bit BGR image (see the module docstring)."""
    lab = to_lab(bgr)
    L, a, b = lab[..., 0], lab[..., 1], lab[..., 2]
    h, w = L.shape
    rgb = bgr.astype(np.float32) / 255.0
    hsv = cv2.cvtColor(bgr, cv2.COLOR_BGR2HSV)
    mu = cv2.blur(L, (7, 7))
    var = np.maximum(cv2.blur(L * L, (7, 7)) - mu * mu, 0.0)
    dark = cv2.erode(rgb.min(axis=2), np.ones((15, 15), np.uint8))
    third = h // 3
    yy, xx = np.mgrid[0:h, 0:w]
    rr = np.hypot((xx - (w - 1) / 2) / ((w - 1) / 2), (yy - (h - 1) / 2) / ((h - 1) / 2)) / math.sqrt(2)
    centre, corner = L[rr < 0.3].mean(), L[rr > 0.9].mean()
    lap = cv2.Laplacian(L, cv2.CV_32F, ksize=3)
    imm = cv2.filter2D(L, cv2.CV_32F, _IMMERKAER)[1:-1, 1:-1]
    tophat = cv2.morphologyEx(L, cv2.MORPH_TOPHAT, np.ones((7, 7), np.uint8))
    n, _lbl, st, _c = cv2.connectedComponentsWithStats((tophat > 6.0).astype(np.uint8), connectivity=8)
    specks = int(((st[1:, cv2.CC_STAT_AREA] >= 1) & (st[1:, cv2.CC_STAT_AREA] <= 6)).sum()) if n > 1 else 0
    return {
        "L_mean": float(L.mean()),
        "a_mean": float(a.mean()),
        "b_mean": float(b.mean()),
        "chroma": float(np.hypot(a, b).mean()),
        "saturation": float(hsv[..., 1].mean() / 255.0),
        "L_std": float(L.std()),
        "local_contrast": float(np.sqrt(var).mean()),
        "dark_channel": float(dark.mean()),
        "L_bottom_minus_top": float(L[-third:].mean() - L[:third].mean()),
        "a_bottom_minus_top": float(a[-third:].mean() - a[:third].mean()),
        "b_bottom_minus_top": float(b[-third:].mean() - b[:third].mean()),
        "vignetting": float(corner / max(centre, 1e-3)),
        "sharpness": float(lap.std()),
        "noise": float(np.abs(imm).mean() * math.sqrt(math.pi / 2) / 6.0),
        "particles": float(specks * 1e4 / (h * w)),
    }


@dataclass
class SetStats:
    """Per-image and per-object statistics of one set of images."""

    name: str
    images: list[dict[str, float]]
    objects: list[dict[str, float]]
    box_objects: list[dict[str, float]] | None = None  # the box-based object contrast, where masks exist too

    def summary(self, objects: list[dict[str, float]] | None = None) -> dict[str, list[float]]:
        """key -> [median, q25, q75] (NaN when there is nothing to measure)."""
        objs = self.objects if objects is None else objects
        out: dict[str, list[float]] = {}
        for key, _label, _d in METRICS:
            if key == "obj_dab_gt10":
                vals = [1.0 if o["obj_dab"] > 10.0 else 0.0 for o in objs]
                out[key] = [float(np.mean(vals)) if vals else math.nan] * 3
                continue
            src = objs if key in OBJECT_KEYS else self.images
            vals = [r[key] for r in src if key in r and math.isfinite(r[key])]
            out[key] = (
                [float(np.median(vals)), float(np.percentile(vals, 25)), float(np.percentile(vals, 75))]
                if vals
                else [math.nan] * 3
            )
        out["n_images"] = [float(len(self.images))] * 3
        out["n_objects"] = [float(len(objs))] * 3
        return out


def measure_image(
    bgr: np.ndarray, masks: list[np.ndarray | None], boxes: list[tuple[float, float, float, float]]
) -> tuple[dict[str, float], list[dict[str, float]], list[dict[str, float]]]:
    """(image statistics, per-object contrast with masks where given, per-object contrast from boxes only)."""
    img, ms, bs = work_size(bgr, masks, boxes)
    lab = to_lab(img)
    return image_stats(img), object_contrast(lab, ms, bs, True), object_contrast(lab, ms, bs, False)


# --- the sets -----------------------------------------------------------------------------------


def real_sets(robosub: str, suim: str, every: int) -> list[SetStats]:
    """RoboSub halves by clip (even / odd clip id) and the SUIM sample."""
    from onboard.harness.realdata import load_image_set

    sets = []
    if robosub:
        rs = load_image_set(robosub)
        halves: dict[int, SetStats] = {
            0: SetStats("robosub (even clips)", [], []),
            1: SetStats("robosub (odd clips)", [], []),
        }
        for im in rs.images[:: max(1, every)]:
            if im.frame in PIP_CLIPS:
                continue
            g, objs, _ = measure_image(im.read(), [o.mask for o in im.objects], [o.bbox for o in im.objects])
            halves[im.sequence % 2].images.append(g)
            halves[im.sequence % 2].objects.extend(objs)
        sets += [halves[0], halves[1]]
    if suim:
        ss = load_image_set(suim)
        st = SetStats("suim (sea)", [], [])
        for im in ss.images:
            g, objs, _ = measure_image(im.read(), [o.mask for o in im.objects], [o.bbox for o in im.objects])
            st.images.append(g)
            st.objects.extend(objs)
        sets.append(st)
    return sets


def sim_frames(
    name: str, n: int
) -> tuple[list[tuple[np.ndarray, list[np.ndarray], list[tuple[int, int, int, int]]]], list[float]]:
    """``n`` renders of a scenario at the times (of 3n candidates spread over the dive) with the most objects
    in view: [(bgr, masks, boxes)], and the CPU milliseconds of each render of the candidates."""
    from onboard.harness.sim.camera import encode_jpeg
    from onboard.harness.sim.core import Simulation
    from onboard.harness.sim.scenario import load_scenario

    sim = Simulation(load_scenario(name))
    quality = sim.scenario.camera.jpeg_quality
    T = sim.duration_s
    cands = []
    cpu_ms = []
    for k, t in enumerate(np.linspace(0.05 * T, 0.95 * T, 3 * n)):
        c0 = time.process_time()
        fr = sim.render_frame(float(t), k)
        cpu_ms.append((time.process_time() - c0) * 1e3)
        vis = [v for v in sim.visible_objects(float(t), fr) if v.area >= 150]
        # as perception gets it: the JPEG the camera sends
        bgr = cv2.imdecode(np.frombuffer(encode_jpeg(fr.bgr, quality), np.uint8), cv2.IMREAD_COLOR)
        cands.append((len(vis), k, bgr, [v.mask for v in vis], [v.bbox for v in vis]))
    picks = sorted(cands, key=lambda c: (-c[0], c[1]))[:n]
    return [(bgr, ms, bs) for _n, _k, bgr, ms, bs in sorted(picks, key=lambda c: c[1])], cpu_ms


def sim_set(scenarios: list[str], n: int, save: Path | None) -> tuple[SetStats, list[float]]:
    st = SetStats("sim", [], [], [])
    cpu: list[float] = []
    for name in scenarios:
        frames, ms = sim_frames(name, n)
        cpu += ms
        for j, (bgr, masks, boxes) in enumerate(frames):
            fboxes = [(float(x), float(y), float(w), float(h)) for x, y, w, h in boxes]
            g, objs, box_objs = measure_image(bgr, list(masks), fboxes)
            st.images.append(g)
            st.objects.extend(objs)
            if st.box_objects is not None:
                st.box_objects.extend(box_objs)
            if save is not None and j < 2:
                cv2.imwrite(str(save / f"sim_{Path(name).stem}_{j}.png"), bgr)
    return st, cpu


# --- the table ----------------------------------------------------------------------------------


def _fmt(v: list[float], d: int) -> str:
    med, lo, hi = v
    if not math.isfinite(med):
        return "-"
    if lo == hi:
        return f"{med:.{d}f}"
    return f"{med:.{d}f} [{lo:.{d}f}, {hi:.{d}f}]"


def table(columns: list[tuple[str, dict[str, list[float]]]]) -> str:
    """Markdown table: one row per metric, one column per set (median [q25, q75])."""
    head = "| statistic | " + " | ".join(n for n, _ in columns) + " |"
    sep = "|---|" + "---:|" * len(columns)
    rows = [head, sep]
    for key, label, d in (("n_images", "images", 0), ("n_objects", "objects measured", 0), *METRICS):
        rows.append(f"| {label} | " + " | ".join(_fmt(c.get(key, [math.nan] * 3), d) for _, c in columns) + " |")
    return "\n".join(rows)


def _save_real(robosub: str, save: Path) -> None:
    from onboard.harness.realdata import load_image_set

    rs = load_image_set(robosub)
    imgs = [im for im in rs.images if im.frame not in PIP_CLIPS]
    for j, im in enumerate(imgs[:: max(1, len(imgs) // 6)][:6]):
        cv2.imwrite(str(save / f"real_{j}.png"), cv2.resize(im.read(), (640, 480)))


def run(args: argparse.Namespace) -> int:
    save = Path(args.save) if args.save else None
    if save is not None:
        save.mkdir(parents=True, exist_ok=True)
        if args.robosub:
            _save_real(args.robosub, save)
    reals = real_sets(args.robosub, args.suim, args.every)
    scen = [s.strip() for s in args.scenarios.split(",") if s.strip()]
    sim, cpu = sim_set(scen, args.frames, save)
    columns = [(s.name, s.summary()) for s in reals]
    sim_cols = [("sim", sim.summary()), ("sim, box-based objects", sim.summary(sim.box_objects))]
    if args.baseline:
        base = json.loads(Path(args.baseline).read_text())
        columns += [(f"{n} (before)", c) for n, c in base["sim"].items()]
    columns += sim_cols
    load = os.getloadavg()
    render = (
        f"Renderer CPU time per 640x480 frame (all threads): median {np.median(cpu):.1f} ms, p95 "
        f"{np.percentile(cpu, 95):.1f} ms over {len(cpu)} renders of {', '.join(scen)}; load average "
        f"{load[0]:.2f}"
    )
    if args.baseline and "render_cpu_ms" in base:
        render += f" (before: median {base['render_cpu_ms'][0]:.1f} ms, p95 {base['render_cpu_ms'][1]:.1f} ms)"
    md = table(columns)
    print(md)
    print()
    print(render)
    if args.json:
        Path(args.json).write_text(
            json.dumps(
                {
                    "real": {s.name: s.summary() for s in reals},
                    "sim": dict(sim_cols),
                    "render_cpu_ms": [float(np.median(cpu)), float(np.percentile(cpu, 95))],
                },
                indent=1,
            )
        )
    if args.write_docs:
        cmd = f"oasis bench sim-realism --every {args.every} --frames {args.frames}" + (
            f" --baseline {args.baseline}" if args.baseline else ""
        )
        text = (
            f"## Simulator camera vs real water\n\nWritten by `{cmd}` "
            f"(onboard/harness/bench/sim_realism.py defines every statistic). Medians over images (object rows: "
            f"over objects) with the inter-quartile range; '(before)' columns: the baseline file's renders. RoboSub without the picture-in-picture clips, split by "
            f"clip id; SUIM: 4 sea images. Object contrast: real boxes use the inner 60 % of the box; 'sim' uses "
            f"the instance masks, 'sim, box-based objects' the boxes as for RoboSub.\n\n{md}\n\n{render}.\n"
        )
        results_doc.write_section(Path("docs/RESULTS.md"), SECTION, text)
    return 0
