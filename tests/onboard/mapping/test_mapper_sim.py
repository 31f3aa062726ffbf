"""EKF + opti-acoustic fusion + the mapper over a simulated 2-lap pool dive (onboard/harness/sim), in the LockstepPipeline.

Perception is replaced by the simulator's ground-truth masks (sim/truth_masks as perception/objects: real
centroids and class ids, no embeddings), so the association runs the closed-set oracle. The sonar ranges are the
fusion's, picked from simulated pings (surface returns, multipath and wrong picks included). The DVL is made
noisier than the run-1 default (4 cm/s, 3 lock losses a minute) so dead reckoning drifts enough for landmarks to
matter; with the default 6 mm/s DVL the EKF alone is at ~5 cm APE and the landmark ranges cannot improve it.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from onboard.bus.recording import RecordingReader
from onboard.mapping.correction import CorrectionComponent
from onboard.mapping.mapper import Mapper
from onboard.harness.synthetic.mapping import ape_rmse
from onboard.runtime import LockstepPipeline

offline = pytest.importorskip(
    "onboard.harness.sim.offline", reason="the simulator (onboard/harness/sim) is not available"
)
scenario_mod = pytest.importorskip("onboard.harness.sim.scenario")
ekf_mod = pytest.importorskip("onboard.nav.ekf")
fusion_mod = pytest.importorskip("onboard.nav.fusion")

STREAMS = [
    "autopilot/imu",
    "autopilot/attitude",
    "autopilot/pressure",
    "dvl/velocity",
    "sonar/ping",
    "sim/truth_masks",
    "sim/truth_pose",
]


class TruthMasksAsObjects:
    """Ground-truth masks standing in for perception (no embeddings: use the oracle association)."""

    name = "truth_perception"
    inputs = ("sim/truth_masks",)

    def handle(self, stream: str, msg):
        return [("perception/objects", msg)]


@pytest.mark.slow(seconds=40)
def test_simulated_two_lap_dive_through_ekf_fusion_and_mapper(tmp_path):
    sc = scenario_mod.load_scenario(
        str(Path(__file__).with_name("pool_dive.toml")),
        [
            "camera.rate_hz=2",
            "sonar.rate_hz=5",
            "trajectory.speed_mps=0.5",
            "dvl.sigma_mps=0.04",
            "dvl.dropout_rate_per_min=3",
        ],
    )
    path = tmp_path / "pool_dive.mcap"
    offline.write_recording(sc, path)
    cfg = sc.oasis_config()
    cfg.association = dataclasses.replace(cfg.association, method="oracle")
    ekf, fusion, mapper = ekf_mod.EkfComponent(cfg), fusion_mod.FusionComponent(cfg), Mapper(cfg)
    correction = CorrectionComponent(cfg)
    got: dict[str, list] = {
        "nav/odometry": [],
        "nav/map_estimate": [],
        "nav/corrected": [],
        "sim/truth_pose": [],
        "perception/measurements": [],
        "map/landmarks": [],
        "nav/correction_status": [],
    }

    def tap(stream: str, stamp: int, msg) -> None:
        if stream in got:
            got[stream].append((stamp, msg))

    pipe = LockstepPipeline([ekf, TruthMasksAsObjects(), fusion, mapper, correction], tick_hz=10)
    pipe.taps.append(tap)
    with RecordingReader(path) as reader:
        pipe.run(reader.decoded(STREAMS))
    assert all(h.failed == 0 for h in pipe.health.values()), {n: h.last_error for n, h in pipe.health.items()}

    truth_t = np.array([t for t, _ in got["sim/truth_pose"]])
    truth_p = np.array(
        [[m.pose.pose.position.x, m.pose.pose.position.y, m.pose.pose.position.z] for _, m in got["sim/truth_pose"]]
    )

    def truth_at(stamps) -> np.ndarray:
        return np.column_stack([np.interp(stamps, truth_t, truth_p[:, k]) for k in range(3)])

    def ape(stream: str) -> float:
        t = np.array([s for s, _ in got[stream]])
        p = np.array([[m.pose.pose.position.x, m.pose.pose.position.y, m.pose.pose.position.z] for _, m in got[stream]])
        return ape_rmse(p, truth_at(t))

    kt = mapper.keyframe_trajectory()
    smoothed = ape_rmse(np.array([p.translation() for _, p in kt]), truth_at(np.array([t for t, _ in kt])))
    odometry, estimate, corrected = ape("nav/odometry"), ape("nav/map_estimate"), ape("nav/corrected")
    n_meas = sum(len(m.measurements) for _, m in got["perception/measurements"])
    objects = {lm.truth_id for lm in mapper.table.promoted()}
    print(
        f"simulated run1, 2 laps, {sc.run_duration_s():.0f} s: APE (Umeyama SE3) odometry {odometry:.3f} m, "
        f"map estimate {estimate:.3f} m, sent {corrected:.3f} m, smoothed keyframes {smoothed:.3f} m; {n_meas} measurements, "
        f"{len(mapper.table.promoted())} landmarks for {len(objects)} of {len(sc.objects)} objects, "
        f"{mapper.counters['loop_closures']} loop closures"
    )
    assert mapper.counters["loop_closures"] > 0 and mapper.counters["landmark_factors"] > 50
    assert estimate < odometry
    # what is sent follows the map at a bounded rate: on this short dive with a fast-drifting odometry (4 cm/s DVL
    # noise, 0.8 m APE in 107 s) it lags the map (measured: sent 0.84 m, map 0.28 m); it must never be much worse
    # than the odometry (the "never diverges beyond the odometry plus a margin")
    assert corrected < 1.15 * odometry
    resets = got["nav/correction_status"][-1][1].reset_count
    assert resets <= 1, resets
    assert len(got["nav/corrected"]) == len(got["nav/odometry"])  # one sent pose per odometry sample
    assert smoothed < 0.6 * odometry
    assert len(objects) >= len(sc.objects) - 1
    final_map = got["map/landmarks"][-1][1]
    assert len(mapper.keyframes) - 5 <= final_map.keyframe_count <= len(mapper.keyframes)
    assert {lm.id for lm in final_map.landmarks if not lm.tentative} <= set(mapper.table.landmarks)
