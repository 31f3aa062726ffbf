"""Cross-check of OASIS APE/RPE against evo (dev-only, GPLv3: imported here, never by the package).

Only ``evo.core`` is used: ``evo.tools.settings`` would create ~/.evo.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from onboard.harness.eval import metrics as M
from onboard.frames import quat_from_rpy

evo_metrics = pytest.importorskip("evo.core.metrics")
from evo.core import sync  # noqa: E402
from evo.core.trajectory import PoseTrajectory3D  # noqa: E402


def _dive(seed: int) -> tuple[M.Trajectory, M.Trajectory]:
    """A 50 Hz ground truth and a 10 Hz drifting, noisy, rotated estimate with jittered stamps."""
    rng = np.random.default_rng(seed)
    n = 3000
    t = np.arange(n) * 20_000_000
    s = np.linspace(0, 6 * math.pi, n)
    pos = np.stack([12 * np.cos(s), 8 * np.sin(s) + 0.2 * s, 3 + 0.3 * np.sin(3 * s)], axis=1)
    yaw = np.unwrap(np.arctan2(np.gradient(pos[:, 1]), np.gradient(pos[:, 0])))
    q = np.array([quat_from_rpy(0.01 * math.sin(k / 50), 0.02, y) for k, y in enumerate(yaw)])
    ref = M.Trajectory(t, pos, q)
    k = np.arange(0, n, 5)
    jitter = rng.integers(-3_000_000, 3_000_000, size=k.size)
    drift = np.cumsum(rng.normal(0, 0.01, size=(k.size, 3)), axis=0)
    est_pos = pos[k] + drift + rng.normal(0, 0.03, size=(k.size, 3))
    yaw_off = 0.4
    Rz = np.array([[math.cos(yaw_off), -math.sin(yaw_off), 0], [math.sin(yaw_off), math.cos(yaw_off), 0], [0, 0, 1]])
    est = M.Trajectory(t[k] + jitter, est_pos, q[k]).transformed(Rz, np.array([5.0, -3.0, 0.2]))
    return ref, est


def _evo(traj: M.Trajectory) -> PoseTrajectory3D:
    return PoseTrajectory3D(
        positions_xyz=traj.positions.copy(),
        orientations_quat_wxyz=traj.quats_wxyz.copy(),
        timestamps=traj.times_s.copy(),
    )


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_ape_matches_evo(seed):
    ref, est = _dive(seed)
    ours = M.ape_translation(ref, est, max_diff_s=0.01)
    r, e = sync.associate_trajectories(_evo(ref), _evo(est), max_diff=0.01)
    assert r.num_poses == ours.stats.n
    e.align(r, correct_scale=False)
    ape = evo_metrics.APE(evo_metrics.PoseRelation.translation_part)
    ape.process_data((r, e))
    stats = ape.get_all_statistics()
    assert ours.rmse == pytest.approx(stats["rmse"], rel=1e-9)
    assert ours.stats.max == pytest.approx(stats["max"], rel=1e-9)
    assert ours.stats.median == pytest.approx(stats["median"], rel=1e-9)


@pytest.mark.parametrize("seed", [0, 3])
def test_rpe_per_metre_matches_evo(seed):
    ref, est = _dive(seed)
    ours = M.rpe_translation(ref, est, delta_m=1.0, max_diff_s=0.01)
    r, e = sync.associate_trajectories(_evo(ref), _evo(est), max_diff=0.01)
    rpe = evo_metrics.RPE(
        evo_metrics.PoseRelation.translation_part,
        delta=1.0,
        delta_unit=evo_metrics.Unit.meters,
        all_pairs=False,
        pairs_from_reference=True,
    )
    rpe.process_data((r, e))
    assert ours.stats.n == len(rpe.error)
    assert ours.stats.rmse == pytest.approx(rpe.get_statistic(evo_metrics.StatisticsType.rmse), rel=1e-9)
    np.testing.assert_allclose(ours.errors, rpe.error, rtol=1e-9, atol=1e-12)
