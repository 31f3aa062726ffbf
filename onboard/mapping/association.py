"""Data association of a frame's 3-D object measurements to landmarks (the paper's, made sound).

Frames: a measurement ``z`` is a point in the body FRD frame of the pose it is attached to; the
pose is ``world_T_body`` (R, t) with a gtsam-tangent covariance (rot, trans; body frame); landmark
positions are world NED. The predicted measurement is ``h(T, l) = R^T (l - t)``; with the gtsam
right perturbation its Jacobians are ``dh/dxi = [[h]x, -I]`` and ``dh/dl = R^T``.

Methods (``association.method``, the ablation switch used by the evaluation):

``odometry``
    No landmark ever corrects the trajectory (the mapper adds no landmark factors); the map is
    still built, from odometry, by Euclidean nearest neighbour within ``geometric_radius_m`` and
    information-weighted fusion of world points. This is the paper's "Odometry" row made
    meaningful: the same map metrics can be computed for it.
``geometric``
    Euclidean nearest neighbour in the world frame within ``geometric_radius_m``; no covariance,
    no appearance.
``uncertainty``
    Individual compatibility: ``d^2 = nu^T S^-1 nu < chi2(dof, confidence)`` with
    ``S = H Sigma H^T + R``, ``Sigma`` the iSAM2 *joint* marginal of (pose, landmark) (cross terms
    included), ``R`` the measurement covariance; the maximum-likelihood choice ``d^2 + ln|S|``
    among survivors.
``semantic``
    Cosine similarity of the embeddings ``>= cosine_min`` first, then the same gate and ML
    choice. A pair where either side has no embedding is not rejected by the cosine test
    (counted as ``no_embedding``).
``oracle``
    As ``semantic`` with the simulator's closed-set class id in place of the embedding (equal
    classes pass): the paper's YOLOv8 one-hot baseline. Measurements without a class are what a
    closed-set detector would not have reported; they are dropped (``no_class``).

Degrees of freedom of the gate: the innovation of a 3-D point measurement is 3-D, so the
chi-square has 3 dof (7.815 at 0.95); pose and landmark uncertainty enter through ``S``, not
the dof. The paper states 6 (12.59 at 0.95), which for a 3-D innovation is a looser gate
(alpha ~ 0.0056 at the 3-dof quantiles); ``chi2_dof = 6`` reproduces it.

Within a frame the assignment is one-to-one (Hungarian, ``scipy.optimize.linear_sum_assignment``
on the ML costs). A measurement that passed some gate but lost the assignment is *ambiguous*
and discarded rather than turned into a new landmark (it would be a duplicate). A gate at
confidence 0.95 rejects 5 % of true re-observations by construction; such a measurement, if
turned into a landmark, becomes a duplicate object once re-observed. So for the Mahalanobis
methods a measurement that passed no gate starts a new tentative landmark only when it is also
outside the looser ``new_landmark_confidence`` quantile of every compatible landmark;
in between it is *uncertain* and discarded. The Euclidean methods keep the plain rule (no gate
passed: new landmark), as the baselines they are.

To keep the exact joint marginal affordable, candidates are first screened with the
block-diagonal ``S`` (pose and landmark marginals without their cross term; a screen at
``prefilter_scale`` times the gate, as dropping the usually positive pose-landmark correlation
inflates ``S``) and at most ``max_candidates`` per measurement go into one
``jointMarginalCovariance`` call per frame (``joint_cov`` callback). Tentative landmarks are not
in the graph; their ``S`` uses their fused world covariance without cross terms.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from functools import lru_cache

import numpy as np
from scipy.optimize import linear_sum_assignment

from onboard.config import AssociationConfig
from onboard.frames import skew

METHODS = ("odometry", "geometric", "uncertainty", "semantic", "oracle")
INFEASIBLE = 1e9
PREFILTER_SCALE = 2.0


@lru_cache(maxsize=64)
def chi2_threshold(dof: int, confidence: float) -> float:
    """The chi-square quantile ``chi2.ppf(confidence, dof)`` (7.815 for 3 dof at 0.95, 12.592 for 6)."""
    from scipy.stats import chi2

    return float(chi2.ppf(confidence, dof))


def predict(R: np.ndarray, t: np.ndarray, landmarks_world: np.ndarray) -> np.ndarray:
    """Predicted body-frame points ``R^T (l - t)`` for (N, 3) world landmarks."""
    return (np.asarray(landmarks_world, dtype=float) - t) @ R


def pose_jacobian(q_body: np.ndarray) -> np.ndarray:
    """``dh/dxi`` (N, 3, 6) of ``h = T^-1 l`` at predicted body points q (gtsam right perturbation)."""
    q = np.atleast_2d(q_body)
    H = np.zeros((q.shape[0], 3, 6))
    H[:, :, :3] = skew(q)
    H[:, :, 3:] = -np.eye(3)
    return H


def world_point(
    R: np.ndarray, t: np.ndarray, p_body: np.ndarray, pose_cov: np.ndarray, cov_body: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """World point ``R p + t`` and its covariance from the pose (gtsam tangent) and point covariances."""
    H = np.zeros((3, 6))
    H[:, :3] = -R @ skew(p_body)
    H[:, 3:] = R
    cov = H @ pose_cov @ H.T + R @ cov_body @ R.T
    return R @ p_body + t, 0.5 * (cov + cov.T)


@dataclass(frozen=True)
class FramePose:
    """The pose a frame's measurements are attached to: world_T_body and its 6x6 gtsam-tangent covariance."""

    R: np.ndarray
    t: np.ndarray
    cov: np.ndarray


