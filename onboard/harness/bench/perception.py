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
import time
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from onboard import config as config_mod
from onboard.harness.eval.results_doc import write_section
from onboard.harness.synthetic import perception as synthetic
from onboard.perception import model_setup

# onnxruntime and the modules that load it (the backbone, discovery, perception_real) are imported inside the
# functions that time them: `oasis bench --help` (every `oasis` command builds that parser) imports every
# benchmark module (start-up time).

HELP = "per-frame perception cost (forward, NCut, embeddings, total) for fp32 and int8 models"

VARIANT_NAMES = ("tokens_fp32", "tokens_int8", "saliency_fp32", "saliency_int8")


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--frames", type=int, default=20, help="timed frames per model (default 20)")
    p.add_argument("--warmup", type=int, default=2, help="untimed frames per model first (default 2)")
    p.add_argument("--models", default="tokens_fp32,tokens_int8,saliency_fp32,saliency_int8",
                   help=f"comma-separated variants of the manifest ({', '.join(VARIANT_NAMES)}) or .onnx paths")
    p.add_argument("--input", metavar="WxH", help="network input size (default: perception.input_width x input_height)")
    p.add_argument("--json", action="store_true", help="also print the numbers as JSON")
    p.add_argument("--providers", metavar="LIST",
                   help="execution providers to time, comma-separated perception.providers names (default: every one "
                        "this onnxruntime build has, e.g. cpu only on the stock x86 wheel)")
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
                   help="write the table to docs/RESULTS.md (section perception-real with --dataset, "
                        "perception-timing otherwise)")


def _frames(n: int) -> list[bytes]:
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
    a = 1e3 * np.asarray(values)
    return float(np.median(a)), float(np.percentile(a, 95))


def run(args: argparse.Namespace) -> int:
    cfg = config_mod.load(args.config, args.overrides)
    pc = cfg.perception
    if args.input:
        w, h = (int(v) for v in args.input.lower().split("x"))
        pc.input_width, pc.input_height = w, h
    model_setup.setup_models(say=print)
    if args.dataset:
        from onboard.harness.bench.perception_real import run_dataset  # loads onnxruntime (start-up time)

        return run_dataset(args, cfg)
    return time_models(args, cfg)


def _available_providers(requested: str | None) -> list[str]:
    """``perception.providers`` names to time: the given ones, or every one this onnxruntime build has."""
    import onnxruntime as ort  # start-up time (see the top)

    from onboard.perception.backbone import PROVIDER_NAMES

    if requested:
        return [p.strip() for p in requested.split(",") if p.strip()]
    available = set(ort.get_available_providers())
    return [short for short, name in PROVIDER_NAMES.items() if name in available]


