"""``oasis bench mapper``: per-keyframe update time of the iSAM2 mapper as the graph grows.

A synthetic dive (:mod:`onboard.harness.synthetic.mapping`) flies laps of a site with ``--landmarks``
objects (1 to 3 in view per camera frame, every object revisited on every lap) until the mapper
holds ``--keyframes`` keyframes. Every ``handle`` call that adds a keyframe is timed (message
parsing, association with its joint marginal for an object frame, the iSAM2 update with the
factors staged since the last keyframe, the marginal of the newest keyframe, the landmark
estimates), and separately every object frame attached to an existing keyframe (association
only). Wall and process CPU time are both printed: the machine may be shared. Nothing is asserted.
"""

from __future__ import annotations

import argparse
import dataclasses
import time

# The benchmarked code is imported inside run(): `oasis bench --help` imports every benchmark module
# (start-up time).

HELP = "iSAM2 mapper: per-keyframe update time (median, p95) as the graph grows"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--keyframes", type=int, default=5000, help="stop when the graph holds this many keyframes (default 5000)")
    p.add_argument("--landmarks", type=int, default=15, help="objects at the site (default 15)")
    p.add_argument("--method", default="semantic", choices=("odometry", "geometric", "uncertainty", "semantic", "oracle"),
                   help="association method (default semantic)")
    p.add_argument("--window", type=int, default=500, help="keyframes per row of the table (default 500)")
    p.add_argument("--camera-hz", type=float, default=1.0, help="object frames per second (default 1)")
    p.add_argument("--seed", type=int, default=0)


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
    lap_s = 67.0 / DiveSpec().speed_mps            # the default site: a 24 m x 12 m rounded rectangle
    laps = max(1.0, 1.1 * args.keyframes * cfg.mapper.keyframe_interval_s / lap_s)
    spec = DiveSpec(laps=laps, n_objects=args.landmarks, camera_rate_hz=args.camera_hz, odom_rate_hz=5.0, seed=args.seed)
    t0 = time.perf_counter()
    dive = make_dive(spec)
    print(f"synthetic dive: {laps:.1f} laps of {dive.stats['perimeter_m']:.0f} m, {dive.stats['duration_s']:.0f} s, "
          f"{args.landmarks} objects, {len(dive.odometry)} odometry messages, {len(dive.measurements)} object frames "
          f"({dive.stats['observations']} observations), generated in {time.perf_counter() - t0:.1f} s")
    mapper = Mapper(cfg)
    # (keyframes after the call, wall s, cpu s, keyframe added, loop closure)
    rows: list[tuple[int, float, float, bool, bool]] = []
    t_start = time.perf_counter()
    for stream, _stamp, msg in dive.messages():
        n_kf, n_frames, n_lc = len(mapper.keyframes), mapper.counters["frames"], mapper.counters["loop_closures"]
        w, c = time.perf_counter(), time.process_time()
        mapper.handle(stream, msg)
        w, c = time.perf_counter() - w, time.process_time() - c
        added = len(mapper.keyframes) > n_kf
        if added or mapper.counters["frames"] > n_frames:
            rows.append((len(mapper.keyframes), w, c, added, mapper.counters["loop_closures"] > n_lc))
        if len(mapper.keyframes) >= args.keyframes:
            break
    wall = time.perf_counter() - t_start
    print(f"method {args.method}: {len(mapper.keyframes)} keyframes, {len(mapper.table.promoted())} landmarks, "
          f"{mapper.counters['landmark_factors']} landmark factors, {mapper.counters['loop_closures']} loop closures, "
          f"{mapper.counters['frames']} object frames ({mapper.counters['frames_attached']} attached to a keyframe), "
          f"{wall:.1f} s wall")
    print("keyframe update = one handle() that adds a keyframe: (association +) iSAM2 update + marginal + estimates;")
    print("attached frame = an object frame on an existing keyframe: association only, its factors ride with the next update.")
    print("wall = perf_counter (includes other load on this machine), cpu = process_time of this process.")
    print()
    print(f"{'keyframes':>12} {'kf updates':>10} {'wall p50':>9} {'wall p95':>9} {'cpu p50':>8} {'cpu p95':>8} {'cpu max':>8}"
          f" {'frames':>7} {'frame cpu p95':>14}   (ms)")
    w = args.window
    for lo in range(0, len(mapper.keyframes), w):
        kf = [r for r in rows if lo < r[0] <= lo + w and r[3]]
        fr = [1e3 * r[2] for r in rows if lo < r[0] <= lo + w and not r[3]]
        if kf:
            kw, kc = [1e3 * r[1] for r in kf], [1e3 * r[2] for r in kf]
            print(f"{lo + 1:>5}-{lo + w:<6} {len(kf):>10} {_pct(kw, 50):>9.2f} {_pct(kw, 95):>9.2f} {_pct(kc, 50):>8.2f} "
                  f"{_pct(kc, 95):>8.2f} {max(kc):>8.2f} {len(fr):>7} {_pct(fr, 95):>14.2f}")
    kw = [1e3 * r[1] for r in rows if r[3]]
    kc = [1e3 * r[2] for r in rows if r[3]]
    lc = [1e3 * r[2] for r in rows if r[4]]
    fr = [1e3 * r[2] for r in rows if not r[3]]
    print()
    print(f"keyframe updates ({len(kc)}): cpu median {_pct(kc, 50):.2f} ms, p95 {_pct(kc, 95):.2f} ms, p99 {_pct(kc, 99):.2f} ms; "
          f"wall median {_pct(kw, 50):.2f} ms, p95 {_pct(kw, 95):.2f} ms   (target p95 <= 5 ms)")
    print(f"attached object frames ({len(fr)}): cpu median {_pct(fr, 50):.2f} ms, p95 {_pct(fr, 95):.2f} ms; "
          f"loop-closure updates ({len(lc)}): cpu median {_pct(lc, 50):.2f} ms, max {max(lc) if lc else float('nan'):.2f} ms")
    kt = mapper.keyframe_trajectory()
    est = np.array([p.translation() for _, p in kt])
    ref = np.array([dive.truth_at(t).translation() for t, _ in kt])
    odo = np.array([mapper.keyframes[i].odom.pose.translation() for i in range(len(kt))])
    print(f"sanity: keyframe APE (Umeyama SE3) smoothed {ape_rmse(est, ref):.2f} m vs odometry {ape_rmse(odo, ref):.2f} m")
    return 0
