"""``oasis bench sim``: how fast each scenario generates offline, and how well camera and sonar overlap.

For each scenario: renders ``--frames`` camera frames and ``--pings`` sonar pings spread over
the dive (median and p95 milliseconds of CPU time, all threads, and of wall time), then writes
the whole dive (or ``--duration`` seconds of it) to a temporary MCAP at the offline camera rate
(``--camera-rate`` overrides it) and reports wall and CPU seconds, the real-time ratio, and the
camera/sonar overlap (:mod:`onboard.harness.sim.coverage`: share of fully visible objects in the sonar's
aperture, share ranged during their pass). Never asserts timings. ``--odometry`` instead runs the
odometry EKF over each scenario's nav streams only (:mod:`onboard.harness.eval.navdrift`) and reports its
drift: APE after SE(3) alignment, end error, the EKF's own sigma.
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

# The benchmarked code is imported inside run(): `oasis bench --help` imports every benchmark module
# (start-up time).

HELP = "simulator: camera frame / sonar ping CPU times, whole-scenario offline generation, camera/sonar overlap"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--scenarios", default="run1,run2,run3,run4,run5", help="comma-separated scenario names or files")
    p.add_argument("--frames", type=int, default=20, help="camera frames timed per scenario")
    p.add_argument("--pings", type=int, default=20, help="sonar pings timed per scenario")
    p.add_argument(
        "--duration",
        type=float,
        default=None,
        help="simulated seconds written per scenario (default: the whole scenario; 0 = skip writing)",
    )
    p.add_argument(
        "--camera-rate",
        type=float,
        default=None,
        metavar="HZ",
        help="camera frames per second written (default: the scenario's offline rate)",
    )
    p.add_argument("--json", metavar="FILE", help="also write the results as JSON")
    p.add_argument(
        "--odometry",
        action="store_true",
        help="only measure odometry drift: the EKF over the nav streams (no rendering), APE per scenario",
    )


def _stats(xs: list[float]) -> str:
    a = np.asarray(xs)
    return f"median {np.median(a):6.1f} ms  p95 {np.percentile(a, 95):6.1f} ms"


def _timed(fn, wall: list[float], cpu: list[float]) -> None:
    w0, c0 = time.perf_counter(), time.process_time()
    fn()
    wall.append((time.perf_counter() - w0) * 1e3)
    cpu.append((time.process_time() - c0) * 1e3)


def run(args: argparse.Namespace) -> int:
    from onboard.harness.sim.core import Simulation
    from onboard.harness.sim.coverage import coverage
    from onboard.harness.sim.offline import offline_camera_rate_hz, write_recording
    from onboard.harness.sim.scenario import load_scenario

    names = [s.strip() for s in args.scenarios.split(",") if s.strip()]
    if getattr(args, "odometry", False):
        from onboard.config import load

        return _odometry(names, args.json, load(getattr(args, "config", None), getattr(args, "overrides", None) or []))
    rows = []
    for name in names:
        sc = load_scenario(name)
        sim = Simulation(sc)
        T = sim.duration_s
        sim.render_frame(0.5 * T, 0)  # warm caches (textures, banks)
        cam_wall, cam_cpu, son_wall, son_cpu = [], [], [], []
        for k, t in enumerate(np.linspace(0.05 * T, 0.95 * T, args.frames)):
            _timed(lambda t=t, k=k: sim.render_frame(float(t), k), cam_wall, cam_cpu)  # noqa: B023 (timed now)
        settings = sim.sonar_settings()
        for k, t in enumerate(np.linspace(0.05 * T, 0.95 * T, args.pings)):
            rng = np.random.default_rng(k)

            def ping(t: float = float(t), rng: np.random.Generator = rng, sim: Simulation = sim) -> object:
                return sim.sonar.quantise(sim.render_ping(t, settings, rng), settings, sc.sonar.bits)  # noqa: B023 (timed now)

            _timed(ping, son_wall, son_cpu)
        print(
            f"{name}: camera {sc.camera.width}x{sc.camera.height}, {len(sc.objects)} objects: "
            f"cpu {_stats(cam_cpu)} | wall {_stats(cam_wall)}"
        )
        print(
            f"{name}: sonar {settings.beams} beams x {settings.n_ranges} bins: "
            f"cpu {_stats(son_cpu)} | wall {_stats(son_wall)}"
        )
        cov = coverage(sim, 2.0)
        print(
            f"{name}: overlap (camera at 2 Hz, objects >= 400 px): {cov.full_pair_share:.0%} of fully visible "
            f"sightings in the sonar aperture ({cov.pair_share:.0%} of all visible), "
            f"{cov.pass_share:.0%} ranged during their pass"
        )
        row = {
            "scenario": name,
            "camera_cpu_ms": float(np.median(cam_cpu)),
            "camera_wall_ms": float(np.median(cam_wall)),
            "sonar_cpu_ms": float(np.median(son_cpu)),
            "sonar_wall_ms": float(np.median(son_wall)),
            "overlap_full": cov.full_pair_share,
            "overlap_all": cov.pair_share,
            "overlap_pass": cov.pass_share,
        }
        if args.duration != 0:
            if args.duration is not None:
                sc = load_scenario(name, [f"duration_s={args.duration}"])
            rate = args.camera_rate or offline_camera_rate_hz(sc)
            with tempfile.TemporaryDirectory() as tmp:
                w0, c0 = time.perf_counter(), time.process_time()
                summary = write_recording(sc, Path(tmp) / f"{name}.mcap", camera_rate_hz=rate)
                wall, cpu = time.perf_counter() - w0, time.process_time() - c0
            print(
                f"{name}: wrote {summary.duration_s:.0f} s of dive in {wall:.1f} s wall / {cpu:.1f} s cpu "
                f"(x{summary.duration_s / wall:.1f} real time), {summary.bytes / 1e6:.0f} MB payload, "
                f"{summary.counts.get('camera/image', 0)} frames at {rate:g} Hz, "
                f"{summary.counts.get('sonar/ping', 0)} pings at {summary.sonar_rate_hz:g} Hz"
            )
            row.update(
                generate_wall_s=wall,
                generate_cpu_s=cpu,
                dive_s=summary.duration_s,
                camera_rate_hz=rate,
                megabytes=summary.bytes / 1e6,
            )
        rows.append(row)
    print(
        "\nscenario  camera_cpu_ms  sonar_cpu_ms  generate_wall_s  generate_cpu_s  dive_s  overlap_full  ranged_in_pass"
    )
    nan = float("nan")
    for r in rows:
        print(
            f"{r['scenario']:8s}  {r['camera_cpu_ms']:13.1f}  {r['sonar_cpu_ms']:12.1f}  "
            f"{r.get('generate_wall_s', nan):15.1f}  {r.get('generate_cpu_s', nan):14.1f}  {r.get('dive_s', nan):6.0f}  "
            f"{r['overlap_full']:12.0%}  {r['overlap_pass']:14.0%}"
        )
    if any("generate_wall_s" in r for r in rows):
        print(
            f"total: {sum(r.get('generate_wall_s', 0) for r in rows):.0f} s wall, "
            f"{sum(r.get('generate_cpu_s', 0) for r in rows):.0f} s cpu for "
            f"{sum(r.get('dive_s', 0) for r in rows):.0f} s of dives"
        )
    if args.json:
        Path(args.json).write_text(json.dumps(rows, indent=2) + "\n")
    return 0


def _odometry(names: list[str], json_path: str | None, base: Any = None) -> int:
    """``base``: the OASIS config (``--config`` / ``--set``) each scenario's own settings are laid over."""
    from dataclasses import asdict

    from onboard.harness.eval.navdrift import odometry_drift
    from onboard.harness.sim.scenario import load_scenario

    rows = []
    print("scenario  dive_s  path_m  APE_m  end_err_m  ekf_sigma_m  end_nees   (odometry EKF, nav streams only)")
    for name in names:
        sc = load_scenario(name)
        r = odometry_drift(sc, sc.oasis_config(base))
        rows.append(asdict(r))
        print(
            f"{name:8s}  {r.duration_s:6.0f}  {r.path_length_m:6.1f}  {r.ape_m:5.2f}  {r.end_error_m:9.2f}  "
            f"{r.end_sigma_m:11.2f}  {r.end_nees:8.1f}",
            flush=True,
        )
    if json_path:
        Path(json_path).write_text(json.dumps(rows, indent=2) + "\n")
    return 0
