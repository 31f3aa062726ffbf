"""Re-running only the correction over a mapper output file gives what the component sends when run directly."""

from __future__ import annotations


import numpy as np

from onboard.bus import types as msgs
from onboard.bus.recording import RecordingWriter
from onboard.config import OasisConfig
from onboard.frames import quat_from_rot, rot_z
from onboard.harness.eval.correction_replay import replay
from onboard.mapping.correction import CorrectionComponent

NS = 1_000_000_000
STEP = NS // 10


def _odometry(stamp_ns: int, x: float):
    return msgs.Odometry(
        header=msgs.header(stamp_ns, "world"),
        child_frame_id="body",
        pose=msgs.PoseWithCovariance(
            pose=msgs.Pose(position=msgs.point((x, 0.0, 3.0)), orientation=msgs.quaternion(quat_from_rot(rot_z(0.0)))),
            covariance=msgs.f64(np.diag([0.25] * 3 + [1e-4, 1e-4, 4e-4]), 36),
        ),
        twist=msgs.TwistWithCovariance(
            twist=msgs.Twist(linear=msgs.vector3((0.2, 0, 0)), angular=msgs.vector3((0, 0, 0))),
            covariance=msgs.f64(np.eye(6) * 1e-4, 36),
        ),
    )


def _correction(stamp_ns: int, x: float):
    return msgs.MapCorrection(
        header=msgs.header(stamp_ns, "world"),
        valid=True,
        landmarks=3,
        keyframe=1,
        translation=msgs.vector3((0.0, 1.0, 0.0)),
        yaw=0.0,
        covariance=msgs.f64(np.diag([0.01] * 3 + [1e-4]), 16),
        odometry_position=msgs.point((x, 0.0, 3.0)),
        odometry_covariance=msgs.f64(np.diag([0.25] * 3 + [1e-4]), 16),
    )


def test_replay_matches_the_component_run_directly(tmp_path):
    stream = []
    for i in range(300):  # 30 s at 10 Hz, 0.2 m/s north; a 1 m east correction at 2 s
        t = NS + i * STEP
        stream.append(("nav/odometry", t, _odometry(t, 0.02 * i)))
        if i == 20:
            stream.append(("nav/map_correction", t, _correction(t, 0.02 * i)))
    path = tmp_path / "mapper.mcap"
    w = RecordingWriter(path)
    for s, t, m in stream:
        w.write(s, m, log_time_ns=t)
    w.close()
    cfg = OasisConfig()
    rep = replay(path, cfg)
    direct = CorrectionComponent(cfg)
    sent = [m for s, _, msg in stream for (s2, m) in direct.handle(s, msg) if s2 == "nav/corrected"]
    assert len(rep.sent) == len(sent) == 300 and len(rep.odometry) == 300
    ys = np.array([m.pose.pose.position.y for m in sent])
    assert np.allclose(rep.sent.positions[:, 1], ys)
    assert np.isfinite(rep.sent.positions).all()
    assert 0.0 < ys[-1] < 1.0 and np.all(np.diff(ys) >= 0.0)  # converging on the 1 m, at a bounded rate
    assert np.max(np.diff(ys)) <= cfg.correction.max_translation_rate_mps * 0.1 + 1e-12
