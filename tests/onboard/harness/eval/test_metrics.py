"""Hand-worked cases for onboard/harness/eval/metrics.py: Umeyama, APE, RPE, map precision/recall."""

from __future__ import annotations

import math

import numpy as np
import pytest

from onboard.harness.eval import metrics as M
from onboard.frames import quat_from_rpy, rot_from_rpy


def lawnmower(n: int = 400, seed: int = 0) -> M.Trajectory:
    """A 3-D survey-like path (x north, y east, z down), 10 Hz, with yaw following the heading."""
    t = np.arange(n) * 100_000_000
    s = np.linspace(0.0, 4 * math.pi, n)
    pos = np.stack([10 * np.cos(s) + 0.3 * s, 6 * np.sin(2 * s), 2.0 + 0.5 * np.sin(s)], axis=1)
    yaw = np.arctan2(np.gradient(pos[:, 1]), np.gradient(pos[:, 0]))
    q = np.array([quat_from_rpy(0.02 * math.sin(k), 0.01, y) for k, y in enumerate(yaw)])
    return M.Trajectory(t, pos, q)


def test_umeyama_recovers_known_rotation_and_translation():
    rng = np.random.default_rng(1)
    src = rng.uniform(-5, 5, size=(50, 3))
    R = rot_from_rpy(0.1, -0.2, 1.3)
    t = np.array([3.0, -7.0, 1.5])
    al = M.umeyama_se3(src, src @ R.T + t)
    np.testing.assert_allclose(al.R, R, atol=1e-12)
    np.testing.assert_allclose(al.t, t, atol=1e-12)
    assert math.isclose(al.yaw_rad, 1.3, abs_tol=0.3)  # yaw of a rotation with roll/pitch is close to it


def test_umeyama_handles_a_planar_trajectory_without_reflection():
    rng = np.random.default_rng(2)
    src = np.column_stack([rng.uniform(-5, 5, 30), rng.uniform(-5, 5, 30), np.full(30, 2.0)])  # constant depth
    R = rot_from_rpy(0.0, 0.0, -2.0)
    t = np.array([1.0, 2.0, 0.3])
    al = M.umeyama_se3(src, src @ R.T + t)
    assert np.linalg.det(al.R) == pytest.approx(1.0)
    np.testing.assert_allclose(al.apply(src), src @ R.T + t, atol=1e-9)


def test_umeyama_rejects_collinear_and_too_few_points():
    line = np.outer(np.arange(10.0), [1.0, 2.0, 0.0])
    with pytest.raises(ValueError, match="line"):
        M.umeyama_se3(line, line + 1.0)
    with pytest.raises(ValueError, match="at least 3"):
        M.umeyama_se3(np.zeros((2, 3)), np.zeros((2, 3)))


def test_ape_is_zero_for_a_rigidly_moved_copy_and_the_alignment_is_the_inverse_motion():
    ref = lawnmower()
    R = rot_from_rpy(0.0, 0.0, math.radians(-17.2))
    t = np.array([100.0, -50.0, 0.5])
    est = ref.transformed(R, t)
    res = M.ape_translation(ref, est)
    assert res.rmse < 1e-9
    np.testing.assert_allclose(res.alignment.R, R.T, atol=1e-9)
    assert math.degrees(res.alignment.yaw_rad) == pytest.approx(17.2, abs=1e-6)
    unaligned = M.ape_translation(ref, est, align="none")
    assert unaligned.rmse > 50.0


def test_ape_of_injected_noise_matches_its_standard_deviation():
    ref = lawnmower(n=4000)
    rng = np.random.default_rng(3)
    sigma = 0.05
    est = M.Trajectory(ref.stamps_ns, ref.positions + rng.normal(0, sigma, ref.positions.shape), ref.quats_wxyz)
    res = M.ape_translation(ref, est)
    # E||n||^2 = 3 sigma^2 for isotropic noise: rmse ~ sqrt(3) * sigma (minus a hair for the fit's 6 dof)
    assert res.rmse == pytest.approx(math.sqrt(3) * sigma, rel=0.03)
    assert res.stats.n == 4000


