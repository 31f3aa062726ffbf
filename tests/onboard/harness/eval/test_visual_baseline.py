"""The orb-vo evaluation method: run over a recorded dive, scored on its tracked part, and rendered in the tables."""

from __future__ import annotations

import cv2
import numpy as np

from onboard.bus import types as m
from onboard.bus.recording import RecordingWriter
from onboard.config import OasisConfig
from onboard.frames import RigidTransform, quat_from_rot
from onboard.harness.eval import paper, plots, report
from onboard.harness.eval.methods import BY_KEY, select
from onboard.harness.eval.metrics import Trajectory
from onboard.harness.eval.visual_baseline import score_visual
from tests.onboard.nav.test_visual_odometry import INTR, poses, render, texture

T0 = 1_700_000_000 * 10**9
FRAME_NS = 500_000_000  # 2 Hz frames


def _write_dive(path, frames: list[np.ndarray], speed_mps: float, duration_s: float) -> None:
    K = INTR.K
    with RecordingWriter(path) as w:
        w.write(
            "camera/info",
            m.CameraInfo(
                header=m.header(T0, "camera"),
                height=INTR.height,
                width=INTR.width,
                distortion_model="plumb_bob",
                d=m.f64(np.zeros(5)),
                k=m.f64(K, 9),
                r=m.f64(np.eye(3), 9),
                p=m.f64(np.c_[K, np.zeros(3)], 12),
                binning_x=0,
                binning_y=0,
                roi=m.RegionOfInterest(x_offset=0, y_offset=0, height=0, width=0, do_rectify=False),
            ),
        )
        for k in range(int(duration_s * 10) + 1):  # 10 Hz DVL at the vehicle's speed
            t = T0 + k * 100_000_000
            w.write(
                "dvl/velocity",
                m.DvlVelocity(
                    header=m.header(t, "body"),
                    velocity=m.vector3((speed_mps, 0.0, 0.0)),
                    covariance=m.f64(np.eye(3) * 1e-4, 9),
                    valid=True,
                    figure_of_merit_mps=0.01,
                    altitude_m=1.0,
                    source="sim",
                ),
            )
        for k, img in enumerate(frames):
            ok, jpeg = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, 95])
            assert ok
            w.write(
                "camera/image",
                m.CompressedImage(
                    header=m.header(T0 + k * FRAME_NS, "camera"), format="jpeg", data=m.u8(jpeg.tobytes())
                ),
            )


def _arc(n: int, step_m: float, yaw_deg: float) -> list[RigidTransform]:
    """Camera poses along an arc: ``step_m`` forward (optical z) per frame, turning ``yaw_deg`` per frame (a
    straight line would leave the SE(3) alignment of the APE undetermined)."""
    out, c = [], np.zeros(3)
    for k, base in enumerate(poses(n, np.zeros(3), yaw_deg)):
        out.append(RigidTransform(base.R, c.copy()))
        c = c + base.R @ np.array([0.0, 0.0, step_m]) if k < n - 1 else c
    return out


def test_orb_vo_is_a_method_of_its_own_kind() -> None:
    chosen, notes = select(["orb"])
    assert [x.key for x in chosen] == ["orb-vo"] and not notes
    assert BY_KEY["orb-vo"].visual and not BY_KEY["semantic-pa"].visual
    assert "orb-vo" in [x.key for x in select(None)[0]]  # evaluated by default, like the others