@dataclass(frozen=True)
class Measurement:
    """One object measurement: body-frame point (m) and 3x3 covariance (m^2), appearance, ids."""

    point: np.ndarray
    cov: np.ndarray
    embedding: np.ndarray | None = None
    embedding_kind: str = ""
    class_id: int = -1
    truth_id: int = -1


@dataclass(frozen=True)
class Candidate:
    """A landmark that may be associated: world position and covariance (marginal, possibly stale)."""

    id: int
    position: np.ndarray
    cov: np.ndarray
    embedding: np.ndarray | None = None
    class_id: int = -1
    in_graph: bool = True


@dataclass(frozen=True)
class Match:
    measurement: int
    landmark: int
    d2: float
    cost: float


@dataclass
class AssociationResult:
    matches: list[Match] = field(default_factory=list)
    new: list[int] = field(default_factory=list)  # measurement indices that start a landmark
    ambiguous: list[int] = field(default_factory=list)  # gated but lost the one-to-one assignment
    uncertain: list[int] = field(default_factory=list)  # no gate passed, but too near a landmark to be new
    dropped: list[int] = field(default_factory=list)  # not usable by this method (oracle, no class)
    stats: Counter = field(default_factory=Counter)
    joint_ids: list[int] = field(default_factory=list)  # landmarks whose joint marginal was requested

    def landmark_of(self, measurement: int) -> int | None:
        for m in self.matches:
            if m.measurement == measurement:
                return m.landmark
        return None


JointCov = Callable[[list[int]], np.ndarray]
"""``joint_cov(ids)`` -> (6 + 3n) square covariance of [pose, l_ids[0], ...] (gtsam tangent / world)."""


