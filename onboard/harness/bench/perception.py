"""``oasis bench perception``: per-frame cost of discovery on 640x480 frames, per model and input size.

For each model variant (and each input size given with ``--input``), frames (synthetic scenes with 3 objects, plus the SUIM sample photos
resized to 640x480 when ../shared/data is present) are JPEG-encoded like camera frames and run
through the same path as the perception component: JPEG decode, backbone forward (with
preprocessing), MaskCut (artefact handling, cuts, upsampling, filters) and embeddings. Variants are
interleaved frame by frame so that load from other processes on the shared CPU hits them alike;
the table gives the median wall-clock and process CPU time (all threads; inflated far less than
wall-clock time by other processes' load) per stage, the input size, patch grid, model, execution
provider and onnxruntime thread count of each row (``--threads 1,2`` times each count), and each
row's ratio of the medians to the first row's. ``--overlap`` also times each row over the whole frame
sequence, serially and with the backbone of frame k+1 overlapping the cut of frame k
(:mod:`onboard.perception.overlap`): the wall time between finished frames and the CPU per frame.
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
    p.add_argument(
        "--models",
        default="tokens_fp32,tokens_int8,saliency_fp32,saliency_int8",
        help=f"comma-separated variants of the manifest ({', '.join(VARIANT_NAMES)}) or .onnx paths",
    )
    p.add_argument(
        "--input",
        metavar="WxH[,WxH...]",
        help="network input size(s) (default: perception.input_width x input_height); with several, every "
        "model is timed at each size, interleaved",
    )
    p.add_argument(
        "--threads",
        metavar="N[,N...]",
        help="onnxruntime intra-op threads (default: perception.threads); with several, every model is timed "
        "with each, interleaved",
    )
    p.add_argument(
        "--overlap",
        action="store_true",
        help="also time each row with the backbone of frame k+1 overlapping the cut of frame k "
        "(onboard/perception/overlap.py): frame interval and CPU per frame over the whole sequence",
    )
    p.add_argument("--json", action="store_true", help="also print the numbers as JSON")
    p.add_argument(
        "--providers",
        metavar="LIST",
        help="execution providers to time, comma-separated perception.providers names (default: every one "
        "this onnxruntime build has, e.g. cpu only on the stock x86 wheel)",
    )
    # --dataset: discovery quality on a labelled real image set (onboard/harness/bench/perception_real.py)
    p.add_argument(
        "--dataset",
        action="append",
        metavar="DIR",
        help="score discovery and re-identification on a labelled real image set (COCO or SUIM folder; "
        "repeatable) instead of timing models",
    )
    p.add_argument("--every", type=int, default=1, metavar="K", help="--dataset: every K-th image (default 1 = all)")
    p.add_argument(
        "--offset", type=int, default=0, help="--dataset: first image index (with --every 2: 1 = odd frames)"
    )
    p.add_argument("--limit", type=int, default=None, help="--dataset: at most this many images")
    p.add_argument(
        "--clips",
        metavar="IDS",
        help="--dataset: only these sequences (clip ids, comma-separated, e.g. 1,5,8: tune on some clips, "
        "report the others)",
    )
    p.add_argument(
        "--diagnose",
        action="store_true",
        help="--dataset: sort every labelled object by why it was missed (no cut there, cut rejected by "
        "which filter, cut too large / merged / too small), per clip",
    )
    p.add_argument(
        "--min-gap",
        type=int,
        default=10,
        metavar="N",
        help="--dataset: also score re-identification over pairs at least N frames apart (default 10)",
    )
    p.add_argument(
        "--cache",
        metavar="DIR",
        help="--dataset: cache whole-frame backbone outputs in DIR (e.g. "
        "out/perception-cache); the timing is then not meaningful",
    )
    p.add_argument(
        "--write-docs",
        action="store_true",
        help="write the table to docs/RESULTS.md (section perception-real with --dataset, perception-timing otherwise)",
    )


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
    sizes = parse_sizes(args.input) if args.input else []
    if sizes:
        pc.input_width, pc.input_height = sizes[0]
    model_setup.setup_models(say=print)
    if args.dataset:
        from onboard.harness.bench.perception_real import run_dataset  # loads onnxruntime (start-up time)

        return run_dataset(args, cfg)
    return time_models(args, cfg)


def parse_sizes(text: str) -> list[tuple[int, int]]:
    """``"448x336,392x294"`` -> [(448, 336), (392, 294)] (width, height in pixels)."""
    sizes = []
    for item in (t.strip() for t in text.split(",") if t.strip()):
        try:
            w, h = (int(v) for v in item.lower().split("x"))
        except ValueError:
            raise ValueError(f"input size {item!r} is not WxH (e.g. 448x336)") from None
        if w <= 0 or h <= 0:
            raise ValueError(f"input size {item!r} must be positive")
        sizes.append((w, h))
    return sizes


def _available_providers(requested: str | None) -> list[str]:
    """``perception.providers`` names to time: the given ones, or every one this onnxruntime build has."""
    import onnxruntime as ort  # start-up time (see the top)

    from onboard.perception.backbone import PROVIDER_NAMES

    if requested:
        return [p.strip() for p in requested.split(",") if p.strip()]
    available = set(ort.get_available_providers())
    return [short for short, name in PROVIDER_NAMES.items() if name in available]


def time_models(args: argparse.Namespace, cfg: Any) -> int:
    """The timing table: every (model variant, input size, execution provider) on the same JPEG frames,
    interleaved frame by frame; wall and process-CPU milliseconds per stage, and each row's ratio to
    the first row (the reference) of the medians."""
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
    sizes = (parse_sizes(args.input) if args.input else []) or [(pc.input_width, pc.input_height)]
    thread_counts = parse_threads(args.threads) if getattr(args, "threads", None) else [pc.threads]
    discoverers: dict[str, Any] = {}
    for provider in _available_providers(args.providers):
        for name, path in variants:
            for size in sizes:
                for threads in thread_counts:
                    bb = DinoBackbone(path, input_size=size, threads=threads, providers=[provider])
                    if bb.provider_notices:  # a provider the build lacks: that row would only time the CPU again
                        print(f"skipped {name} on {provider}: " + "; ".join(bb.provider_notices))
                        break
                    key = f"{name}@{bb.input_size[0]}x{bb.input_size[1]}@{provider}"
                    key += f"@t{threads}" if len(thread_counts) > 1 else ""
                    discoverers[key] = ObjectDiscoverer(pc, backbone=bb)
    if not discoverers:
        print("nothing to time")
        return 1
    frames = _frames(args.frames + args.warmup)
    times = {key: {s: [] for s in STAGES} for key in discoverers}
    cpus = {key: {s: [] for s in STAGES} for key in discoverers}
    objects = dict.fromkeys(discoverers, 0)
    load_before = os.getloadavg()
    for i, jpeg in enumerate(frames):
        for key, d in discoverers.items():
            wall, cpu, found = _timed_discover(d, jpeg)
            if i < args.warmup:
                continue
            for s in STAGES:
                times[key][s].append(wall[s])
                cpus[key][s].append(cpu[s])
            objects[key] += len(found)
    load_after = os.getloadavg()
    head = (
        f"perception per 640x480 frame, onnxruntime threads {','.join(map(str, thread_counts))}, spinning off, "
        f"embedding {pc.embedding}, "
        f"{args.frames} frames per row (+{args.warmup} warm-up), {os.cpu_count()} CPUs, onnxruntime {_ort_version()}"
    )
    load = (
        f"load average before {load_before[0]:.2f}, after {load_after[0]:.2f} (other processes share the CPU: "
        f"wall time grows with the load, process CPU time much less)"
    )
    print(head)
    print(load)
    print(
        "median ms per frame and stage, wall-clock then process CPU (all threads); forward = preprocessing + "
        "model, ncut = artefacts + MaskCut + mask filters, embed = embeddings"
    )
    header = (
        f"{'model':20s}{'input':>9s}{'grid':>7s}{'provider':>10s}{'threads':>8s}"
        + "".join(f"{'wall ' + s:>13s}" for s in STAGES)
        + f"{'wall p95':>10s}"
        + "".join(f"{'cpu ' + s:>12s}" for s in STAGES)
        + f"{'objects/frame':>15s}"
    )
    print(header)
    result: dict[str, Any] = {}
    for key, d in discoverers.items():
        name = key.split("@")[0]
        bb = d.backbone
        entry: dict[str, Any] = {
            "model": name,
            "file": bb.path.name,
            "provider": bb.provider,
            "threads": bb.threads,
            "input": list(bb.input_size),
            "grid": [bb.input_size[1] // bb.patch, bb.input_size[0] // bb.patch],
            "attention": manifest.get("models", {}).get(name, {}).get("attention", "?"),
        }
        for s in STAGES:
            med, p95 = _stats(times[key][s])
            entry[s] = {"median_ms": round(med, 1), "p95_ms": round(p95, 1)}
            entry[f"cpu_{s}"] = {"median_ms": round(_stats(cpus[key][s])[0], 1)}
        entry["objects_per_frame"] = objects[key] / max(1, args.frames)
        result[key] = entry
        print(
            f"{name:20s}{bb.input_size[0]:>5d}x{bb.input_size[1]:<3d}{entry['grid'][0]:>4d}x{entry['grid'][1]:<2d}"
            f"{bb.provider.replace('ExecutionProvider', ''):>10s}{bb.threads:>8d}"
            + "".join(f"{entry[s]['median_ms']:13.1f}" for s in STAGES)
            + f"{entry['total']['p95_ms']:10.1f}"
            + "".join(f"{entry['cpu_' + s]['median_ms']:12.1f}" for s in STAGES)
            + f"{entry['objects_per_frame']:15.2f}"
        )
    ref_key = next(iter(result))
    ref = result[ref_key]
    for key, entry in list(result.items())[1:]:
        ratios = {s: _ratio(entry, ref, s) for s in ("forward", "total")}
        print(
            f"{key} / {ref_key}: wall forward {ratios['forward'][0]:.2f}, total {ratios['total'][0]:.2f}; "
            f"CPU forward {ratios['forward'][1]:.2f}, total {ratios['total'][1]:.2f}"
        )
        entry["ratio_to_reference"] = {
            "reference": ref_key,
            **{f"{k}_{s}": v for s, r in ratios.items() for k, v in zip(("wall", "cpu"), r)},
        }
    if getattr(args, "overlap", False):
        _time_overlapped(discoverers, frames[args.warmup :], result)
    if args.json:
        print(json.dumps({"frames": args.frames, "load": [load_before[0], load_after[0]], "results": result}, indent=2))
    if getattr(args, "write_docs", False):
        _write_timing_doc(head, load, result, (pc.input_width, pc.input_height))
    return 0


STAGES = ("decode", "forward", "ncut", "embed", "total")


def parse_threads(text: str) -> list[int]:
    """``"1,2"`` -> [1, 2] (onnxruntime intra-op threads, each at least 1)."""
    counts = []
    for item in (t.strip() for t in text.split(",") if t.strip()):
        if not item.isdigit() or int(item) < 1:
            raise ValueError(f"thread count {item!r} is not a positive integer")
        counts.append(int(item))
    return counts


def _time_overlapped(discoverers: dict[str, Any], jpegs: list[bytes], result: dict[str, Any], passes: int = 2) -> None:
    """Each row over the whole frame sequence, serially and with the backbone of frame k+1 overlapping the
    cut of frame k; rows and modes alternate pass by pass (ABBA) against drifting load. Prints and stores
    the wall-clock interval between finished frames and the process CPU per frame, medians over passes."""
    from onboard.perception.overlap import discover_overlapped  # loads onnxruntime (start-up time)

    images = [cv2.imdecode(np.frombuffer(j, np.uint8), cv2.IMREAD_COLOR) for j in jpegs]
    runs: dict[tuple[str, str], list[tuple[float, float]]] = {}
    for p in range(passes):
        keys = list(discoverers) if p % 2 == 0 else list(reversed(discoverers))
        for key in keys:
            d = discoverers[key]
            for mode in ("serial", "overlapped") if p % 2 == 0 else ("overlapped", "serial"):
                c0, t0 = time.process_time(), time.perf_counter()
                if mode == "serial":
                    for im in images:
                        d.discover(im)
                else:
                    for _ in discover_overlapped(d, images):
                        pass
                n = max(1, len(images))
                runs.setdefault((key, mode), []).append(
                    ((time.perf_counter() - t0) / n, (time.process_time() - c0) / n)
                )
    print(
        f"whole sequence of {len(images)} decoded frames, {passes} passes (ABBA), median: wall ms between finished "
        "frames and process CPU ms per frame, serial vs backbone of frame k+1 overlapping the cut of frame k"
    )
    print(f"{'row':44s}{'serial wall':>13s}{'serial cpu':>12s}{'overlap wall':>14s}{'overlap cpu':>13s}")
    for key in discoverers:
        ser = 1e3 * np.median(np.asarray(runs[(key, "serial")]), axis=0)
        ovl = 1e3 * np.median(np.asarray(runs[(key, "overlapped")]), axis=0)
        result[key]["sequence"] = {
            "serial_interval_ms": round(float(ser[0]), 1),
            "serial_cpu_ms": round(float(ser[1]), 1),
            "overlapped_interval_ms": round(float(ovl[0]), 1),
            "overlapped_cpu_ms": round(float(ovl[1]), 1),
        }
        print(f"{key:44s}{ser[0]:13.1f}{ser[1]:12.1f}{ovl[0]:14.1f}{ovl[1]:13.1f}")


def _ratio(entry: dict[str, Any], ref: dict[str, Any], stage: str) -> tuple[float, float]:
    """(wall, CPU) median ratio of ``entry`` to ``ref`` for one stage."""
    wall = entry[stage]["median_ms"] / max(ref[stage]["median_ms"], 1e-9)
    cpu = entry[f"cpu_{stage}"]["median_ms"] / max(ref[f"cpu_{stage}"]["median_ms"], 1e-9)
    return wall, cpu


def _timed_discover(d: Any, jpeg: bytes) -> tuple[dict[str, float], dict[str, float], list[Any]]:
    """Decode + discover one JPEG frame; (wall seconds per stage, process CPU seconds per stage, objects).

    The backbone's forward reports its own CPU time; the cut's CPU time is measured around the
    discoverer's cut step when it has one (``_cut``), else the rest after the forward counts as ncut.
    """
    encodes: list[Any] = []
    cut_cpu: list[float] = []
    encode = d.backbone.encode
    cut = getattr(d, "_cut", None)

    def recording_encode(*a: Any, **k: Any) -> Any:
        feats = encode(*a, **k)
        encodes.append(feats)
        return feats

    def recording_cut(*a: Any, **k: Any) -> Any:
        c = time.process_time()
        try:
            return cut(*a, **k)
        finally:
            cut_cpu.append(time.process_time() - c)

    d.backbone.encode = recording_encode  # the frame's forward (and crop re-encodings) with their CPU time
    if cut is not None:
        d._cut = recording_cut
    try:
        c0 = time.process_time()
        t0 = time.perf_counter()
        img = cv2.imdecode(np.frombuffer(jpeg, np.uint8), cv2.IMREAD_COLOR)
        t_dec, c_dec = time.perf_counter() - t0, time.process_time() - c0
        found = d.discover(img)
        cpu_total = time.process_time() - c0
    finally:
        del d.backbone.encode
        if cut is not None:
            del d._cut
    t = d.timing
    fwd_cpu = encodes[0].forward_cpu_s if encodes else 0.0
    ncut_cpu = cut_cpu[0] if cut_cpu else cpu_total - c_dec - fwd_cpu
    wall = {"decode": t_dec, "forward": t.forward_s, "ncut": t.ncut_s, "embed": t.embed_s, "total": t_dec + t.total_s}
    cpu = {
        "decode": c_dec,
        "forward": fwd_cpu,
        "ncut": ncut_cpu,
        "embed": max(0.0, cpu_total - c_dec - fwd_cpu - ncut_cpu),
        "total": cpu_total,
    }
    return wall, cpu, found


def _ort_version() -> str:
    import onnxruntime as ort  # start-up time (see the top)

    return ort.__version__


def _write_timing_doc(head: str, load: str, result: dict[str, Any], input_size: tuple[int, int]) -> None:
    lines = [
        "## Perception cost per frame",
        "",
        f"`oasis bench perception` (timing mode) on this machine: {head}; {load}.",
        "",
        (
            "| model | input (grid) | provider | threads | attention | total wall median (p95) ms | forward wall ms | "
            "CPU ms per frame (forward / ncut / embed) | CPU vs first row | objects per frame | "
            "sequence: ms between frames serial / overlapped (CPU ms per frame) |"
        ),
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for entry in result.values():
        ratio = entry.get("ratio_to_reference", {}).get("cpu_total")
        seq = entry.get("sequence")
        sequence = (
            f"{seq['serial_interval_ms']:.0f} / {seq['overlapped_interval_ms']:.0f} ({seq['serial_cpu_ms']:.0f} / "
            f"{seq['overlapped_cpu_ms']:.0f})"
            if seq
            else "not timed (--overlap)"
        )
        lines.append(
            f"| {entry['model']} | {entry['input'][0]}x{entry['input'][1]} ({entry['grid'][0]}x"
            f"{entry['grid'][1]}) | {entry['provider']} | {entry['threads']} | {entry['attention']} | "
            f"{entry['total']['median_ms']:.0f} ({entry['total']['p95_ms']:.0f}) | "
            f"{entry['forward']['median_ms']:.0f} | {entry['cpu_total']['median_ms']:.0f} "
            f"({entry['cpu_forward']['median_ms']:.0f} / {entry['cpu_ncut']['median_ms']:.0f} / "
            f"{entry['cpu_embed']['median_ms']:.0f}) | {'1.00' if ratio is None else f'{ratio:.2f}'} | "
            f"{entry['objects_per_frame']:.2f} | {sequence} |"
        )
    lines += [
        "",
        (
            f"Targets (issue 13): median <= 250 ms and <= 350 CPU-ms per frame on 2 cores, with the default "
            f"model at the default input ({input_size[0]}x{input_size[1]})."
        ),
    ]
    write_section(Path("docs/RESULTS.md"), "perception-timing", "\n".join(lines) + "\n")
    print("wrote docs/RESULTS.md (section perception-timing)")
