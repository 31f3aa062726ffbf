"""Re-running only the correction over a mapper output file gives what the component sends when run directly."""

from __future__ import annotations


import numpy as np

from onboard.bus import types as msgs
from onboard.bus.recording import RecordingWriter
from onboard.config import OasisConfig
from onboard.frames import quat_from_rot, rot_z
from onboard.harness.eval.correction_replay import ReplayRow, replay, replay_table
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


def _scores(odo, mp, sent, rpe_odo, rpe_sent, resets=0, flips=0):
    st = lambda a, r: {"poses": 10, "ape_rmse_m": a, "rpe_per_m": r}  # noqa: E731
    return {
        "streams": {"odometry": st(odo, rpe_odo), "map": st(mp, 0.1), "sent": st(sent, rpe_sent)},
        "correction": {
            "resets": resets,
            "resets_per_10min": resets * 1.0,
            "gate_enters": 1,
            "gate_leaves": flips,
            "flip_flops": flips,
        },
    }


def test_the_replay_table_states_sent_against_map_and_rpe_against_odometry():
    rows = [
        ReplayRow("Run 4", "+Semantics (PA)", _scores(0.55, 0.29, 0.38, 0.030, 0.037), 8.9),
        ReplayRow("Run 5", "+Semantics (PA)", _scores(0.22, None, 0.22, 0.5, None, resets=1, flips=1), 4.0),
    ]
    lines = replay_table(rows).splitlines()
    assert len(lines) == 4
    run4 = [c.strip() for c in lines[2].strip("|").split("|")]
    assert run4[2:6] == ["0.550", "0.290", "0.380", "+31.0%"]  # 0.38 / 0.29 - 1
    assert run4[6] == "1.23x"  # 0.037 / 0.030
    assert run4[7] == "0 (0.0)" and run4[8] == "1 / 0 / 0"
    run5 = [c.strip() for c in lines[3].strip("|").split("|")]
    assert run5[3] == "-" and run5[5] == "-" and run5[6] == "-x"  # not computable, not invented
    assert run5[7] == "1 (1.0)" and run5[8] == "1 / 1 / 1"
