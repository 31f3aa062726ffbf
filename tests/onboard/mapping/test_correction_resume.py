"""A restarted ``correction`` worker continues its applied correction and declared-reset count (onboard/state.py)."""

from __future__ import annotations

import numpy as np

from onboard.bus import types as msgs
from onboard.config import OasisConfig
from onboard.frames import quat_from_rot, rot_z
from onboard.mapping.correction import HOLDING, CorrectionComponent

NS = 1_000_000_000


def _odometry(stamp_ns: int, xyz) -> object:
    cov = np.diag([0.25] * 3 + [1e-4, 1e-4, 4e-4])
    return msgs.Odometry(
        header=msgs.header(stamp_ns, "world"),
        child_frame_id="body",
        pose=msgs.PoseWithCovariance(
            pose=msgs.Pose(position=msgs.point(xyz), orientation=msgs.quaternion(quat_from_rot(rot_z(0.2)))),
            covariance=msgs.f64(cov, 36),
        ),
        twist=msgs.TwistWithCovariance(
            twist=msgs.Twist(linear=msgs.vector3((0.3, 0, 0)), angular=msgs.vector3((0, 0, 0))),
            covariance=msgs.f64(np.eye(6) * 1e-4, 36),
        ),
    )


def _sent(out) -> np.ndarray:
    p = next(m for s, m in out if s == "nav/corrected").pose.pose.position
    return np.array([p.x, p.y, p.z])


def test_the_sent_position_does_not_fall_back_onto_the_odometry_after_a_restart(tmp_path, monkeypatch) -> None:
    monkeypatch.setenv("OASIS_DIVE_ID", "dive-c")
    cfg = OasisConfig()
    cfg.run.state_dir = str(tmp_path)
    cfg.correction.reset_confirm_s = 0.0  # (the reset's confirmation is tested on its own)
    first = CorrectionComponent(cfg)
    assert "no checkpoint" in first.resume_note
    mc = msgs.MapCorrection(
        header=msgs.header(NS, "world"),
        valid=True,
        landmarks=4,
        keyframe=9,
        translation=msgs.vector3((4.0, -1.0, 0.0)),
        yaw=0.0,
        covariance=msgs.f64(np.diag([0.01] * 3 + [1e-4]), 16),
        odometry_position=msgs.point((1.0, 2.0, 3.0)),
        odometry_covariance=msgs.f64(np.diag([25.0] * 3 + [1e-4]), 16),
    )
    first.handle("nav/map_correction", mc)
    t = NS
    for _ in range(3):
        out = first.handle("nav/odometry", _odometry(t, (1.0, 2.0, 3.0)))
        t += NS // 10
    before = _sent(out)
    assert (
        np.linalg.norm(before - np.array([1.0, 2.0, 3.0])) > 1.0 and first.filter.reset_count == 1
    )  # a declared reset
    first.tick(t)  # checkpoints (due at once)
    second = CorrectionComponent(cfg)  # the worker was killed and restarted
    assert second.resume_note.startswith("resumed") and second.filter.reset_count == 1
    after = _sent(second.handle("nav/odometry", _odometry(t + NS, (1.0, 2.0, 3.0))))
    assert np.allclose(after, before, atol=1e-6) and second.filter.state == HOLDING  # held, not dropped
    fresh_cfg = OasisConfig()
    fresh_cfg.run.persist = False
    fresh = _sent(CorrectionComponent(fresh_cfg).handle("nav/odometry", _odometry(t + NS, (1.0, 2.0, 3.0))))
    assert np.allclose(fresh, [1.0, 2.0, 3.0])  # what a restart without the checkpoint would send