def test_ape_of_a_constant_offset_vanishes_after_alignment_but_not_with_origin_alignment():
    ref = lawnmower()
    est = M.Trajectory(ref.stamps_ns, ref.positions + [0.0, 0.0, 0.0], ref.quats_wxyz)
    drift = np.linspace(0, 2.0, len(ref))[:, None] * np.array([1.0, 0.0, 0.0])  # 2 m linear drift north
    est = M.Trajectory(ref.stamps_ns, ref.positions + drift, ref.quats_wxyz)
    se3 = M.ape_translation(ref, est)
    origin = M.ape_translation(ref, est, align="origin")
    # origin alignment keeps the whole drift: rmse of a linear ramp 0..2 = 2/sqrt(3)
    assert origin.rmse == pytest.approx(2 / math.sqrt(3), rel=1e-3)
    assert se3.rmse < origin.rmse


def test_nearest_association_pairs_within_max_diff_only():
    ref = M.Trajectory(np.arange(0, 1_000_000_000, 20_000_000), np.zeros((50, 3)))  # 50 Hz
    est_t = np.array([5_000_000, 100_000_000, 333_000_000, 2_000_000_000])  # last one is outside
    est = M.Trajectory(est_t, np.zeros((4, 3)))
    a = M.associate(ref, est, max_diff_s=0.01)
    np.testing.assert_array_equal(a.est.stamps_ns, est_t[:3])
    np.testing.assert_array_equal(a.ref.stamps_ns, [0, 100_000_000, 340_000_000])


def test_interpolated_association_interpolates_the_reference_linearly():
    ref = M.Trajectory(
        [0, 1_000_000_000], [[0.0, 0.0, 0.0], [1.0, 2.0, 3.0]], [quat_from_rpy(0, 0, 0), quat_from_rpy(0, 0, 1.0)]
    )
    est = M.Trajectory([250_000_000, 1_000_000_000, 3_000_000_000], np.zeros((3, 3)), np.tile([1.0, 0, 0, 0], (3, 1)))
    a = M.associate(ref, est, max_diff_s=1.0, method="interpolate")
    np.testing.assert_allclose(a.ref.positions, [[0.25, 0.5, 0.75], [1.0, 2.0, 3.0]])
    yaw = [math.atan2(R[1, 0], R[0, 0]) for R in a.ref.rotations()]
    np.testing.assert_allclose(yaw, [0.25, 1.0], atol=1e-9)


def test_rpe_per_metre_of_a_perfect_copy_is_zero_and_of_a_scale_error_is_the_scale_error():
    ref = lawnmower()
    assert M.rpe_translation(ref, ref.transformed(rot_from_rpy(0, 0, 2.0), np.ones(3))).stats.rmse < 1e-9
    # a 2 % scale error makes every 1 m segment 2 cm wrong along the motion
    est = M.Trajectory(ref.stamps_ns, ref.positions * 1.02, ref.quats_wxyz)
    res = M.rpe_translation(ref, est, delta_m=1.0)
    assert res.per_metre == pytest.approx(0.02, rel=0.05)
    assert res.stats.rmse > res.per_metre  # segments overshoot 1 m a little
    for i, j in res.pairs:
        assert np.linalg.norm(np.diff(ref.positions[i : j + 1], axis=0), axis=1).sum() >= 1.0


def test_map_precision_recall_hand_placed():
    truth = np.array([[0.0, 0.0, 5.0], [10.0, 0.0, 5.0], [0.0, 10.0, 5.0], [10.0, 10.0, 5.0]])
    est = np.array(
        [
            [0.3, 0.0, 5.0],  # correct for object 0 (0.3 m)
            [0.0, -0.6, 5.0],  # duplicate of object 0 (0.6 m, object 0 taken by the nearer one)
            [10.0, 0.0, 5.4],  # correct for object 1 (0.4 m)
            [0.0, 12.0, 5.0],  # misplaced: 2 m from object 2
            [30.0, 30.0, 5.0],  # false positive: nothing near
        ]
    )
    m = M.match_map(est, truth, radius_m=1.0)
    assert m.pairs == [(0, 0), (2, 1)]
    assert m.labels == [M.CORRECT, M.DUPLICATE, M.CORRECT, M.MISPLACED, M.FALSE_POSITIVE]
    assert m.precision == pytest.approx(2 / 5)
    assert m.recall == pytest.approx(2 / 4)
    assert m.f1 == pytest.approx(2 * 0.4 * 0.5 / 0.9)
    assert m.duplicates == 1 and m.misplaced == 1 and m.false_positives == 3
    assert m.rmse_m == pytest.approx(math.sqrt((0.3**2 + 0.4**2) / 2))


