"""``oasis bench perception``: per-frame cost of discovery on 640x480 frames, fp32 vs int8.

For each model variant, frames (synthetic scenes with 3 objects, plus the SUIM sample photos
resized to 640x480 when ../shared/data is present) are JPEG-encoded like camera frames and run
through the same path as the perception component: JPEG decode, backbone forward (with
preprocessing), MaskCut (artefact handling, cuts, upsampling, filters) and embeddings. Variants are
interleaved frame by frame so that load from other processes on the shared CPU hits them alike;
the table gives median and p95 per stage, the process CPU time per frame (all threads; inflated far
less than wall-clock time by other processes' load) and the int8/fp32 ratio of the medians.
"""

from __future__ import annotations

import argparse
import json
import os
from pathlib import Path

HELP = "per-frame perception cost (forward, NCut, embeddings, total) for fp32 and int8 models"

VARIANT_NAMES = ("tokens_fp32", "tokens_int8", "saliency_fp32", "saliency_int8")


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--frames", type=int, default=20, help="timed frames per model (default 20)")
    p.add_argument("--warmup", type=int, default=2, help="untimed frames per model first (default 2)")
    p.add_argument("--models", default="tokens_fp32,tokens_int8,saliency_fp32,saliency_int8",
                   help=f"comma-separated variants of the manifest ({', '.join(VARIANT_NAMES)}) or .onnx paths")
    p.add_argument("--input", metavar="WxH", help="network input size (default: perception.input_width x input_height)")
    p.add_argument("--json", action="store_true", help="also print the numbers as JSON")
    # --dataset: discovery quality on a labelled real image set (onboard/harness/bench/perception_real.py)
    p.add_argument("--dataset", action="append", metavar="DIR",
                   help="score discovery and re-identification on a labelled real image set (COCO or SUIM folder; "
                        "repeatable) instead of timing models")
    p.add_argument("--every", type=int, default=1, metavar="K", help="--dataset: every K-th image (default 1 = all)")
    p.add_argument("--offset", type=int, default=0, help="--dataset: first image index (with --every 2: 1 = odd frames)")
    p.add_argument("--limit", type=int, default=None, help="--dataset: at most this many images")
    p.add_argument("--min-gap", type=int, default=10, metavar="N",
                   help="--dataset: also score re-identification over pairs at least N frames apart (default 10)")
    p.add_argument("--cache", metavar="DIR", help="--dataset: cache whole-frame backbone outputs in DIR (e.g. "
                                                  "out/perception-cache); the timing is then not meaningful")
    p.add_argument("--write-docs", action="store_true",
                   help="--dataset: write the table to docs/RESULTS.md (section perception-real)")


def _frames(n: int) -> list[bytes]:
    import cv2

    from onboard.harness.synthetic import perception as synthetic

    images = []
    shared = Path(__file__).resolve().parents[3].parent / "shared" / "data" / "suim_sample" / "images"
    if shared.is_dir():
        for f in sorted(shared.glob("*.jpg")):
            img = cv2.imread(str(f))
            if img is not None:
                images.append(cv2.resize(img, (640, 480), interpolation=cv2.INTER_AREA))
    k = 0
    while len(images) < n:
        ids = (3 * k, 3 * k + 1, 3 * k + 2)
        images.extend(f.image for f in synthetic.scene_views(ids, 2, seed=k))
        k += 1
    return [cv2.imencode(".jpg", im, [cv2.IMWRITE_JPEG_QUALITY, 85])[1].tobytes() for im in images[:n]]


def _stats(values: list[float]) -> tuple[float, float]:
    import numpy as np

    a = 1e3 * np.asarray(values)
    return float(np.median(a)), float(np.percentile(a, 95))


