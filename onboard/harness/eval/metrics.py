"""Trajectory and map metrics: APE, RPE per metre, map precision/recall (algorithms.md section 5).

All positions are in a world frame (local NED, metres). The estimate and the ground truth may
live in different world frames (the estimator's origin and heading are its own); the SE(3)
alignment found on the trajectories (Umeyama without scale: DVL odometry is metric) maps the
estimate's world into the ground truth's world, and the same alignment is applied to the
estimated landmarks before they are matched: objects are never used to fit it.

Written from the published definitions (Umeyama 1991; Sturm et al. 2012 for APE/RPE), not from
evo's code (GPLv3); ``tests/onboard/harness/eval`` cross-checks the numbers against evo.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import linear_sum_assignment

from onboard import frames
from onboard.frames import quats_from_rot, rot_from_quats

# --- trajectories ---------------------------------------------------------------------------


@dataclass(frozen=True)
class Trajectory:
    """Timed poses of the body in a world frame.

    stamps_ns: (N,) int64, strictly increasing run-clock nanoseconds.
    positions: (N, 3) metres, world frame.
    quats_wxyz: (N, 4) unit quaternions world_R_body (w, x, y, z), or None when unknown.
    """

    stamps_ns: np.ndarray
    positions: np.ndarray
    quats_wxyz: np.ndarray | None = None

    def __post_init__(self) -> None:
        stamps = np.asarray(self.stamps_ns, dtype=np.int64).reshape(-1)
        pos = np.asarray(self.positions, dtype=float).reshape(-1, 3)
        if stamps.size != pos.shape[0]:
            raise ValueError(f"{stamps.size} stamps for {pos.shape[0]} positions")
        q = None
        if self.quats_wxyz is not None:
            q = np.asarray(self.quats_wxyz, dtype=float).reshape(-1, 4)
            if q.shape[0] != stamps.size:
                raise ValueError(f"{stamps.size} stamps for {q.shape[0]} orientations")
            q = q / np.linalg.norm(q, axis=1, keepdims=True)
        object.__setattr__(self, "stamps_ns", stamps)
        object.__setattr__(self, "positions", pos)
        object.__setattr__(self, "quats_wxyz", q)

    def __len__(self) -> int:
        return int(self.stamps_ns.size)

    @property
    def times_s(self) -> np.ndarray:
        return self.stamps_ns.astype(np.float64) * 1e-9

    def subset(self, index: np.ndarray | Sequence[int]) -> Trajectory:
        idx = np.asarray(index, dtype=np.int64)
        return Trajectory(
            self.stamps_ns[idx], self.positions[idx], None if self.quats_wxyz is None else self.quats_wxyz[idx]
        )

    def between(self, start_ns: int | None = None, end_ns: int | None = None) -> Trajectory:
        keep = np.ones(len(self), dtype=bool)
        if start_ns is not None:
            keep &= self.stamps_ns >= start_ns
        if end_ns is not None:
            keep &= self.stamps_ns <= end_ns
        return self.subset(np.flatnonzero(keep))

    def path_length_m(self) -> float:
        if len(self) < 2:
            return 0.0
        return float(np.linalg.norm(np.diff(self.positions, axis=0), axis=1).sum())

    def rotations(self) -> np.ndarray:
        """(N, 3, 3) world_R_body; identity when orientations are unknown."""
        if self.quats_wxyz is None:
            return np.repeat(np.eye(3)[None], len(self), axis=0)
        return rot_from_quats(self.quats_wxyz)

    def transformed(self, R: np.ndarray, t: np.ndarray) -> Trajectory:
        """The trajectory expressed in another world frame: p' = R p + t, R' = R world_R_body."""
        pos = self.positions @ np.asarray(R).T + np.asarray(t)
        q = None
        if self.quats_wxyz is not None:
            q = quats_from_rot(np.einsum("ij,njk->nik", R, self.rotations()))
        return Trajectory(self.stamps_ns, pos, q)

    @staticmethod
    def sorted_unique(stamps_ns: Sequence[int], positions: Sequence, quats_wxyz: Sequence | None = None) -> Trajectory:
        """Build from possibly unsorted samples; a repeated stamp keeps its last sample."""
        stamps = np.asarray(stamps_ns, dtype=np.int64).reshape(-1)
        pos = np.asarray(positions, dtype=float).reshape(-1, 3)
        q = None if quats_wxyz is None else np.asarray(quats_wxyz, dtype=float).reshape(-1, 4)
        if stamps.size == 0:
            return Trajectory(stamps, pos, q)
        order = np.argsort(stamps, kind="stable")
        stamps, pos = stamps[order], pos[order]
        q = None if q is None else q[order]
        last = np.append(stamps[1:] != stamps[:-1], True)
        return Trajectory(stamps[last], pos[last], None if q is None else q[last])


def _slerp(q0: np.ndarray, q1: np.ndarray, a: np.ndarray) -> np.ndarray:
    dot = np.sum(q0 * q1, axis=1)
    q1 = np.where(dot[:, None] < 0, -q1, q1)
    dot = np.abs(dot).clip(-1.0, 1.0)
    theta = np.arccos(dot)
    small = theta < 1e-6
    s = np.sin(theta)
    s = np.where(small, 1.0, s)
    w0 = np.where(small, 1 - a, np.sin((1 - a) * theta) / s)
    w1 = np.where(small, a, np.sin(a * theta) / s)
    out = w0[:, None] * q0 + w1[:, None] * q1
    return out / np.linalg.norm(out, axis=1, keepdims=True)


@dataclass(frozen=True)
class Association:
    """Time-associated pairs: ``ref`` and ``est`` have equal length, pose i of one matches pose i of the other."""

    ref: Trajectory
    est: Trajectory
    max_diff_s: float
    method: str


def associate(ref: Trajectory, est: Trajectory, *, max_diff_s: float = 0.01, method: str = "nearest") -> Association:
    """Associate two trajectories by timestamp.

    ``nearest``: each pose of the sparser trajectory is paired with the nearest-in-time pose of
    the denser one when the stamps differ by at most ``max_diff_s`` (the semantics of evo's
    ``associate_trajectories``). ``interpolate``: the reference is interpolated (linear position,
    slerp orientation) at each estimate stamp lying between two reference poses at most
    ``max_diff_s`` from it; estimate poses outside the reference's time span are dropped.
    """
    if len(ref) == 0 or len(est) == 0:
        raise ValueError("cannot associate an empty trajectory")
    if method == "interpolate":
        return _associate_interpolate(ref, est, max_diff_s)
    if method != "nearest":
        raise ValueError(f"unknown association method {method!r} (nearest, interpolate)")
    ref_denser = len(ref) >= len(est)
    short, long_ = (est, ref) if ref_denser else (ref, est)
    tol = int(round(max_diff_s * 1e9))
    ls = long_.stamps_ns
    idx = np.searchsorted(ls, short.stamps_ns, side="right")
    hi = np.clip(idx, 0, len(ls) - 1)
    lo = np.clip(idx - 1, 0, len(ls) - 1)
    d_hi = np.abs(ls[hi] - short.stamps_ns)
    d_lo = np.abs(short.stamps_ns - ls[lo])
    d_lo = np.where(idx > 0, d_lo, np.iinfo(np.int64).max)
    # ties go to the earlier pose (evo: upper bound wins only when strictly nearer)
    best = np.where(d_hi < d_lo, hi, lo)
    d = np.minimum(d_hi, d_lo)
    keep = d <= tol
    short_idx = np.flatnonzero(keep)
    long_idx = best[keep]
    if short_idx.size == 0:
        raise ValueError(f"no poses within {max_diff_s} s of each other")
    s, l_ = short.subset(short_idx), long_.subset(long_idx)
    return Association(l_, s, max_diff_s, method) if ref_denser else Association(s, l_, max_diff_s, method)


def _associate_interpolate(ref: Trajectory, est: Trajectory, max_gap_s: float) -> Association:
    rs = ref.stamps_ns
    t = est.stamps_ns
    idx = np.searchsorted(rs, t, side="left")
    exact = (idx < len(rs)) & (rs[np.clip(idx, 0, len(rs) - 1)] == t)
    inside = (idx > 0) & (idx < len(rs))
    i1 = np.clip(idx, 1, len(rs) - 1)
    i0 = i1 - 1
    gap_ok = np.maximum(t - rs[i0], rs[i1] - t) <= int(round(max_gap_s * 1e9))
    keep = exact | (inside & gap_ok)
    if not keep.any():
        raise ValueError(f"no estimate pose lies within {max_gap_s} s of reference poses")
    t, i0, i1, exact_k = t[keep], i0[keep], i1[keep], exact[keep]
    span = (rs[i1] - rs[i0]).astype(np.float64)
    a = np.where(span > 0, (t - rs[i0]) / np.where(span > 0, span, 1.0), 0.0)
    exact_idx = np.clip(np.searchsorted(rs, t), 0, len(rs) - 1)
    pos = ref.positions[i0] + a[:, None] * (ref.positions[i1] - ref.positions[i0])
    pos = np.where(exact_k[:, None], ref.positions[exact_idx], pos)
    q = None
    if ref.quats_wxyz is not None:
        q = _slerp(ref.quats_wxyz[i0], ref.quats_wxyz[i1], a)
        q = np.where(exact_k[:, None], ref.quats_wxyz[exact_idx], q)
    return Association(Trajectory(t, pos, q), est.subset(np.flatnonzero(keep)), max_gap_s, "interpolate")


# --- alignment ------------------------------------------------------------------------------


@dataclass(frozen=True)
class Alignment:
    """``ref_T_est``: maps estimate-world points into the reference world, p_ref = R p_est + t."""

    R: np.ndarray
    t: np.ndarray
    kind: str = "se3"

    @staticmethod
    def identity() -> Alignment:
        return Alignment(np.eye(3), np.zeros(3), "none")

    def apply(self, points: np.ndarray) -> np.ndarray:
        p = np.asarray(points, dtype=float)
        return p @ self.R.T + self.t

    @property
    def yaw_rad(self) -> float:
        return math.atan2(float(self.R[1, 0]), float(self.R[0, 0]))

    def as_dict(self) -> dict:
        return {"kind": self.kind, "R": self.R.tolist(), "t": self.t.tolist(), "yaw_deg": math.degrees(self.yaw_rad)}


def umeyama_se3(src: np.ndarray, dst: np.ndarray) -> Alignment:
    """Least-squares rigid motion (no scale) with dst_i ~= R src_i + t (Umeyama 1991, c = 1).

    src, dst: (N, 3) corresponding points; :func:`onboard.frames.umeyama_se3` (raises ValueError on fewer than
    3 points or points on one line).
    """
    R, t = frames.umeyama_se3(src, dst)
    return Alignment(R, t, "se3")


def align_origin(ref: Trajectory, est: Trajectory) -> Alignment:
    """The rigid motion that makes the first estimate pose coincide with the first reference pose."""
    R = ref.rotations()[0] @ est.rotations()[0].T
    t = ref.positions[0] - R @ est.positions[0]
    return Alignment(R, t, "origin")


# --- APE / RPE ------------------------------------------------------------------------------


@dataclass(frozen=True)
class ErrorStats:
    rmse: float
    mean: float
    median: float
    std: float
    min: float
    max: float
    n: int

    @staticmethod
    def of(errors: np.ndarray) -> ErrorStats:
        e = np.asarray(errors, dtype=float).reshape(-1)
        if e.size == 0:
            nan = float("nan")
            return ErrorStats(nan, nan, nan, nan, nan, nan, 0)
        return ErrorStats(
            float(np.sqrt(np.mean(e * e))),
            float(e.mean()),
            float(np.median(e)),
            float(e.std()),
            float(e.min()),
            float(e.max()),
            int(e.size),
        )

    def as_dict(self) -> dict:
        return dict(self.__dict__)


@dataclass(frozen=True)
class ApeResult:
    """Absolute trajectory error, translation part, metres, after ``alignment``."""

    stats: ErrorStats
    errors: np.ndarray  # (N,) metres, per associated pose
    alignment: Alignment
    association: Association
    aligned_est: Trajectory  # the estimate in the reference world

    @property
    def rmse(self) -> float:
        return self.stats.rmse


def ape_translation(
    ref: Trajectory, est: Trajectory, *, align: str = "se3", max_diff_s: float = 0.01, sync: str = "nearest"
) -> ApeResult:
    """APE translation RMSE (m) = sqrt(mean ||R p_est,i + t - p_ref,i||^2) over time-associated poses.

    align: ``se3`` (Umeyama, no scale), ``origin`` (first poses coincide) or ``none``.
    """
    assoc = associate(ref, est, max_diff_s=max_diff_s, method=sync)
    if align == "se3":
        al = umeyama_se3(assoc.est.positions, assoc.ref.positions)
    elif align == "origin":
        al = align_origin(assoc.ref, assoc.est)
    elif align == "none":
        al = Alignment.identity()
    else:
        raise ValueError(f"unknown alignment {align!r} (se3, origin, none)")
    aligned = assoc.est.transformed(al.R, al.t)
    err = np.linalg.norm(aligned.positions - assoc.ref.positions, axis=1)
    return ApeResult(ErrorStats.of(err), err, al, assoc, aligned)


def _se3(R: np.ndarray, t: np.ndarray) -> np.ndarray:
    T = np.repeat(np.eye(4)[None], R.shape[0], axis=0)
    T[:, :3, :3] = R
    T[:, :3, 3] = t
    return T


def _inv(T: np.ndarray) -> np.ndarray:
    R = np.transpose(T[..., :3, :3], (0, 2, 1))
    t = -np.einsum("nij,nj->ni", R, T[..., :3, 3])
    return _se3(R, t)


def path_pairs(positions: np.ndarray, delta_m: float) -> list[tuple[int, int]]:
    """Consecutive index pairs (i, j) such that the path length from i to j first reaches ``delta_m``."""
    ids = [0]
    acc = 0.0
    steps = np.linalg.norm(np.diff(positions, axis=0), axis=1)
    for k, step in enumerate(steps, start=1):
        acc += float(step)
        if acc >= delta_m:
            ids.append(k)
            acc = 0.0
    return list(zip(ids[:-1], ids[1:]))


@dataclass(frozen=True)
class RpeResult:
    """Relative pose error, translation part, over segments of ``delta_m`` travelled (reference path)."""

    stats: ErrorStats  # metres of error per segment (segments are >= delta_m long)
    delta_m: float
    pairs: list[tuple[int, int]] = field(repr=False)
    segment_lengths_m: np.ndarray = field(repr=False, default_factory=lambda: np.zeros(0))
    errors: np.ndarray = field(repr=False, default_factory=lambda: np.zeros(0))

    @property
    def per_metre(self) -> float:
        """RMSE of the error per metre travelled over the segments (m/m): each segment's error is
        divided by its own reference path length, so overshooting delta_m does not inflate it."""
        if self.errors.size == 0:
            return float("nan")
        ratio = self.errors / self.segment_lengths_m
        return float(np.sqrt(np.mean(ratio * ratio)))


def rpe_translation(
    ref: Trajectory, est: Trajectory, *, delta_m: float = 1.0, max_diff_s: float = 0.01, sync: str = "nearest"
) -> RpeResult:
    """RPE translation part: for consecutive pairs (i, j) spaced ``delta_m`` along the reference path,
    E = (Q_i^-1 Q_j)^-1 (P_i^-1 P_j) and the error is ||trans(E)||. Needs orientations on both.

    No alignment is needed (relative motions are frame-independent).
    """
    if ref.quats_wxyz is None or est.quats_wxyz is None:
        raise ValueError("RPE needs orientations on both trajectories")
    assoc = associate(ref, est, max_diff_s=max_diff_s, method=sync)
    Q = _se3(assoc.ref.rotations(), assoc.ref.positions)
    P = _se3(assoc.est.rotations(), assoc.est.positions)
    pairs = path_pairs(assoc.ref.positions, delta_m)
    if not pairs:
        return RpeResult(ErrorStats.of(np.array([])), delta_m, [])
    i = np.array([p[0] for p in pairs])
    j = np.array([p[1] for p in pairs])
    Qrel = _inv(Q[i]) @ Q[j]
    Prel = _inv(P[i]) @ P[j]
    E = _inv(Qrel) @ Prel
    err = np.linalg.norm(E[:, :3, 3], axis=1)
    steps = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(assoc.ref.positions, axis=0), axis=1))])
    lengths = steps[j] - steps[i]
    return RpeResult(ErrorStats.of(err), delta_m, pairs, lengths, err)


# --- map precision / recall -----------------------------------------------------------------

CORRECT, DUPLICATE, MISPLACED, FALSE_POSITIVE = "correct", "duplicate", "misplaced", "false_positive"
EXCLUDED = "excluded"  # on a distractor the score ignores (an algae marking): neither right nor wrong


@dataclass(frozen=True)
class MapMatch:
    """One-to-one matching of estimated landmarks to ground-truth objects within ``radius_m``.

    pairs: (estimated index, truth index) matched pairs.
    labels: per estimated landmark, one of correct (matched), duplicate (unmatched, within the
      radius of an object matched to another landmark), misplaced (unmatched, an object lies within
      ``misplaced_radius_m`` but farther than the radius), false_positive (nothing near), excluded
      (its nearest object within the radius is a distractor the score ignores: not counted at all).
    nearest: per estimated landmark, index of the nearest truth object (-1 when there is none).
    n_estimated and n_truth leave out the excluded landmarks and the unscored objects.
    """

    radius_m: float
    n_estimated: int
    n_truth: int
    pairs: list[tuple[int, int]]
    distances: np.ndarray  # (len(pairs),) metres
    labels: list[str]
    nearest: np.ndarray
    nearest_distance: np.ndarray
    aligned_estimated: np.ndarray  # (M, 3) estimated landmarks in the truth world

    @property
    def tp(self) -> int:
        return len(self.pairs)

    @property
    def precision(self) -> float:
        """TP / estimated; 0 for an empty map (an empty map is not a precise one)."""
        return self.tp / self.n_estimated if self.n_estimated else 0.0

    @property
    def recall(self) -> float:
        return self.tp / self.n_truth if self.n_truth else 0.0

    @property
    def f1(self) -> float:
        p, r = self.precision, self.recall
        return 2 * p * r / (p + r) if p + r > 0 else 0.0

    @property
    def duplicates(self) -> int:
        return self.labels.count(DUPLICATE)

    @property
    def misplaced(self) -> int:
        return self.labels.count(MISPLACED)

    @property
    def excluded(self) -> int:
        """Landmarks on unscored distractor objects (left out of precision)."""
        return self.labels.count(EXCLUDED)

    @property
    def false_positives(self) -> int:
        """Unmatched estimated landmarks of any kind (duplicates and misplaced included)."""
        return self.n_estimated - self.tp

    @property
    def rmse_m(self) -> float:
        return float(np.sqrt(np.mean(self.distances**2))) if self.distances.size else float("nan")

    def as_dict(self) -> dict:
        return {
            "radius_m": self.radius_m,
            "estimated": self.n_estimated,
            "truth": self.n_truth,
            "tp": self.tp,
            "precision": self.precision,
            "recall": self.recall,
            "f1": self.f1,
            "duplicates": self.duplicates,
            "misplaced": self.misplaced,
            "false_positives": self.false_positives,
            "excluded": self.excluded,
            "rmse_m": None if math.isnan(self.rmse_m) else self.rmse_m,
            "pairs": [list(p) for p in self.pairs],
        }


def match_map(
    estimated: np.ndarray,
    truth: np.ndarray,
    *,
    radius_m: float = 1.0,
    alignment: Alignment | None = None,
    misplaced_radius_m: float = 3.0,
    planar: bool = False,
    scored: np.ndarray | None = None,
) -> MapMatch:
    """Hungarian one-to-one matching of estimated landmarks to ground-truth objects within a radius.

    estimated: (M, 3) landmark positions in the estimator's world frame; ``alignment`` (the
      trajectory's ref_T_est) maps them into the truth world first.
    truth: (K, 3) object positions in the truth world.
    The assignment maximises the number of pairs closer than ``radius_m`` and, among those, minimises
    the summed distance, so the matched count never decreases as the radius grows.
    planar: distances in the horizontal plane (x, y) only.
    scored: (K,) bool, False for distractor objects the score ignores (the paper's Run 5 algae): they
      take part in the matching, and a landmark matched to one, or an unmatched one whose nearest
      object within the radius is one, is labelled excluded and counted neither as estimated nor as
      false; unscored objects do not count towards the recall. None = every object scored.
    """
    est = np.asarray(estimated, dtype=float).reshape(-1, 3)
    gt = np.asarray(truth, dtype=float).reshape(-1, 3)
    if alignment is not None:
        est = alignment.apply(est)
    M, K = est.shape[0], gt.shape[0]
    keep = np.ones(K, dtype=bool) if scored is None else np.asarray(scored, dtype=bool).reshape(-1)
    if keep.size != K:
        raise ValueError(f"scored has {keep.size} flags for {K} objects")
    if M == 0 or K == 0:
        labels = [FALSE_POSITIVE] * M
        return MapMatch(radius_m, M, int(keep.sum()), [], np.zeros(0), labels, np.full(M, -1), np.full(M, np.inf), est)
    a, b = (est[:, :2], gt[:, :2]) if planar else (est, gt)
    D = np.linalg.norm(a[:, None, :] - b[None, :, :], axis=2)
    feasible = D <= radius_m
    # Cost of an infeasible pair exceeds any sum of feasible costs: max-cardinality first, then min distance.
    big = radius_m * min(M, K) + 1.0
    C = np.where(feasible, D, big)
    rows, cols = linear_sum_assignment(C)
    pairs = [(int(r), int(c)) for r, c in zip(rows, cols) if feasible[r, c]]
    pairs.sort()
    on_excluded = {r for r, c in pairs if not keep[c]}
    pairs = [(r, c) for r, c in pairs if keep[c]]
    matched_est = {r for r, _ in pairs}
    matched_gt = {c for _, c in pairs}
    nearest = np.argmin(D, axis=1)
    nd = D[np.arange(M), nearest]
    labels = []
    for i in range(M):
        if i in matched_est:
            labels.append(CORRECT)
        elif i in on_excluded or (nd[i] <= radius_m and not keep[nearest[i]]):
            labels.append(EXCLUDED)
        elif nd[i] <= radius_m and nearest[i] in matched_gt:
            labels.append(DUPLICATE)
        elif nd[i] <= misplaced_radius_m:
            labels.append(MISPLACED)
        else:
            labels.append(FALSE_POSITIVE)
    dist = np.array([D[r, c] for r, c in pairs], dtype=float)
    return MapMatch(radius_m, M - labels.count(EXCLUDED), int(keep.sum()), pairs, dist, labels, nearest, nd, est)


def pr_curve(
    estimated: np.ndarray,
    truth: np.ndarray,
    radii_m: Sequence[float],
    *,
    alignment: Alignment | None = None,
    planar: bool = False,
    scored: np.ndarray | None = None,
) -> list[dict]:
    """Precision, recall and F1 at each radius (ascending), as plain dicts."""
    out = []
    for r in sorted(float(x) for x in radii_m):
        m = match_map(estimated, truth, radius_m=r, alignment=alignment, planar=planar, scored=scored)
        out.append({"radius_m": r, "precision": m.precision, "recall": m.recall, "f1": m.f1, "tp": m.tp})
    return out


def lap_boundaries(
    truth: Trajectory, *, start_radius_m: float = 1.5, leave_radius_m: float = 4.0
) -> list[tuple[int, int]]:
    """Laps of a dive as (start index, end index) pairs on the ground truth.

    A lap ends when the vehicle, having gone farther than ``leave_radius_m`` from the lap's start
    point, comes back within ``start_radius_m`` of it (horizontal distance), at the closest approach;
    the next lap starts there. A trailing partial lap is kept when the vehicle left its start. Used for the lap start/end markers of the plots when the
    scenario does not state its laps.
    """
    n = len(truth)
    if n == 0:
        return []
    xy = truth.positions[:, :2]
    laps: list[tuple[int, int]] = []
    start = 0
    left = False
    i = 1
    while i < n:
        d = float(np.linalg.norm(xy[i] - xy[start]))
        if not left and d > leave_radius_m:
            left = True
        elif left and d < start_radius_m:
            while i + 1 < n and np.linalg.norm(xy[i + 1] - xy[start]) <= d:
                i += 1
                d = float(np.linalg.norm(xy[i] - xy[start]))
            laps.append((start, i))
            start, left = i, False
        i += 1
    if start < n - 1 and (left or not laps):
        laps.append((start, n - 1))
    return laps