class Associator:
    """Associates the measurements of one frame to candidate landmarks by ``config.method``."""

    def __init__(self, config: AssociationConfig, *, max_candidates: int | None = None) -> None:
        if config.method not in METHODS:
            raise ValueError(f"unknown association method {config.method!r}")
        self.cfg = config
        self.method = config.method
        self.gate = chi2_threshold(int(config.chi2_dof), float(config.chi2_confidence))
        self.new_gate = max(self.gate, chi2_threshold(int(config.chi2_dof), float(config.new_landmark_confidence)))
        self.max_candidates = int(max_candidates if max_candidates is not None else config.max_candidates)

    @property
    def uses_marginals(self) -> bool:
        return self.method in ("uncertainty", "semantic", "oracle")

    def associate(
        self,
        meas: Sequence[Measurement],
        pose: FramePose,
        cands: Sequence[Candidate],
        joint_cov: JointCov | None = None,
    ) -> AssociationResult:
        res = AssociationResult()
        n_m, n_c = len(meas), len(cands)
        if n_m == 0:
            return res
        usable = np.ones(n_m, dtype=bool)
        if self.method == "oracle":
            for i, m in enumerate(meas):
                if m.class_id < 0:
                    usable[i] = False
                    res.dropped.append(i)
                    res.stats["no_class"] += 1
        if n_c == 0:
            res.new = [i for i in range(n_m) if usable[i]]
            return res
        if self.method in ("odometry", "geometric"):
            cost, feasible, d2 = self._euclidean(meas, pose, cands, res)
            near = feasible
        else:
            cost, feasible, d2, near = self._mahalanobis(meas, pose, cands, joint_cov, res)
        feasible &= usable[:, None]
        self._assign(cost, feasible, near, d2, usable, cands, res)
        return res

    # --- the two costs ---------------------------------------------------------------------

    def _euclidean(
        self, meas, pose: FramePose, cands, res: AssociationResult
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Costs = world distances (m); ``d2`` is the squared distance."""
        W = np.stack([pose.R @ m.point + pose.t for m in meas])
        L = np.stack([c.position for c in cands])
        d = np.linalg.norm(W[:, None, :] - L[None, :, :], axis=2)
        feasible = d < self.cfg.geometric_radius_m
        res.stats["gate_rejected"] += int((~feasible).sum())
        return d, feasible, d * d

    def _semantic_mask(self, meas, cands, res: AssociationResult) -> tuple[np.ndarray, np.ndarray]:
        """(pairs passing the appearance test, pairs alike enough that a geometrically near measurement is not a
        new object): cosine >= ``cosine_min`` and >= ``uncertain_cosine_min`` (semantic), equal classes (oracle)."""
        mask = np.ones((len(meas), len(cands)), dtype=bool)
        alike = np.ones((len(meas), len(cands)), dtype=bool)
        if self.method == "semantic":
            by_shape: dict[tuple, tuple[list[int], list[np.ndarray]]] = {}
            for j, c in enumerate(cands):
                if c.embedding is not None:
                    by_shape.setdefault(c.embedding.shape, ([], []))
                    by_shape[c.embedding.shape][0].append(j)
                    by_shape[c.embedding.shape][1].append(c.embedding.reshape(-1))
            groups = {k: (np.array(v[0]), np.stack(v[1])) for k, v in by_shape.items()}
            for i, m in enumerate(meas):
                g = groups.get(m.embedding.shape) if m.embedding is not None else None
                if g is None:
                    res.stats["no_embedding"] += len(cands)
                    continue
                idx, E = g
                sim = E @ m.embedding.reshape(-1) / m.embedding.shape[0]  # mean row-wise cosine
                res.stats["no_embedding"] += len(cands) - idx.size
                mask[i, idx[sim < self.cfg.cosine_min]] = False
                alike[i, idx[sim < min(self.cfg.uncertain_cosine_min, self.cfg.cosine_min)]] = False
        elif self.method == "oracle":
            mc = np.array([m.class_id for m in meas])
            cc = np.array([c.class_id for c in cands])
            mask = (mc[:, None] == cc[None, :]) & (mc[:, None] >= 0)
            alike = mask
        res.stats["semantic_rejected"] += int((~mask).sum())
        return mask, alike

    def _mahalanobis(
        self, meas, pose: FramePose, cands, joint_cov: JointCov | None, res: AssociationResult
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Costs = ``d^2 + ln|S|`` (ML) where the gate passes; ``d2`` the Mahalanobis distances; ``near``: the
        measurement lies within the new-landmark gate of a landmark it may be (see :meth:`_semantic_mask`)."""
        n_m, n_c = len(meas), len(cands)
        mask, alike = self._semantic_mask(meas, cands, res)
        L = np.stack([c.position for c in cands])
        Lcov = np.stack([c.cov for c in cands])
        q = predict(pose.R, pose.t, L)  # (N, 3)
        HT = pose_jacobian(q)  # (N, 3, 6)
        S_pose = np.einsum("nij,jk,nlk->nil", HT, pose.cov, HT)  # H_T Sigma_T H_T^T
        S_lm = np.einsum("ji,njk,kl->nil", pose.R, Lcov, pose.R)  # R^T Sigma_l R
        S_bd = S_pose + S_lm
        Z = np.stack([m.point for m in meas])
        Rm = np.stack([m.cov for m in meas])
        nu = Z[:, None, :] - q[None, :, :]  # (M, N, 3)
        S_all = S_bd[None] + Rm[:, None]  # (M, N, 3, 3)
        d2_bd = np.einsum("mni,mni->mn", nu, np.linalg.solve(S_all, nu[..., None])[..., 0])
        screen = mask & (d2_bd < max(PREFILTER_SCALE * self.gate, self.new_gate))
        # at most max_candidates in-graph landmarks per measurement into the exact joint marginal
        in_graph = np.array([c.in_graph for c in cands])
        chosen: set[int] = set()
        for i in range(n_m):
            idx = np.flatnonzero(screen[i] & in_graph)
            if idx.size > self.max_candidates:
                keep = idx[np.argsort(d2_bd[i, idx])[: self.max_candidates]]
                drop = np.setdiff1d(idx, keep)
                screen[i, drop] = False
                res.stats["candidates_capped"] += int(drop.size)
                idx = keep
            chosen.update(int(j) for j in idx)
        res.stats["prefilter_rejected"] += int((mask & ~screen).sum())
        d2 = np.full((n_m, n_c), np.inf)
        logdet = np.zeros((n_m, n_c))
        cols = sorted(chosen)
        exact = np.zeros((n_m, n_c), dtype=bool)
        if cols and joint_cov is not None:
            ids = [cands[j].id for j in cols]
            res.joint_ids = ids
            J = np.asarray(joint_cov(ids))
            k = len(cols)
            blocks = np.arange(k)
            Sig = np.zeros((k, 9, 9))  # [pose, landmark] joint per candidate
            Sig[:, :6, :6] = J[:6, :6]
            for b_ in blocks:
                o = 6 + 3 * b_
                Sig[b_, :6, 6:] = J[:6, o : o + 3]
                Sig[b_, 6:, :6] = J[o : o + 3, :6]
                Sig[b_, 6:, 6:] = J[o : o + 3, o : o + 3]
            H = np.concatenate([HT[cols], np.broadcast_to(pose.R.T, (k, 3, 3))], axis=2)  # (k, 3, 9)
            S_state = np.einsum("kij,kjl,kml->kim", H, Sig, H)
            col_of = {j: b_ for b_, j in enumerate(cols)}
            pairs = [(i, j) for j in cols for i in np.flatnonzero(screen[:, j])]
            if pairs:
                I = np.array([p[0] for p in pairs])
                Jc = np.array([p[1] for p in pairs])
                S = S_state[[col_of[j] for j in Jc]] + Rm[I]
                v = nu[I, Jc]
                d2[I, Jc] = np.einsum("pi,pi->p", v, np.linalg.solve(S, v[..., None])[..., 0])
                logdet[I, Jc] = np.linalg.slogdet(S)[1]
                exact[I, Jc] = True
        approx = screen & ~exact  # tentative landmarks, or no joint marginal: block-diagonal S
        if approx.any():
            I, Jc = np.nonzero(approx)
            d2[I, Jc] = d2_bd[I, Jc]
            logdet[I, Jc] = np.linalg.slogdet(S_all[I, Jc])[1]
        feasible = screen & (d2 < self.gate)
        res.stats["gate_rejected"] += int((screen & ~feasible).sum())
        cost = np.where(feasible, d2 + logdet, INFEASIBLE)
        # near: within the looser new-landmark gate of a landmark that passed the appearance test, or within the
        # association gate itself of one the measurement still resembles (exact d2 where computed, else block-diagonal):
        # a failed cosine test alone must not start a duplicate of the object in view
        d2_any = np.where(np.isfinite(d2), d2, d2_bd)
        near = np.where(mask, d2_any < self.new_gate, alike & (d2_any < self.gate))
        res.stats["near_rejected_by_appearance"] += int((near & ~mask).any(axis=1).sum())
        return cost, feasible, d2, near

    # --- one-to-one ------------------------------------------------------------------------

    @staticmethod
    def _assign(
        cost: np.ndarray,
        feasible: np.ndarray,
        near: np.ndarray,
        d2: np.ndarray,
        usable: np.ndarray,
        cands,
        res: AssociationResult,
    ) -> None:
        cost = np.where(feasible, cost, INFEASIBLE)
        rows, cols = linear_sum_assignment(cost)
        assigned = set()
        for i, j in zip(rows, cols):
            if feasible[i, j]:
                res.matches.append(Match(int(i), int(cands[j].id), float(d2[i, j]), float(cost[i, j])))
                assigned.add(int(i))
        for i in range(cost.shape[0]):
            if i in assigned or not usable[i]:
                continue
            if feasible[i].any():
                res.ambiguous.append(i)
            elif near[i].any():
                res.uncertain.append(i)
            else:
                res.new.append(i)
        res.stats["matched"] += len(res.matches)
        res.stats["new"] += len(res.new)
        res.stats["ambiguous"] += len(res.ambiguous)
        res.stats["uncertain"] += len(res.uncertain)