def time_models(args: argparse.Namespace, cfg: Any) -> int:
    """The timing table: every (model variant, execution provider) on the same JPEG frames, interleaved
    frame by frame; wall and process-CPU milliseconds per stage."""
    from onboard.perception.backbone import DinoBackbone  # start-up time (see the top)
    from onboard.perception.discovery import ObjectDiscoverer

    pc = cfg.perception
    manifest = model_setup.read_manifest() or {}
    variants = []
    for name in (s.strip() for s in args.models.split(",") if s.strip()):
        if name in manifest.get("models", {}):
            variants.append((name, model_setup.default_build_dir() / manifest["models"][name]["file"]))
        else:
            variants.append((Path(name).stem, model_setup.resolve_model_path(name)))
    discoverers: dict[str, Any] = {}
    for provider in _available_providers(args.providers):
        for name, path in variants:
            bb = DinoBackbone(path, input_size=(pc.input_width, pc.input_height), threads=pc.threads,
                              providers=[provider])
            if bb.provider_notices:  # asked for a provider the build lacks: that row would only time the CPU again
                print(f"skipped {name} on {provider}: " + "; ".join(bb.provider_notices))
                continue
            discoverers[f"{name}@{provider}"] = ObjectDiscoverer(pc, backbone=bb)
    if not discoverers:
        print("nothing to time")
        return 1
    frames = _frames(args.frames + args.warmup)
    stages = ("decode", "forward", "ncut", "embed", "total")
    cpu_stages = ("forward", "cut+embed", "total")
    times = {key: {s: [] for s in stages} for key in discoverers}
    cpus = {key: {s: [] for s in cpu_stages} for key in discoverers}
    objects = dict.fromkeys(discoverers, 0)
    load_before = os.getloadavg()
    for i, jpeg in enumerate(frames):
        for key, d in discoverers.items():
            encodes: list[Any] = []
            encode = d.backbone.encode

            def recording_encode(*a: Any, _encode: Any = encode, _out: list = encodes, **k: Any) -> Any:
                feats = _encode(*a, **k)
                _out.append(feats)
                return feats

            d.backbone.encode = recording_encode  # the frame's forward (and crop re-encodings) with their CPU time
            try:
                c0 = time.process_time()
                t0 = time.perf_counter()
                img = cv2.imdecode(np.frombuffer(jpeg, np.uint8), cv2.IMREAD_COLOR)
                t_dec = time.perf_counter() - t0
                found = d.discover(img)
                cpu = time.process_time() - c0
            finally:
                del d.backbone.encode
            if i < args.warmup:
                continue
            t = d.timing
            for s, v in zip(stages, (t_dec, t.forward_s, t.ncut_s, t.embed_s, t_dec + t.total_s)):
                times[key][s].append(v)
            fwd_cpu = encodes[0].forward_cpu_s if encodes else 0.0
            for s, v in zip(cpu_stages, (fwd_cpu, cpu - fwd_cpu, cpu)):
                cpus[key][s].append(v)
            objects[key] += len(found)
    load_after = os.getloadavg()
    bb0 = next(iter(discoverers.values())).backbone
    head = (f"perception per 640x480 frame, input {bb0.input_size[0]}x{bb0.input_size[1]} (patch grid "
            f"{bb0.input_size[1] // bb0.patch}x{bb0.input_size[0] // bb0.patch}), {pc.threads} onnxruntime threads, "
            f"embedding {pc.embedding}, {args.frames} frames per row, {os.cpu_count()} CPUs, onnxruntime "
            f"{_ort_version()}")
    load = (f"load average before {load_before[0]:.2f}, after {load_after[0]:.2f} (other processes share the CPU: "
            f"wall time grows with the load, process CPU time much less)")
    print(head)
    print(load)
    print("wall-clock ms per stage (median / p95), then process CPU ms per frame (all threads): forward = "
          "preprocessing + model, cut+embed = decode + MaskCut + filters + embeddings")
    header = (f"{'model@provider':24s}" + "".join(f"{s + ' med/p95 ms':>23s}" for s in stages)
              + "".join(f"{'cpu ' + s:>16s}" for s in cpu_stages) + f"{'objects/frame':>15s}")
    print(header)
    result: dict[str, Any] = {}
    for key, d in discoverers.items():
        name, provider = key.split("@")
        entry: dict[str, Any] = {"model": name, "provider": d.backbone.provider,
                                 "attention": manifest.get("models", {}).get(name, {}).get("attention", "?")}
        row = f"{key:24s}"
        for s in stages:
            med, p95 = _stats(times[key][s])
            entry[s] = {"median_ms": round(med, 1), "p95_ms": round(p95, 1)}
            row += f"{med:14.1f} / {p95:6.1f}"
        for s in cpu_stages:
            med, _ = _stats(cpus[key][s])
            entry[f"cpu_{s}"] = {"median_ms": round(med, 1)}
            row += f"{med:16.1f}"
        entry["objects_per_frame"] = objects[key] / max(1, args.frames)
        result[key] = entry
        print(row + f"{entry['objects_per_frame']:15.2f}")
    for provider in {k.split("@")[1] for k in result}:
        for base in ("tokens", "saliency"):
            a, b = result.get(f"{base}_int8@{provider}"), result.get(f"{base}_fp32@{provider}")
            if a and b:
                print(f"{base} on {provider}: int8/fp32 median ratio forward "
                      f"{a['forward']['median_ms'] / b['forward']['median_ms']:.2f}, "
                      f"total {a['total']['median_ms'] / b['total']['median_ms']:.2f}")
    if args.json:
        print(json.dumps({"input": list(bb0.input_size), "frames": args.frames, "load": [load_before[0], load_after[0]],
                          "results": result}, indent=2))
    if getattr(args, "write_docs", False):
        _write_timing_doc(head, load, result, bb0.input_size)
    return 0


def _ort_version() -> str:
    import onnxruntime as ort  # start-up time (see the top)

    return ort.__version__


def _write_timing_doc(head: str, load: str, result: dict[str, Any], input_size: tuple[int, int]) -> None:
    lines = ["## Perception cost per frame", "",
             f"`oasis bench perception` (timing mode) on this machine: {head}; {load}.", "",
             ("| model | provider | attention | total wall median (p95) ms | forward wall ms | CPU ms per frame "
              "(forward / rest) | objects per frame |"),
             "|---|---|---|---|---|---|---|"]
    for entry in result.values():
        lines.append(f"| {entry['model']} | {entry['provider']} | {entry['attention']} | "
                     f"{entry['total']['median_ms']:.0f} ({entry['total']['p95_ms']:.0f}) | "
                     f"{entry['forward']['median_ms']:.0f} | {entry['cpu_total']['median_ms']:.0f} "
                     f"({entry['cpu_forward']['median_ms']:.0f} / {entry['cpu_cut+embed']['median_ms']:.0f}) | "
                     f"{entry['objects_per_frame']:.2f} |")
    lines += ["", (f"Targets (issue 13): median <= 250 ms and <= 350 CPU-ms per frame on 2 cores, with the default "
                   f"model at the default input ({input_size[0]}x{input_size[1]}).")]
    write_section(Path("docs/RESULTS.md"), "perception-timing", "\n".join(lines) + "\n")
    print("wrote docs/RESULTS.md (section perception-timing)")
