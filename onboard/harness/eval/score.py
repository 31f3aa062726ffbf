"""Scores of one method on one run: APE, RPE, map precision/recall, from collected arrays.

The map is scored after the same SE(3) alignment that the method's trajectory got for its APE
(algorithms.md 5.2: never re-fit the alignment on the objects).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from onboard.config import EvalConfig
from onboard.harness.eval.collect import CorrectionStatus, LandmarkArrays, TruthArrays
from onboard.harness.eval.metrics import (
    Alignment,
    ApeResult,
    MapMatch,
    RpeResult,
    Trajectory,
    ape_translation,
    match_map,
    pr_curve,
    rpe_translation,
)


@dataclass
class MethodScore:
    """What one method reached on one run."""

    method: str
    label: str
    trajectory: Trajectory  # the scored estimate, in its own world
    ape: ApeResult | None
    rpe: RpeResult | None
    landmarks: LandmarkArrays  # the scored landmarks (confirmed only unless configured)
    match: MapMatch
    curve: list[dict]
    wall_s: float = 0.0  # processing wall time of this method's backend
    cpu_s: float = 0.0  # its process CPU time (all threads)
    component_s: dict[str, float] = field(default_factory=dict)
    failures: dict[str, int] = field(default_factory=dict)
    status: dict[str, str] = field(default_factory=dict)  # back-end components' final health text
    notes: list[str] = field(default_factory=list)
    streams: dict[str, dict] = field(default_factory=dict)  # odometry / map / sent: APE and RPE (trajectory_errors)
    correction: dict = field(default_factory=dict)  # declared resets and gate switches (correction_events)
    association: dict = field(default_factory=dict)  # association errors from truth labels (audit.py)
    causes: dict = field(default_factory=dict)  # why objects are missed and landmarks false (audit.map_causes)
    visual: dict = field(
        default_factory=dict
    )  # a visual-odometry baseline: tracked fraction, inliers (visual_baseline.py)

    @property
    def alignment(self) -> Alignment:
        return self.ape.alignment if self.ape is not None else Alignment.identity()

    def as_dict(self) -> dict[str, Any]:
        def num(x: float | None) -> float | None:
            return None if x is None or (isinstance(x, float) and math.isnan(x)) else float(x)

        return {
            "method": self.method,
            "label": self.label,
            "ape_rmse_m": num(self.ape.rmse) if self.ape else None,
            "ape": self.ape.stats.as_dict() if self.ape else None,
            "alignment": self.alignment.as_dict(),
            "rpe_per_m": num(self.rpe.per_metre) if self.rpe else None,
            "rpe": self.rpe.stats.as_dict() if self.rpe else None,
            "poses": len(self.trajectory),
            "map": self.match.as_dict(),
            "pr_curve": self.curve,
            "landmarks": {
                "ids": self.landmarks.ids.tolist(),
                "positions": self.landmarks.positions.tolist(),
                "semantic_groups": self.landmarks.semantic_groups.tolist(),
                "observation_counts": self.landmarks.observation_counts.tolist(),
                "labels": list(self.match.labels),
            },
            "wall_s": self.wall_s,
            "cpu_s": self.cpu_s,
            "component_s": self.component_s,
            "failures": self.failures,
            "status": self.status,
            "notes": self.notes,
            "streams": self.streams,
            "correction": self.correction,
            "association": self.association,
            "causes": self.causes,
            "visual": self.visual,
        }


def score_method(
    method: str,
    label: str,
    truth: Trajectory,
    estimate: Trajectory,
    landmarks: LandmarkArrays,
    objects: TruthArrays | None,
    settings: EvalConfig,
) -> MethodScore:
    notes: list[str] = []
    ape = rpe = None
    if len(estimate) >= 3 and len(truth) >= 2:
        try:
            ape = ape_translation(
                truth, estimate, align=settings.align, max_diff_s=settings.max_time_diff_s, sync=settings.sync
            )
        except ValueError as exc:
            notes.append(f"APE not computed: {exc}")
        try:
            rpe = rpe_translation(
                truth, estimate, delta_m=settings.rpe_delta_m, max_diff_s=settings.max_time_diff_s, sync=settings.sync
            )
        except ValueError as exc:
            notes.append(f"RPE not computed: {exc}")
    else:
        notes.append(f"APE not computed: {len(estimate)} estimated poses")
    lms = landmarks if settings.include_tentative else landmarks.confirmed()
    gt = objects.positions if objects is not None else np.zeros((0, 3))
    if objects is None:
        notes.append("no ground-truth objects (sim/truth_objects) in the recording")
    alignment = ape.alignment if ape is not None else Alignment.identity()
    scored = objects.scored_mask if objects is not None else None
    match = match_map(
        lms.positions,
        gt,
        radius_m=settings.match_radius_m,
        alignment=alignment,
        misplaced_radius_m=settings.misplaced_radius_m,
        planar=settings.planar,
        scored=scored,
    )
    curve = pr_curve(lms.positions, gt, settings.radii_m, alignment=alignment, planar=settings.planar, scored=scored)
    return MethodScore(method, label, estimate, ape, rpe, lms, match, curve, notes=notes)


def trajectory_errors(truth: Trajectory, estimate: Trajectory, settings: EvalConfig) -> dict[str, Any]:
    """APE (m, after the configured alignment) and RPE (m/m) of one estimated stream; None where not computable."""
    out: dict[str, Any] = {"poses": len(estimate), "ape_rmse_m": None, "rpe_per_m": None}
    if len(estimate) < 3 or len(truth) < 2:
        return out
    try:
        out["ape_rmse_m"] = float(
            ape_translation(
                truth, estimate, align=settings.align, max_diff_s=settings.max_time_diff_s, sync=settings.sync
            ).rmse
        )
        rpe = rpe_translation(
            truth, estimate, delta_m=settings.rpe_delta_m, max_diff_s=settings.max_time_diff_s, sync=settings.sync
        ).per_metre
        out["rpe_per_m"] = None if math.isnan(rpe) else float(rpe)
    except ValueError:
        pass
    return out


def correction_events(statuses: list[CorrectionStatus], duration_s: float, flip_flop_s: float) -> dict[str, Any]:
    """Declared resets (total and per 10 minutes of dive), gate enters and leaves, and flip-flops: a leave followed
    by an enter within ``flip_flop_s`` (``eval.gate_flip_flop_s``), from the nav/correction_status sequence."""
    if not statuses:
        return {
            "resets": 0,
            "resets_per_10min": 0.0,
            "gate_enters": 0,
            "gate_leaves": 0,
            "flip_flops": 0,
            "statuses": 0,
        }
    ordered = sorted(statuses, key=lambda s: s.stamp_ns)
    flips, last_leave_ns = 0, None
    prev = ordered[0]
    for s in ordered[1:]:
        if s.gate_leave_count > prev.gate_leave_count:
            last_leave_ns = s.stamp_ns
        if (
            s.gate_enter_count > prev.gate_enter_count
            and last_leave_ns is not None
            and (s.stamp_ns - last_leave_ns) * 1e-9 < flip_flop_s
        ):
            flips += 1
        prev = s
    last = ordered[-1]
    resets = last.reset_count  # counted from the correction's start, which is the dive's in an evaluation
    return {
        "resets": int(resets),
        "resets_per_10min": 600.0 * resets / duration_s if duration_s > 0 else None,
        "gate_enters": int(last.gate_enter_count),
        "gate_leaves": int(last.gate_leave_count),
        "flip_flops": int(flips),
        "statuses": len(ordered),
    }
