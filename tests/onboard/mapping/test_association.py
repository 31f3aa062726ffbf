"""Data association: chi-square gates, Jacobians, and every method on landmark sets with known truth."""

from __future__ import annotations

import dataclasses

import gtsam
import numpy as np
import pytest

from onboard.config import AssociationConfig
from onboard.mapping.association import (
    Associator,
    Candidate,
    FramePose,
    Measurement,
    chi2_threshold,
    pose_jacobian,
    predict,
    world_point,
)


def test_chi2_thresholds_3_and_6_dof():
    assert chi2_threshold(3, 0.95) == pytest.approx(7.815, abs=1e-3)
    assert chi2_threshold(6, 0.95) == pytest.approx(12.592, abs=1e-3)
    assert chi2_threshold(3, 0.99) == pytest.approx(11.345, abs=1e-3)


def test_jacobians_match_gtsam_transform_to():
    T = gtsam.Pose3(gtsam.Rot3.Ypr(0.4, -0.1, 0.2), np.array([1.0, 2.0, 3.0]))
    lw = np.array([5.0, -1.0, 4.0])
    Hp = np.zeros((3, 6), order="F")
    Hl = np.zeros((3, 3), order="F")
    q_gtsam = T.transformTo(lw, Hp, Hl)
    R, t = T.rotation().matrix(), np.asarray(T.translation())
    q = predict(R, t, lw[None])[0]
    assert np.allclose(q, q_gtsam)
    assert np.allclose(pose_jacobian(q)[0], Hp, atol=1e-12)
    assert np.allclose(R.T, Hl, atol=1e-12)


def test_world_point_covariance_is_first_order_exact():
    rng = np.random.default_rng(0)
    R = gtsam.Rot3.Ypr(0.3, 0.05, -0.02).matrix()
    t = np.array([1.0, 2.0, 3.0])
    p = np.array([4.0, 1.0, 0.5])
    Pc = np.diag([1e-4, 1e-4, 4e-4, 1e-2, 1e-2, 4e-3])
    Rc = np.diag([1e-2, 2e-2, 1e-2])
    T = gtsam.Pose3(gtsam.Rot3(R), t)
    pts = [
        T.compose(gtsam.Pose3.Expmap(rng.multivariate_normal(np.zeros(6), Pc))).transformFrom(
            p + rng.multivariate_normal(np.zeros(3), Rc)
        )
        for _ in range(5000)
    ]
    mean, cov = world_point(R, t, p, Pc, Rc)
    assert np.allclose(np.mean(pts, axis=0), mean, atol=0.01)
    assert np.allclose(np.cov(np.array(pts).T), cov, atol=0.1 * np.abs(cov).max())


def _cfg(method: str, **kw) -> AssociationConfig:
    return dataclasses.replace(AssociationConfig(), method=method, **kw)


def _unit(v):
    return v / np.linalg.norm(v)


def _frame(d2: float, dof: int) -> tuple[list[Measurement], FramePose, list[Candidate]]:
    """One measurement at Mahalanobis distance^2 = d2 from one landmark (identity pose, exact covariances)."""
    pose = FramePose(np.eye(3), np.zeros(3), np.eye(6) * 1e-12)
    R = np.eye(3) * 0.01
    nu = np.array([1.0, 0.0, 0.0]) * np.sqrt(d2 * 0.01)
    lm = np.array([5.0, 0.0, 0.0])
    return [Measurement(lm + nu, R)], pose, [Candidate(0, lm, np.zeros((3, 3)))]


def test_dof_switch_changes_the_gate():
    meas, pose, cands = _frame(10.0, 3)  # between 7.815 and 12.592
    joint = lambda ids: np.zeros((6 + 3 * len(ids),) * 2) + np.eye(6 + 3 * len(ids)) * 1e-12  # noqa: E731
    three = Associator(_cfg("uncertainty", chi2_dof=3)).associate(meas, pose, cands, joint)
    six = Associator(_cfg("uncertainty", chi2_dof=6)).associate(meas, pose, cands, joint)
    assert not three.matches and three.uncertain == [0]  # failed the gate, yet too close to be a new object
    assert [m.landmark for m in six.matches] == [0]
    assert six.matches[0].d2 == pytest.approx(10.0, rel=1e-6)
    far = Associator(_cfg("uncertainty")).associate(*_frame(40.0, 3), joint)
    assert far.new == [0]


# --- a landmark set with known truth ------------------------------------------------------------------------------


