"""The feature-based visual baseline of ``oasis eval`` (method ``orb-vo``): ORB visual odometry on a dive's frames.

The paper's Table III has an ORB-SLAM3 column: on Run 5 it tracked only 27 % of the run (moving
caustics) and reached 2.28 m APE there. This runs :class:`onboard.nav.visual_odometry.OrbVisualOdometry`
over the recorded ``camera/image`` frames of a simulated dive (intrinsics from ``camera/info``, the
camera extrinsics of the scenario's configuration), with the metres travelled between frames from
``dvl/velocity`` (|v| integrated) or, on a dive without DVL, from the smoothed ``nav/fix`` positions
(``[vo] scale_source``). No front end is needed: it reads the simulator's recording directly.

Scoring, like the other methods (onboard/harness/eval/score.py) but over the *tracked part*: the
trajectory holds the poses of the tracked frames (chained through re-initialisations, so the motion
during a lost stretch is missing from it), APE after one SE(3) alignment and RPE per metre on it; the
tracked fraction (tracked frame pairs / all pairs) is stated beside it, and the APE of the longest
tracked segment alone (aligned on itself) too. Per-pair inlier counts are kept to say where and why
tracking fails.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from onboard.bus.recording import RecordingReader
from onboard.config import EvalConfig, OasisConfig, VisualOdometryConfig
from onboard.frames import RigidTransform, quat_from_rot
from onboard.harness.eval.collect import LandmarkArrays
from onboard.harness.eval.metrics import Trajectory, ape_translation
from onboard.harness.eval.score import MethodScore, score_method
from onboard.nav.visual_odometry import (
    LOST,
    CameraIntrinsics,
    OrbVisualOdometry,
    VoStep,
    distance_from_positions,
    distance_from_velocities,
)

INPUT_STREAMS = ("camera/image", "camera/info", "dvl/velocity", "nav/fix")
BIN_S = 10.0  # the inlier series of the report: medians over bins of this many seconds


@dataclass
class ScaleSource:
    """The metres travelled between two stamps, from DVL velocities or absolute fixes."""

    kind: str  # dvl or fix
    stamps_ns: np.ndarray
    values: np.ndarray  # (N, 3): velocities (m/s) or positions (m, world)
    settings: VisualOdometryConfig

    def travelled_m(self, t0_ns: int, t1_ns: int) -> float | None:
        s = self.settings
        if self.kind == "dvl":
            return distance_from_velocities(self.stamps_ns, self.values, t0_ns, t1_ns, s.max_scale_gap_s)
        return distance_from_positions(self.stamps_ns, self.values, t0_ns, t1_ns, s.fix_window_s, s.max_scale_gap_s)


@dataclass
class VoInputs:
    frames: list[tuple[int, bytes]]  # (stamp ns, JPEG)
    intrinsics: CameraIntrinsics | None  # from the first camera/info
    dvl: tuple[np.ndarray, np.ndarray]  # valid velocity solutions: stamps, (N, 3) m/s
    fixes: tuple[np.ndarray, np.ndarray]  # stamps, (N, 3) m world NED


def read_inputs(recording: Path, *, end_ns: int | None = None) -> VoInputs:
    frames: list[tuple[int, bytes]] = []
    intr = None
    dvl_t: list[int] = []
    dvl_v: list[list[float]] = []
    fix_t: list[int] = []
    fix_p: list[list[float]] = []
    with RecordingReader(recording) as reader:
        for stream, stamp, msg in reader.decoded(list(INPUT_STREAMS), end_ns=end_ns):
            if stream == "camera/image":
                frames.append((int(stamp), bytes(msg.data)))
            elif stream == "camera/info" and intr is None:
                intr = CameraIntrinsics.from_camera_info(msg)
            elif stream == "dvl/velocity" and msg.valid:
                v = msg.velocity
                dvl_t.append(int(stamp))
                dvl_v.append([v.x, v.y, v.z])
            elif stream == "nav/fix":
                p = msg.pose.pose.position
                fix_t.append(int(stamp))
                fix_p.append([p.x, p.y, p.z])

    def arrays(t: list[int], x: list[list[float]]) -> tuple[np.ndarray, np.ndarray]:
        return np.asarray(t, dtype=np.int64), np.asarray(x, dtype=float).reshape(-1, 3)

    frames.sort(key=lambda f: f[0])
    return VoInputs(frames, intr, arrays(dvl_t, dvl_v), arrays(fix_t, fix_p))


def scale_source(inputs: VoInputs, settings: VisualOdometryConfig) -> ScaleSource:
    kind = settings.scale_source
    if kind == "auto":
        kind = "dvl" if inputs.dvl[0].size >= 2 else "fix"
    t, x = inputs.dvl if kind == "dvl" else inputs.fixes
    if t.size < 2:
        raise ValueError(
            f"[vo] scale_source {kind}: the recording has {t.size} "
            f"{'valid dvl/velocity' if kind == 'dvl' else 'nav/fix'} messages"
        )
    return ScaleSource(kind, t, x, settings)


@dataclass
class VoRun:
    steps: list[VoStep]
    scale: str
    undecodable: int = 0
    wall_s: float = 0.0
    cpu_s: float = 0.0
    intrinsics_from: str = "camera/info"

    def trajectory(self) -> Trajectory:
        """world_T_body at every tracked frame (and the first), VO world."""
        keep = [s for s in self.steps if s.status != LOST]
        if not keep:
            return Trajectory(np.zeros(0, np.int64), np.zeros((0, 3)), np.zeros((0, 4)))
        return Trajectory.sorted_unique(
            [s.stamp_ns for s in keep],
            [s.world_T_body.t for s in keep],
            [quat_from_rot(s.world_T_body.R) for s in keep],
        )

    def segments(self) -> list[Trajectory]:
        """The tracked segments (poses between re-initialisations), longest in time first."""
        by: dict[int, list[VoStep]] = {}
        for s in self.steps:
            if s.status != LOST:
                by.setdefault(s.segment, []).append(s)
        out = [
            Trajectory.sorted_unique(
                [s.stamp_ns for s in v], [s.world_T_body.t for s in v], [quat_from_rot(s.world_T_body.R) for s in v]
            )
            for v in by.values()
        ]
        return sorted(out, key=lambda tr: -(int(tr.stamps_ns[-1]) - int(tr.stamps_ns[0])))


def run_vo(
    recording: Path, cfg: OasisConfig, *, end_ns: int | None = None, progress: Callable[[int, int], None] | None = None
) -> VoRun:
    """ORB VO over the frames of ``recording`` with the configuration's ``[vo]`` settings and camera extrinsics."""
    t0, c0 = time.perf_counter(), time.process_time()
    inputs = read_inputs(recording, end_ns=end_ns)
    if len(inputs.frames) < 2:
        raise ValueError(f"the recording has {len(inputs.frames)} camera/image frames")
    intr, where = inputs.intrinsics, "camera/info"
    if intr is None:
        intr, where = CameraIntrinsics.from_config(cfg.camera), "config [camera]"
    scale = scale_source(inputs, cfg.vo)
    vo = OrbVisualOdometry(intr, cfg.vo, RigidTransform.from_config(cfg.frames.body_T_camera))
    steps: list[VoStep] = []
    bad = 0
    for k, (stamp, jpeg) in enumerate(inputs.frames):
        img = cv2.imdecode(np.frombuffer(jpeg, np.uint8), cv2.IMREAD_GRAYSCALE)
        if img is None:
            bad += 1  # counted, skipped: the next frame pairs with the last good one
            continue
        ref = vo.reference_stamp_ns
        travelled = scale.travelled_m(ref, stamp) if ref is not None else None
        steps.append(vo.process(stamp, img, travelled))
        if progress:
            progress(k + 1, len(inputs.frames))
    return VoRun(steps, scale.kind, bad, time.perf_counter() - t0, time.process_time() - c0, where)


