"""``oasis bench ekf``: EKF cost per IMU step and dead-reckoning drift on a synthetic lawnmower dive."""

from __future__ import annotations

import argparse
import time

# The benchmarked code is imported inside run(): `oasis bench --help` imports every benchmark module
# (start-up time).

HELP = "odometry EKF: microseconds per IMU step (median, p95) and drift vs truth on a synthetic dive"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--duration", type=float, default=120.0, help="dive length, s (default 120)")
    p.add_argument("--imu-hz", type=float, default=100.0, help="IMU rate, Hz (default 100)")
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--mode", choices=("dvl", "absolute"), default="dvl", help="ekf.mode (absolute adds 1 Hz fixes)")


def run(args: argparse.Namespace) -> int:
    import numpy as np

    from onboard.bus import types as msgs
    from onboard.config import from_dict
    from onboard.nav.ekf import EkfComponent
    from onboard.harness.synthetic.nav import simulate

    dive = simulate(args.duration, seed=args.seed, imu_hz=args.imu_hz, fix_hz=1.0 if args.mode == "absolute" else 0.0)
    ekf = EkfComponent(from_dict({"ekf": {"mode": args.mode}}))
    imu_us, other_us, errors = [], [], []
    for stream, _stamp, msg in dive.messages:
        t0 = time.perf_counter()
        out = ekf.handle(stream, msg)
        dt = (time.perf_counter() - t0) * 1e6
        (imu_us if stream == "autopilot/imu" else other_us).append(dt)
        for _name, o in out:
            p_true, _, _ = dive.truth_at(msgs.stamp_ns(o))
            p = o.pose.pose.position
            errors.append(np.array([p.x, p.y, p.z]) - p_true)
    imu_us, other_us, errors = np.array(imu_us), np.array(other_us), np.array(errors)
    horiz = np.hypot(errors[:, 0], errors[:, 1])
    print(
        f"dive: {args.duration:.0f} s, {dive.distance_m:.1f} m travelled, IMU {args.imu_hz:.0f} Hz, mode {args.mode}, "
        f"compass bias {np.degrees(dive.heading_bias_rad):+.2f} deg (drawn from the ekf.heading_bias_sigma_deg prior)"
    )
    print(
        f"EKF per IMU message (predict + measurements applied in that interval + odometry output):"
        f" median {np.median(imu_us):.0f} us, p95 {np.percentile(imu_us, 95):.0f} us, mean {imu_us.mean():.0f} us"
    )
    print(
        f"EKF per other message (buffered or applied): median {np.median(other_us):.0f} us, "
        f"p95 {np.percentile(other_us, 95):.0f} us"
    )
    print(
        f"position error vs truth: final horizontal {horiz[-1]:.3f} m ({100 * horiz[-1] / max(dive.distance_m, 1e-9):.2f} % of distance), "
        f"max {horiz.max():.3f} m, RMSE {np.sqrt(np.mean(np.sum(errors**2, axis=1))):.3f} m (3-D), depth RMSE "
        f"{np.sqrt(np.mean(errors[:, 2] ** 2)):.3f} m"
    )
    print("counts:", {k: v for k, v in ekf.stats.as_dict().items() if v})
    return 0
