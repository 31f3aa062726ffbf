"""The linear summary of marginalised keyframes: the same quadratic, and the exact marginal of the eliminated poses."""

from __future__ import annotations

import gtsam
import numpy as np
import pytest
from gtsam.symbol_shorthand import L, X

from onboard.mapping.summary import augmented_in_order, key_dim, marginalise, summary_factor


def test_summary_factor_rebuilds_the_same_quadratic_from_its_arrays():
    rng = np.random.default_rng(3)
    keys = [X(4), L(1), L(9), L(2)]
    n = sum(key_dim(k) for k in keys)
    A = rng.normal(size=(n + 4, n + 1))
    aug = A.T @ A
    linpoint = gtsam.Values()
    linpoint.insert(X(4), gtsam.Pose3(gtsam.Rot3.Ypr(0.3, 0.0, 0.1), np.array([1.0, 2.0, 3.0])))
    for k in keys[1:]:
        linpoint.insert(k, gtsam.Point3(*rng.normal(size=3)))
    factor = summary_factor(keys, aug, linpoint)
    back = augmented_in_order(factor.linearize(linpoint), keys)
    assert np.allclose(back, aug, atol=1e-9 * np.abs(aug).max())
    with pytest.raises(ValueError):
        summary_factor(keys[:2], aug, linpoint)


def _chain() -> tuple[gtsam.NonlinearFactorGraph, gtsam.Values]:
    """Four poses, each seeing one landmark; a prior on the first pose."""
    g, v = gtsam.NonlinearFactorGraph(), gtsam.Values()
    n6 = gtsam.noiseModel.Diagonal.Sigmas(np.array([0.01, 0.01, 0.02, 0.05, 0.05, 0.05]))
    n3 = gtsam.noiseModel.Diagonal.Sigmas(np.array([0.01, 0.01, 0.1]))
    landmark = np.array([3.0, 2.0, 1.0])
    g.add(gtsam.PriorFactorPose3(X(0), gtsam.Pose3(), n6))
    v.insert(L(0), gtsam.Point3(*(landmark + 0.05)))
    for k in range(4):
        truth = gtsam.Pose3(gtsam.Rot3.Yaw(0.1 * k), np.array([0.8 * k, 0.1 * k, 0.0]))
        v.insert(X(k), truth.compose(gtsam.Pose3(gtsam.Rot3.Yaw(0.01), np.array([0.02, -0.01, 0.0]))))
        if k:
            prev = gtsam.Pose3(gtsam.Rot3.Yaw(0.1 * (k - 1)), np.array([0.8 * (k - 1), 0.1 * (k - 1), 0.0]))
            g.add(gtsam.BetweenFactorPose3(X(k - 1), X(k), prev.between(truth), n6))
        p = truth.transformTo(landmark)
        g.add(gtsam.BearingRangeFactor3D(X(k), L(0), gtsam.Unit3(p), float(np.linalg.norm(p)), n3))
    return g, v


def test_marginalising_the_old_poses_leaves_their_exact_linear_marginal_on_the_rest():
    g, v = _chain()
    touching = gtsam.NonlinearFactorGraph()
    for i in range(g.size()):
        if any(k in (X(0), X(1)) for k in g.at(i).keys()):
            touching.add(g.at(i))
    s = marginalise(touching, v, [X(0), X(1)])
    assert s.keys == sorted([X(2), L(0)]) or set(s.keys) == {X(2), L(0)}
    # summary + the factors that stay = the full problem's marginal on (X2, X3, L0), at the same linearisation point
    reduced = gtsam.NonlinearFactorGraph()
    for i in range(g.size()):
        if not any(k in (X(0), X(1)) for k in g.at(i).keys()):
            reduced.add(g.at(i))
    reduced.add(s.factor())
    rv = gtsam.Values(v)
    rv.erase(X(0))
    rv.erase(X(1))
    keys = [X(2), X(3), L(0)]
    full = gtsam.Marginals(g, v).jointMarginalCovariance(keys).fullMatrix()
    kept = gtsam.Marginals(reduced, rv).jointMarginalCovariance(keys).fullMatrix()
    assert np.allclose(kept, full, rtol=1e-6, atol=1e-12)