def _percentiles(x: np.ndarray) -> dict[str, float | None]:
    if x.size == 0:
        return {"median": None, "p10": None, "p90": None, "mean": None}
    return {
        "median": float(np.median(x)),
        "p10": float(np.percentile(x, 10)),
        "p90": float(np.percentile(x, 90)),
        "mean": float(np.mean(x)),
    }


def visual_summary(run: VoRun, truth: Trajectory, settings: EvalConfig) -> dict[str, Any]:
    """Tracked fraction, segments, inlier statistics and their series over time (bins of BIN_S), lost reasons,
    and the APE of the longest tracked segment (aligned on itself)."""
    pairs = [s for s in run.steps if s.status != "first"]
    tracked = [s for s in pairs if s.tracked]
    moving = [s for s in pairs if s.status != "static"]  # static pairs fit nothing: no inlier count
    inl = np.array([s.inliers for s in moving], dtype=float)
    matches = np.array([s.matches for s in pairs], dtype=float)
    kps = np.array([s.keypoints for s in run.steps], dtype=float)
    reasons: dict[str, int] = {}
    for s in pairs:
        if s.status == LOST:
            reasons[s.cause] = reasons.get(s.cause, 0) + 1
    t0 = run.steps[0].stamp_ns if run.steps else 0
    series: list[dict[str, Any]] = []
    if pairs:
        rel = np.array([(s.stamp_ns - t0) * 1e-9 for s in pairs])
        inl_all = np.array([s.inliers if s.status != "static" else np.nan for s in pairs], dtype=float)
        for b in range(int(rel.max() // BIN_S) + 1):
            sel = (rel >= b * BIN_S) & (rel < (b + 1) * BIN_S)
            if sel.any():
                fitted = inl_all[sel][~np.isnan(inl_all[sel])]
                series.append(
                    {
                        "t_s": b * BIN_S,
                        "inliers_median": float(np.median(fitted)) if fitted.size else None,
                        "matches_median": float(np.median(matches[sel])),
                        "tracked_share": float(np.mean([pairs[i].tracked for i in np.flatnonzero(sel)])),
                    }
                )
    segs = run.segments()
    longest: dict[str, Any] = {"duration_s": None, "poses": 0, "ape_rmse_m": None, "path_m": None}
    if segs:
        seg = segs[0]
        longest["duration_s"] = (int(seg.stamps_ns[-1]) - int(seg.stamps_ns[0])) * 1e-9
        longest["poses"] = len(seg)
        if len(seg) >= 3:
            try:
                ape = ape_translation(
                    truth, seg, align=settings.align, max_diff_s=settings.max_time_diff_s, sync=settings.sync
                )
                longest["ape_rmse_m"] = float(ape.rmse)
                longest["path_m"] = float(ape.association.ref.path_length_m())
            except ValueError:
                pass
    dur = (truth.stamps_ns[-1] - truth.stamps_ns[0]) * 1e-9 if len(truth) > 1 else 0.0
    return {
        "frames": len(run.steps),
        "pairs": len(pairs),
        "tracked_pairs": len(tracked),
        "tracked_fraction": len(tracked) / len(pairs) if pairs else 0.0,
        "static_pairs": sum(1 for s in pairs if s.status == "static"),
        "segments": len(segs),
        "reinitialisations": sum(1 for s in pairs if s.status == LOST),
        "lost_reasons": reasons,
        "scale_source": run.scale,
        "intrinsics": run.intrinsics_from,
        "undecodable_frames": run.undecodable,
        "keypoints": _percentiles(kps),
        "matches": _percentiles(matches),
        "inliers": _percentiles(inl),
        "inliers_tracked": _percentiles(np.array([s.inliers for s in tracked], dtype=float)),
        "series": series,
        "longest_segment": longest,
        "pair_t_s": [round((s.stamp_ns - t0) * 1e-9, 3) for s in pairs],
        "pair_inliers": [s.inliers for s in pairs],
        "pair_matches": [s.matches for s in pairs],
        "pair_tracked": [s.tracked for s in pairs],
        "longest_segment_share": (longest["duration_s"] / dur) if longest["duration_s"] and dur > 0 else 0.0,
        "vo_s": run.wall_s,
    }


def score_visual(
    key: str,
    label: str,
    recording: Path,
    cfg: OasisConfig,
    truth: Trajectory,
    log: Callable[[str], None],
    title: str = "",
) -> MethodScore:
    """Run the VO on a dive's recording and score it: APE/RPE over the tracked part, and ``visual`` (the summary)."""
    try:
        run = run_vo(recording, cfg)
    except ValueError as exc:  # no scale source, or no frames: the method has no result, the others go on
        sc = score_method(
            key,
            label,
            truth,
            Trajectory(np.zeros(0, np.int64), np.zeros((0, 3)), np.zeros((0, 4))),
            LandmarkArrays.empty(),
            None,
            cfg.eval,
        )
        sc.notes = [f"{label} not run: {exc}"]
        log(f"[eval] WARNING {title} {label}: not run: {exc}")
        return sc
    est = run.trajectory()
    sc = score_method(key, label, truth, est, LandmarkArrays.empty(), None, cfg.eval)
    sc.notes = [n for n in sc.notes if "ground-truth objects" not in n]  # a VO makes no map
    sc.visual = visual_summary(run, truth, cfg.eval)
    sc.wall_s, sc.cpu_s = run.wall_s, run.cpu_s
    sc.component_s = {"orb_vo": run.wall_s}
    v = sc.visual
    ape = "–" if sc.ape is None else f"{sc.ape.rmse:.2f}"
    log(
        f"[eval] {title} {label:<20} APE {ape} m over the tracked {100 * v['tracked_fraction']:.0f} % "
        f"({v['tracked_pairs']}/{v['pairs']} frame pairs, {v['segments']} segments, scale {v['scale_source']}); "
        f"inliers median {v['inliers']['median']} (p10 {v['inliers']['p10']}); lost: {v['lost_reasons']}; "
        f"{run.wall_s:.1f} s"
    )
    return sc