class Scene:
    """Landmarks in pairs 0.6 m apart with different looks; a pose estimate 1 m off (within its covariance)."""

    def __init__(self, seed: int) -> None:
        rng = np.random.default_rng(seed)
        self.rng = rng
        self.looks = _normalised(rng.normal(size=(4, 32)))
        centres = np.column_stack([rng.uniform(3, 8, 6), rng.uniform(-4, 4, 6), rng.uniform(0.5, 2.0, 6)])
        pts, looks = [], []
        for c in centres:
            d = _unit(rng.normal(size=3) * np.array([1, 1, 0.2])) * 0.3
            pts += [c + d, c - d]
            looks += list(rng.choice(4, size=2, replace=False))
        self.truth = np.array(pts)
        self.look = np.array(looks)
        self.emb = _normalised(self.looks[self.look] + 0.15 * _normalised(rng.normal(size=(len(pts), 32))))
        self.lm_cov = np.eye(3) * 0.05**2
        self.lm_est = self.truth + rng.normal(scale=0.05, size=self.truth.shape)
        # the pose: truth at the origin facing north; the estimate is off by a draw from its covariance
        self.pose_cov = np.diag([np.radians(1) ** 2, np.radians(1) ** 2, np.radians(2) ** 2, 0.6**2, 0.6**2, 0.05**2])
        xi = rng.multivariate_normal(np.zeros(6), self.pose_cov)
        self.T_true = gtsam.Pose3()
        self.T_est = self.T_true.compose(gtsam.Pose3.Expmap(-xi))
        self.R_meas = np.diag([0.1, 0.1, 0.1]) ** 2

    def frame(self, k: int = 6) -> tuple[list[Measurement], np.ndarray]:
        idx = self.rng.choice(len(self.truth), size=k, replace=False)
        out = []
        for j in idx:
            z = self.T_true.transformTo(self.truth[j]) + self.rng.multivariate_normal(np.zeros(3), self.R_meas)
            e = _normalised(self.emb[j] + 0.05 * _normalised(self.rng.normal(size=32)))
            out.append(Measurement(z, self.R_meas, e[None], "pa", int(self.look[j]), int(j)))
        return out, idx

    def candidates(self) -> list[Candidate]:
        return [
            Candidate(j, self.lm_est[j], self.lm_cov, self.emb[j][None], int(self.look[j]))
            for j in range(len(self.truth))
        ]

    def joint(self, ids: list[int]) -> np.ndarray:
        n = len(ids)
        J = np.zeros((6 + 3 * n, 6 + 3 * n))
        J[:6, :6] = self.pose_cov
        for k in range(n):
            J[6 + 3 * k : 9 + 3 * k, 6 + 3 * k : 9 + 3 * k] = self.lm_cov
        return J

    def pose(self) -> FramePose:
        return FramePose(self.T_est.rotation().matrix(), np.asarray(self.T_est.translation()), self.pose_cov)


def _normalised(x):
    return x / np.linalg.norm(x, axis=-1, keepdims=True)


def _scores(method: str, trials: int = 40) -> tuple[float, float]:
    """(precision, recall) of the landmark assignments over random scenes."""
    tp = fp = n = 0
    assoc = Associator(_cfg(method, geometric_radius_m=0.5))
    for seed in range(trials):
        sc = Scene(seed)
        meas, idx = sc.frame()
        res = assoc.associate(meas, sc.pose(), sc.candidates(), sc.joint)
        n += len(meas)
        for m in res.matches:
            if m.landmark == idx[m.measurement]:
                tp += 1
            else:
                fp += 1
        assert len({m.landmark for m in res.matches}) == len(res.matches)  # one-to-one
    return tp / max(tp + fp, 1), tp / n


@pytest.fixture(scope="module")
def scores() -> dict[str, tuple[float, float]]:
    return {m: _scores(m) for m in ("geometric", "uncertainty", "semantic", "oracle")}


def test_semantic_and_oracle_are_precise_and_complete(scores):
    for method in ("semantic", "oracle"):
        precision, recall = scores[method]
        assert precision >= 0.95, (method, scores)
        assert recall >= 0.85, (method, scores)


def test_ablation_order(scores):
    """Covariance-aware gating finds what Euclidean NN misses; appearance removes the pair confusions."""
    assert scores["uncertainty"][1] > scores["geometric"][1] + 0.2
    assert scores["semantic"][0] > scores["uncertainty"][0] + 0.05
    assert scores["semantic"][1] >= scores["uncertainty"][1] - 0.02


def test_semantic_rejects_a_close_but_different_looking_object():
    rng = np.random.default_rng(5)
    a, b = _normalised(rng.normal(size=(2, 16)))
    pose = FramePose(np.eye(3), np.zeros(3), np.eye(6) * 1e-6)
    R = np.eye(3) * 0.02
    cand = [Candidate(7, np.array([5.0, 0.0, 0.0]), np.eye(3) * 0.01, a[None], 1)]
    z = Measurement(np.array([5.1, 0.05, 0.0]), R, b[None], "pa", 2)  # 11 cm away, another look
    joint = lambda ids: np.diag([1e-6] * 6 + [0.01] * 3 * len(ids))  # noqa: E731
    assert Associator(_cfg("uncertainty")).associate([z], pose, cand, joint).matches  # geometry alone: same
    res = Associator(_cfg("semantic")).associate([z], pose, cand, joint)
    assert not res.matches and res.new == [0] and res.stats["semantic_rejected"] == 1
    res = Associator(_cfg("oracle")).associate([z], pose, cand, joint)
    assert not res.matches and res.new == [0]
    same = Measurement(z.point, R, a[None], "pa", 1)
    assert Associator(_cfg("semantic")).associate([same], pose, cand, joint).matches[0].landmark == 7


