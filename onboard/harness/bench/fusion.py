"""``oasis bench fusion``: opti-acoustic fusion cost per object on a realistic ping size."""

from __future__ import annotations

import argparse
import time

# The benchmarked code is imported inside run(): `oasis bench --help` imports every benchmark module
# (start-up time).

HELP = "opti-acoustic fusion: microseconds per object and per frame (median, p95) on 256 x 1500 pings"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--frames", type=int, default=300)
    p.add_argument("--objects", type=int, default=3, help="objects per frame")


def run(args: argparse.Namespace) -> int:
    import math

    import cv2
    import numpy as np

    from onboard.bus import types as msgs
    from onboard.config import OasisConfig
    from onboard.frames import RigidTransform
    from onboard.nav.fusion import FusionComponent
    from onboard.harness.synthetic.nav import synthetic_ping

    cfg = OasisConfig()
    fusion = FusionComponent(cfg)
    rng = np.random.default_rng(0)
    s_T_b = RigidTransform.from_config(cfg.frames.body_T_sonar).inverse()
    c_T_b = RigidTransform.from_config(cfg.frames.body_T_camera).inverse()
    c = cfg.camera
    K = np.array([[c.fx, 0.0, c.cx], [0.0, c.fy, c.cy], [0.0, 0.0, 1.0]])

    def pixel(p_body: np.ndarray) -> tuple[float, float]:
        uv, _ = cv2.projectPoints(
            c_T_b.apply(p_body).reshape(1, 3), np.zeros(3), np.zeros(3), K, np.asarray(c.distortion)
        )
        return float(uv[0, 0, 0]), float(uv[0, 0, 1])

    per_frame = []
    for k in range(args.frames):
        t = (10 + k) * 1_000_000_000
        pts = [np.array([rng.uniform(2, 8), rng.uniform(-2, 2), rng.uniform(-0.25, 0.25)]) for _ in range(args.objects)]
        targets = tuple((float(np.linalg.norm(s_T_b.apply(p))), math.atan2(*s_T_b.apply(p)[[1, 0]]), 0.9) for p in pts)
        fusion.handle(
            "sonar/ping",
            synthetic_ping(t, n_ranges=1500, range_resolution_m=0.01, targets=targets, background=0.1, spread=1),
        )
        objs = [
            msgs.ObjectObservation(
                index=i,
                truth_id=-1,
                class_id=-1,
                class_name="",
                centroid_u=pixel(pts[i])[0],
                centroid_v=pixel(pts[i])[1],
                bbox_x=0,
                bbox_y=0,
                bbox_width=1,
                bbox_height=1,
                area_px=1,
                score=1.0,
                mask_width=0,
                mask_height=0,
                mask_rle=msgs.u32([]),
                embedding_kind="pa",
                embedding_rows=1,
                embedding=msgs.f32(np.ones(384) / 19.6),
            )
            for i in range(args.objects)
        ]
        frame = msgs.ObjectObservations(
            header=msgs.header(t, "camera"), image_width=640, image_height=480, objects=objs
        )
        t0 = time.perf_counter()
        fusion.handle("perception/objects", frame)
        per_frame.append((time.perf_counter() - t0) * 1e6)
    per_frame = np.array(per_frame)
    print(
        f"fusion per frame of {args.objects} objects (ping decode + ranging + covariance): median {np.median(per_frame):.0f} us, "
        f"p95 {np.percentile(per_frame, 95):.0f} us; per object {np.median(per_frame) / args.objects:.0f} us"
    )
    print("counts:", fusion.stats.as_dict())
    return 0