def run(args: argparse.Namespace) -> int:
    import time

    import cv2
    import numpy as np

    from onboard import config as config_mod
    from onboard.perception import model_setup
    from onboard.perception.backbone import DinoBackbone
    from onboard.perception.discovery import ObjectDiscoverer

    cfg = config_mod.load(args.config, args.overrides)
    pc = cfg.perception
    if args.input:
        w, h = (int(v) for v in args.input.lower().split("x"))
        pc.input_width, pc.input_height = w, h
    model_setup.setup_models(say=print)
    if args.dataset:
        from onboard.harness.bench.perception_real import run_dataset  # lazy, as the imports above

        return run_dataset(args, cfg)
    manifest = model_setup.read_manifest() or {}
    variants = []
    for name in (s.strip() for s in args.models.split(",") if s.strip()):
        if name in manifest.get("models", {}):
            variants.append((name, model_setup.default_build_dir() / manifest["models"][name]["file"]))
        else:
            variants.append((Path(name).stem, model_setup.resolve_model_path(name)))
    discoverers = {}
    for name, path in variants:
        bb = DinoBackbone(path, input_size=(pc.input_width, pc.input_height), threads=pc.threads)
        discoverers[name] = ObjectDiscoverer(pc, backbone=bb)
    frames = _frames(args.frames + args.warmup)
    stages = ("decode", "forward", "ncut", "embed", "total", "cpu")
    times = {name: {s: [] for s in stages} for name in discoverers}
    objects = {name: 0 for name in discoverers}
    load_before = os.getloadavg()
    for i, jpeg in enumerate(frames):
        for name, d in discoverers.items():
            c0 = time.process_time()
            t0 = time.perf_counter()
            img = cv2.imdecode(np.frombuffer(jpeg, np.uint8), cv2.IMREAD_COLOR)
            t_dec = time.perf_counter() - t0
            found = d.discover(img)
            cpu = time.process_time() - c0
            if i < args.warmup:
                continue
            t = d.timing
            for s, v in zip(stages, (t_dec, t.forward_s, t.ncut_s, t.embed_s, t_dec + t.total_s, cpu)):
                times[name][s].append(v)
            objects[name] += len(found)
    load_after = os.getloadavg()
    bb0 = next(iter(discoverers.values())).backbone
    print(f"perception per 640x480 frame, input {bb0.input_size[0]}x{bb0.input_size[1]} "
          f"(patch grid {bb0.input_size[1] // bb0.patch}x{bb0.input_size[0] // bb0.patch}), {pc.threads} threads, "
          f"embedding {pc.embedding}, {args.frames} frames per model, {os.cpu_count()} CPUs")
    print(f"load average before {load_before[0]:.2f}, after {load_after[0]:.2f} (other processes share the CPU); "
          f"wall-clock ms per stage, and the process CPU ms per frame (all threads; about the wall time on an idle "
          f"machine times the threads used)")
    header = f"{'model':16s}" + "".join(f"{s + ' med/p95 ms':>22s}" for s in stages) + f"{'objects/frame':>15s}"
    print(header)
    result = {}
    for name in discoverers:
        row = f"{name:16s}"
        result[name] = {}
        for s in stages:
            med, p95 = _stats(times[name][s])
            result[name][s] = {"median_ms": round(med, 1), "p95_ms": round(p95, 1)}
            row += f"{med:13.1f} / {p95:6.1f}"
        result[name]["objects_per_frame"] = objects[name] / max(1, args.frames)
        print(row + f"{result[name]['objects_per_frame']:15.2f}")
    for base in ("tokens", "saliency"):
        a, b = result.get(f"{base}_int8"), result.get(f"{base}_fp32")
        if a and b:
            print(f"{base}: int8/fp32 median ratio forward {a['forward']['median_ms'] / b['forward']['median_ms']:.2f}, "
                  f"total {a['total']['median_ms'] / b['total']['median_ms']:.2f}")
    if args.json:
        print(json.dumps({"input": list(bb0.input_size), "frames": args.frames, "load": [load_before[0], load_after[0]],
                          "results": result}, indent=2))
    return 0