def test_map_matching_is_one_to_one_and_maximises_the_number_of_matches():
    # Greedy nearest-first would give object 0 to landmark 0 (0.1 m) and leave landmark 1 unmatched;
    # the optimal assignment matches both.
    truth = np.array([[0.0, 0.0, 0.0], [1.5, 0.0, 0.0]])
    est = np.array([[0.6, 0.0, 0.0], [-0.3, 0.0, 0.0]])
    m = M.match_map(est, truth, radius_m=1.0)
    assert sorted(m.pairs) == [(0, 1), (1, 0)]
    assert m.precision == 1.0 and m.recall == 1.0


def test_map_landmarks_are_transformed_by_the_trajectory_alignment():
    truth = np.array([[5.0, 0.0, 2.0], [0.0, 5.0, 2.0], [-5.0, -5.0, 2.0]])
    R = rot_from_rpy(0, 0, math.radians(90))
    t = np.array([3.0, 4.0, 0.0])
    est_world = (truth - t) @ R  # the estimator's world: truth = R est + t
    al = M.Alignment(R, t)
    assert M.match_map(est_world, truth, radius_m=0.5).tp < 3
    m = M.match_map(est_world, truth, radius_m=0.5, alignment=al)
    assert m.tp == 3 and m.rmse_m < 1e-9


def test_pr_curve_is_monotone_in_radius():
    rng = np.random.default_rng(4)
    truth = rng.uniform(-20, 20, size=(15, 3))
    est = np.vstack([truth + rng.normal(0, 0.7, truth.shape), rng.uniform(-20, 20, size=(6, 3))])
    curve = M.pr_curve(est, truth, [3.0, 0.1, 0.5, 1.0, 2.0, 0.25])
    radii = [c["radius_m"] for c in curve]
    assert radii == sorted(radii)
    tps = [c["tp"] for c in curve]
    assert tps == sorted(tps) and tps[0] < tps[-1]
    assert all(b["recall"] >= a["recall"] and b["precision"] >= a["precision"] for a, b in zip(curve, curve[1:]))


def test_empty_map_scores_zero_without_dividing_by_zero():
    m = M.match_map(np.zeros((0, 3)), np.ones((3, 3)))
    assert (m.precision, m.recall, m.tp) == (0.0, 0.0, 0)
    assert math.isnan(m.rmse_m)


def test_lap_boundaries_of_two_loops():
    s = np.linspace(0, 4 * math.pi, 800, endpoint=False)
    pos = np.stack([10 * np.cos(s), 10 * np.sin(s), np.zeros_like(s)], axis=1)
    laps = M.lap_boundaries(M.Trajectory(np.arange(800) * 10**8, pos))
    assert len(laps) == 2
    assert laps[0][0] == 0 and abs(laps[0][1] - 400) <= 10
    assert laps[1][1] == 799


def test_distractors_excluded_from_the_score_count_neither_way():
    truth = np.array([[0.0, 0.0, 0.0], [5.0, 0.0, 0.0], [10.0, 0.0, 0.0]])
    scored = np.array([True, True, False])  # the third is an algae marking
    est = np.array([[0.1, 0.0, 0.0], [10.2, 0.0, 0.0], [9.8, 0.3, 0.0], [20.0, 0.0, 0.0]])
    m = M.match_map(est, truth, radius_m=1.0, scored=scored)
    assert m.labels[1] == M.EXCLUDED and m.labels[2] == M.EXCLUDED and m.excluded == 2
    assert (m.n_estimated, m.n_truth, m.tp) == (2, 2, 1)
    assert m.precision == 0.5 and m.recall == 0.5  # the landmark at 20 m is a false positive, object 1 missed
    plain = M.match_map(est, truth, radius_m=1.0)
    assert (plain.n_estimated, plain.n_truth, plain.tp) == (4, 3, 2)