def test_oracle_drops_measurements_without_a_class():
    pose = FramePose(np.eye(3), np.zeros(3), np.eye(6) * 1e-6)
    res = Associator(_cfg("oracle")).associate([Measurement(np.array([3.0, 0, 0]), np.eye(3) * 0.01)], pose, [])
    assert res.dropped == [0] and not res.new


def test_hungarian_gives_each_landmark_one_measurement():
    pose = FramePose(np.eye(3), np.zeros(3), np.eye(6) * 1e-8)
    R = np.eye(3) * 0.04
    cand = [
        Candidate(1, np.array([5.0, 0, 0]), np.eye(3) * 1e-4),
        Candidate(2, np.array([5.0, 0.5, 0]), np.eye(3) * 1e-4),
    ]
    # both measurements gate to both landmarks; nearest-neighbour alone would give landmark 1 twice
    meas = [Measurement(np.array([5.05, 0.1, 0]), R), Measurement(np.array([5.0, 0.2, 0]), R)]
    joint = lambda ids: np.diag([1e-8] * 6 + [1e-4] * 3 * len(ids))  # noqa: E731
    res = Associator(_cfg("uncertainty")).associate(meas, pose, cand, joint)
    assert sorted(m.landmark for m in res.matches) == [1, 2]
    by_meas = {m.measurement: m.landmark for m in res.matches}
    assert by_meas == {0: 1, 1: 2}  # the assignment minimising the summed cost
    # three measurements, two landmarks: the third gated but lost -> ambiguous, not a new landmark
    meas.append(Measurement(np.array([5.0, 0.1, 0]), R))
    res = Associator(_cfg("uncertainty")).associate(meas, pose, cand, joint)
    assert len(res.matches) == 2 and len(res.ambiguous) == 1 and not res.new


def test_maximum_likelihood_prefers_the_certain_landmark():
    """Equal d^2, different |S|: ML picks the landmark with the smaller innovation covariance."""
    pose = FramePose(np.eye(3), np.zeros(3), np.eye(6) * 1e-10)
    R = np.eye(3) * 1e-4
    c_tight = Candidate(1, np.array([5.0, 0.1, 0.0]), np.eye(3) * 0.01)
    c_loose = Candidate(2, np.array([5.0, -0.4, 0.0]), np.eye(3) * 0.16)
    z = Measurement(np.array([5.0, 0.0, 0.0]), R)

    def joint(ids):
        J = np.eye(6 + 3 * len(ids)) * 1e-10
        for k, i in enumerate(ids):
            J[6 + 3 * k : 9 + 3 * k, 6 + 3 * k : 9 + 3 * k] = (c_tight if i == 1 else c_loose).cov
        return J

    res = Associator(_cfg("uncertainty")).associate([z], pose, [c_loose, c_tight], joint)
    assert res.matches[0].landmark == 1


def test_joint_marginal_is_requested_once_per_frame_with_capped_candidates():
    calls = []
    sc = Scene(3)
    meas, _ = sc.frame()

    def joint(ids):
        calls.append(list(ids))
        return sc.joint(ids)

    Associator(_cfg("semantic"), max_candidates=2).associate(meas, sc.pose(), sc.candidates(), joint)
    assert len(calls) == 1
    assert len(calls[0]) <= 2 * len(meas)


@pytest.mark.parametrize("cosine, outcome", [(0.9, "matched"), (0.7, "uncertain"), (0.3, "new")])
def test_a_near_measurement_that_looks_different_is_new_only_when_clearly_another_object(cosine, outcome):
    """+Semantics: failing the cosine gate next to a landmark the measurement resembles must not split the object."""
    pose = FramePose(np.eye(3), np.zeros(3), np.eye(6) * 1e-8)
    e_lm = np.array([[1.0, 0.0, 0.0]])
    e_meas = np.array([[cosine, np.sqrt(1 - cosine**2), 0.0]])
    cand = Candidate(0, np.array([3.0, 0.0, 0.0]), np.eye(3) * 0.01, e_lm, in_graph=False)
    meas = Measurement(np.array([3.05, 0.0, 0.0]), np.eye(3) * 0.01, e_meas, "pa")
    res = Associator(_cfg("semantic", cosine_min=0.8, uncertain_cosine_min=0.6)).associate([meas], pose, [cand])
    got = "matched" if res.matches else "uncertain" if res.uncertain else "new" if res.new else "?"
    assert got == outcome
