"""``oasis bench mapper``: per-keyframe update time and memory of the iSAM2 mapper as the dive grows.

A synthetic dive (:mod:`onboard.harness.synthetic.mapping`) flies laps of a site with ``--landmarks``
objects (1 to 3 in view per camera frame, every object revisited on every lap, so every lap closes
loops on landmarks last seen a lap ago) until the mapper holds ``--keyframes`` keyframes. Every
``handle`` call that adds a keyframe is timed (message parsing, association with its joint marginal
for an object frame, the iSAM2 update with the factors staged since the last keyframe, the
marginalisation of keyframes behind ``mapper.smoother_window_s`` when a batch is due, the marginal
of the newest keyframe, the landmark estimates), and separately every object frame attached to an
existing keyframe (association only). Wall and process CPU time are both printed: the machine may
be shared (CPU time is the robust figure). Per ``--window`` keyframes: update median / p95 / p99,
the live graph's variables and factors and the process RSS at the end of the window; at the end the
RSS growth per hour of dive over the second half (after start-up allocations). ``--write-docs``
writes the summary into docs/RESULTS.md (section ``mapper``). Nothing is asserted.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import time
from pathlib import Path

# The benchmarked code is imported inside run(): `oasis bench --help` imports every benchmark module
# (start-up time).

HELP = "iSAM2 mapper: per-keyframe update time (median, p95, p99) and RSS as the dive grows"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--keyframes", type=int, default=5000, help="stop when the graph holds this many keyframes (default 5000)"
    )
    p.add_argument("--landmarks", type=int, default=15, help="objects at the site (default 15)")
    p.add_argument(
        "--method",
        default="semantic",
        choices=("odometry", "geometric", "uncertainty", "semantic", "oracle"),
        help="association method (default semantic)",
    )
    p.add_argument("--window", type=int, default=1000, help="keyframes per row of the table (default 1000)")
    p.add_argument("--camera-hz", type=float, default=1.0, help="object frames per second (default 1)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--write-docs", action="store_true", help="write the summary into docs/RESULTS.md (section mapper)")


def _rss_mb() -> float:
    """Resident set size of this process (MB, from /proc/self/statm; nan where there is none)."""
    try:
        with open("/proc/self/statm") as f:
            return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 1e6
    except (OSError, ValueError, IndexError):
        return float("nan")


def _pct(values: list[float], q: float) -> float:
    import numpy as np

    return float(np.percentile(values, q)) if values else float("nan")


def run(args: argparse.Namespace) -> int:
    import numpy as np

    from onboard.config import load
    from onboard.mapping.mapper import Mapper
    from onboard.harness.synthetic.mapping import DiveSpec, ape_rmse, make_dive

    cfg = load(args.config, args.overrides)
    cfg.association = dataclasses.replace(cfg.association, method=args.method)
    lap_s = 67.0 / DiveSpec().speed_mps  # the default site: a 24 m x 12 m rounded rectangle
    laps = max(1.0, 1.1 * args.keyframes * cfg.mapper.keyframe_interval_s / lap_s)
    spec = DiveSpec(
        laps=laps, n_objects=args.landmarks, camera_rate_hz=args.camera_hz, odom_rate_hz=5.0, seed=args.seed
    )
    t0 = time.perf_counter()
    dive = make_dive(spec)
    print(
        f"synthetic dive: {laps:.1f} laps of {dive.stats['perimeter_m']:.0f} m, {dive.stats['duration_s']:.0f} s, "
        f"{args.landmarks} objects, {len(dive.odometry)} odometry messages, {len(dive.measurements)} object frames "
        f"({dive.stats['observations']} observations), generated in {time.perf_counter() - t0:.1f} s"
    )
    mapper = Mapper(cfg)
    # (keyframes after the call, wall s, cpu s, keyframe added, loop closure)
    rows: list[tuple[int, float, float, bool, bool]] = []
    t_start = time.perf_counter()
    samples: dict[int, tuple[float, int, int, int]] = {}  # keyframes -> (RSS MB, variables, factors, dive stamp ns)
    rss0 = _rss_mb()
    for stream, _stamp, msg in dive.messages():
        n_kf, n_frames, n_lc = len(mapper.keyframes), mapper.counters["frames"], mapper.counters["loop_closures"]
        w, c = time.perf_counter(), time.process_time()
        mapper.handle(stream, msg)
        w, c = time.perf_counter() - w, time.process_time() - c
        added = len(mapper.keyframes) > n_kf
        if added or mapper.counters["frames"] > n_frames:
            rows.append((len(mapper.keyframes), w, c, added, mapper.counters["loop_closures"] > n_lc))
        if added and len(mapper.keyframes) % args.window == 0:
            samples[len(mapper.keyframes)] = (_rss_mb(), *mapper.graph_size(), _stamp)
        if len(mapper.keyframes) >= args.keyframes:
            break
    wall = time.perf_counter() - t_start
    print(
        f"method {args.method}: {len(mapper.keyframes)} keyframes, {len(mapper.table.promoted())} landmarks, "
        f"{mapper.counters['landmark_factors']} landmark factors, {mapper.counters['loop_closures']} loop closures, "
        f"{mapper.counters['frames']} object frames ({mapper.counters['frames_attached']} attached to a keyframe), "
        f"{wall:.1f} s wall"
    )
    print("keyframe update = one handle() that adds a keyframe: (association +) iSAM2 update + marginal + estimates;")
    print(
        "attached frame = an object frame on an existing keyframe: association only, its factors ride with the next update."
    )
    print("wall = perf_counter (includes other load on this machine), cpu = process_time of this process.")
    print()
    print(
        f"{'keyframes':>12} {'updates':>7} {'wall p50':>8} {'wall p95':>8} {'cpu p50':>7} {'cpu p95':>7} {'cpu p99':>7} "
        f"{'cpu max':>7} {'frame p95':>9}  {'variables':>9} {'factors':>7} {'RSS MB':>7}"
    )
    w = args.window
    table: list[str] = []
    for lo in range(0, len(mapper.keyframes), w):
        kf = [r for r in rows if lo < r[0] <= lo + w and r[3]]
        fr = [1e3 * r[2] for r in rows if lo < r[0] <= lo + w and not r[3]]
        if kf:
            kw, kc = [1e3 * r[1] for r in kf], [1e3 * r[2] for r in kf]
            hi = min(lo + w, len(mapper.keyframes))
            rss, nv, nf, _ = samples.get(hi, (_rss_mb(), *mapper.graph_size(), 0))
            line = (
                f"{lo + 1:>5}-{hi:<6} {len(kf):>7} {_pct(kw, 50):>8.2f} {_pct(kw, 95):>8.2f} {_pct(kc, 50):>7.2f} "
                f"{_pct(kc, 95):>7.2f} {_pct(kc, 99):>7.2f} {max(kc):>7.2f} {_pct(fr, 95):>9.2f}  {nv:>9} {nf:>7} {rss:>7.1f}"
            )
            print(line)
            table.append(
                f"| {lo + 1}-{hi} | {_pct(kc, 50):.2f} | {_pct(kc, 95):.2f} | {_pct(kc, 99):.2f} | {max(kc):.1f} | "
                f"{nv} | {nf} | {rss:.0f} |"
            )
    print("(ms; variables / factors of the live iSAM2 graph and RSS at the end of each row)")
    kw = [1e3 * r[1] for r in rows if r[3]]
    kc = [1e3 * r[2] for r in rows if r[3]]
    lc = [1e3 * r[2] for r in rows if r[4]]
    fr = [1e3 * r[2] for r in rows if not r[3]]
    first5k = [1e3 * r[2] for r in rows if r[3] and r[0] <= 5000]
    print()
    summary = (
        f"keyframe updates ({len(kc)}): cpu median {_pct(kc, 50):.2f} ms, p95 {_pct(kc, 95):.2f} ms, "
        f"p99 {_pct(kc, 99):.2f} ms, max {max(kc):.1f} ms (p95 over the first 5,000: {_pct(first5k, 95):.2f} ms; "
        f"target <= 5 ms); wall median {_pct(kw, 50):.2f} ms, p95 {_pct(kw, 95):.2f} ms"
    )
    print(summary)
    print(
        f"attached object frames ({len(fr)}): cpu median {_pct(fr, 50):.2f} ms, p95 {_pct(fr, 95):.2f} ms; "
        f"loop-closure updates ({len(lc)}): cpu median {_pct(lc, 50):.2f} ms, max {max(lc) if lc else float('nan'):.2f} ms"
    )
    growth = "RSS growth: too few rows"
    keys = sorted(samples)
    if len(keys) >= 3:
        a, b = keys[len(keys) // 2 - 1], keys[-1]
        hours = (samples[b][3] - samples[a][3]) / 3.6e12
        if hours > 0:
            growth = (
                f"RSS {rss0:.0f} MB before the dive, {samples[keys[0]][0]:.0f} MB at {keys[0]} keyframes, "
                f"{samples[b][0]:.0f} MB at {b}; growth {(samples[b][0] - samples[a][0]) / hours:+.1f} MB per hour of "
                f"dive over keyframes {a}-{b} ({hours:.2f} h)"
            )
    print(growth)
    print(
        f"smoother: window {cfg.mapper.smoother_window_s:g} s, batch {cfg.mapper.smoother_batch_keyframes}, "
        f"{mapper.counters['keyframes_marginalised']} keyframes marginalised in {mapper.counters['smoother_rebuilds']} rebuilds"
    )
    kt = mapper.keyframe_trajectory()
    est = np.array([p.translation() for _, p in kt])
    truth_ns = np.array([t for t, _ in dive.truth])
    idx = np.clip(np.searchsorted(truth_ns, [t for t, _ in kt]), 0, len(dive.truth) - 1)
    ref = np.array([dive.truth[i][1].translation() for i in idx])
    odo = np.array([mapper.keyframes[i].odom.pose.translation() for i in range(len(kt))])
    sanity = f"keyframe APE (Umeyama SE3) smoothed {ape_rmse(est, ref):.2f} m vs odometry {ape_rmse(odo, ref):.2f} m"
    print("sanity: " + sanity)
    if args.write_docs:
        from onboard.harness.eval.results_doc import write_section

        load = "load average {:.1f} / {:.1f} / {:.1f} on {} CPUs".format(*os.getloadavg(), os.cpu_count() or 0)
        text = "\n".join(
            [
                f"`oasis bench mapper --keyframes {args.keyframes}` ({load}; {args.landmarks} objects, laps of the synthetic site, "
                f"method {args.method}, smoother window {cfg.mapper.smoother_window_s:g} s): CPU ms per keyframe update",
                "",
                "| keyframes | median | p95 | p99 | max | live variables | live factors | RSS MB |",
                "|---|---:|---:|---:|---:|---:|---:|---:|",
                *table,
                "",
                summary + ".",
                "",
                growth + ".",
                "",
                sanity + ".",
            ]
        )
        write_section(Path("docs/RESULTS.md"), "mapper", text + "\n")
    return 0