def test_orb_vo_scored_over_a_recorded_dive_and_rendered(tmp_path) -> None:
    """Frames of a textured scene from a camera moving 0.12 m per frame, with the DVL at that speed; then the
    second half of the dive is flat water (no texture): tracking is lost there and the tracked share says so."""
    cfg = OasisConfig()  # the default mount: looking ahead from the nose
    body_T_cam = RigidTransform.from_config(cfg.frames.body_T_camera)
    cams = _arc(10, 0.12, 3.0)
    tex = texture(7)
    rng = np.random.default_rng(0)
    flat = [np.clip(100 + rng.normal(0, 2, (INTR.height, INTR.width)), 0, 255).astype(np.uint8) for _ in range(4)]
    frames = [render(c, tex) for c in cams[:6]] + flat
    path = tmp_path / "dive.mcap"
    _write_dive(path, frames, 0.24, 5.0)
    bodies = [c @ body_T_cam.inverse() for c in cams]
    truth = Trajectory(
        np.array([T0 + k * FRAME_NS for k in range(10)]),
        np.array([b.t for b in bodies]),
        np.array([quat_from_rot(b.R) for b in bodies]),
    )
    sc = score_visual("orb-vo", "ORB VO", path, cfg, truth, lambda s: None, "Run 9")
    v = sc.visual
    assert v["scale_source"] == "dvl" and v["pairs"] == 9
    assert v["tracked_pairs"] == 5 and abs(v["tracked_fraction"] - 5 / 9) < 1e-9
    assert v["lost_reasons"] == {"matches": 4} and v["reinitialisations"] == 4
    assert v["segments"] == 1  # the lost frames never tracked again: no second segment
    assert sc.ape is not None and sc.ape.rmse < 0.03  # 0.6 m of motion, metric scale from the DVL
    assert v["longest_segment"]["poses"] == 6
    # the report: its own row with the tracked share, no Table II column, the visual table, the paper's cell
    d = sc.as_dict()
    odo = dict(d, method="odometry", label="Odometry", visual={}, ape_rmse_m=0.5)
    results = {
        "methods": [{"key": "odometry", "label": "Odometry"}, {"key": "orb-vo", "label": "ORB VO", "kind": "visual"}],
        "runs": {
            "run5": {"title": "Run 5", "objects": 4, "path_length_m": 0.6, "methods": {"odometry": odo, "orb-vo": d}}
        },
        "settings": {"match_radius_m": 1.0, "rpe_delta_m": 1.0},
        "vo_settings": {"min_inliers": 30},
    }
    ape_table = report.table_ape(results)
    assert f"{d['ape_rmse_m']:.2f} (56 % tracked)" in ape_table
    assert "ORB VO" not in report.table_map(results) and "Odometry" in report.table_map(results)
    vis = report.table_visual(results)
    assert "| Run 5 | ORB VO | 56 % (5/9) | " in vis and "matches 4" in vis and "fewer than 30" in vis
    vs_paper = paper.table_ape_vs_paper(results)
    assert f"{d['ape_rmse_m']:.2f} (56 %) / 2.28 (27 %)" in vs_paper
    assert v["pair_tracked"] == [True] * 5 + [False] * 4 and len(v["pair_inliers"]) == 9
    if plots.available():
        png = plots.plot_vo_tracking(tmp_path / "tracking.png", v, 30, "Run 9")
        assert png.stat().st_size > 5_000


def test_a_dive_without_frames_gives_a_note_not_a_crash(tmp_path) -> None:
    path = tmp_path / "empty.mcap"
    _write_dive(path, [], 0.2, 1.0)
    truth = Trajectory(np.array([T0, T0 + 10**9, T0 + 2 * 10**9]), np.zeros((3, 3)), np.tile([1.0, 0, 0, 0], (3, 1)))
    sc = score_visual("orb-vo", "ORB VO", path, OasisConfig(), truth, lambda s: None)
    assert sc.ape is None and any("0 camera/image frames" in n for n in sc.notes)


def test_eval_runs_orb_vo_beside_the_mapping_methods_without_a_front_end(monkeypatch, tmp_path) -> None:
    """``oasis eval --methods odometry,orb-vo`` on the fake dive (it has no camera frames): the VO gets a note,
    the mapping method its front end, and the tables render with the VO in Table III but not in Table II."""
    from onboard.harness.eval import dataset, pipeline, runner
    from tests.onboard.harness.eval import fakes

    monkeypatch.setattr(dataset, "_sim", lambda: fakes.SIM)
    monkeypatch.setattr(pipeline, "COMPONENTS", dict(fakes.COMPONENTS))
    fakes.FakeEkf.runs = 0
    opts = runner.EvalOptions(
        out=tmp_path / "out",
        cache=tmp_path / "cache",
        runs=["3"],
        progress=False,
        methods=["odometry", "orb-vo"],
        jobs=1,
        figures=plots.available(),
    )
    code, res = runner.evaluate(opts, log=lambda s: None)
    assert code == 0 and fakes.FakeEkf.runs == 1
    vo = res["runs"]["run3"]["methods"]["orb-vo"]
    assert vo["ape_rmse_m"] is None and any("camera/image" in n for n in vo["notes"])
    assert [m["kind"] for m in res["methods"]] == ["backend", "visual"]
    md = (tmp_path / "out" / "results.md").read_text()
    table2 = md.split("**Table II")[1].split("\n\n")[1]
    table3 = md.split("**Table III")[1].split("\n\n")[1]
    assert "ORB VO" not in table2 and "ORB VO" in table3
    assert not list((tmp_path / "out").rglob("*map_orb-vo*"))  # no map figure for a method without a map
