"""One simulated dive: world, trajectory, renderers and ground-truth queries, shared by the
offline writer and the live emulators.

Times are seconds since the start of the run (``t_s``); run-clock stamps are
``start_ns + round(t_s * 1e9)``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from onboard.harness.sim.camera import Frame, Renderer
from onboard.harness.sim.scenario import Scenario, sensor_mount_transform
from onboard.harness.sim.sonar import SonarRenderer, SonarSettings, speed_of_sound
from onboard.harness.sim.trajectory import Trajectory
from onboard.harness.sim.world import TruthObject, World
from onboard.bus.masks import mask_stats
from onboard.frames import RigidTransform


@dataclass(frozen=True)
class VisibleObject:
    """Ground truth of one object in one camera frame."""

    id: int
    class_id: int
    class_name: str
    mask: np.ndarray  # (H, W) bool, holes filled
    centroid_u: float
    centroid_v: float
    bbox: tuple[int, int, int, int]  # x, y, w, h
    area: int
    centre_px: tuple[float, float]  # projected true centre (NaN behind the camera)


class Simulation:
    """World + trajectory + sensor renderers of a scenario.

    ``loop=True`` (live simulation) repeats the dive forever: the trajectory glides back to its
    start pose at the end of each repetition and scheduled lighting changes repeat with it.
    """

    def __init__(self, scenario: Scenario, *, loop: bool = False) -> None:
        self.scenario = scenario
        self.loop = loop
        self.world = World(scenario)
        self.traj = Trajectory(scenario, loop=loop)
        self.camera = Renderer(scenario, self.world)
        self.sonar = SonarRenderer(self.world)
        self.body_T_sonar = RigidTransform.from_config(sensor_mount_transform(scenario.sonar.mount))
        self.start_ns = int(round(scenario.start_time_s * 1e9))
        self.duration_s = scenario.run_duration_s()
        self.speed_of_sound = speed_of_sound(
            scenario.water.temperature_c, scenario.water.salinity_ppt, scenario.trajectory.depth_m
        )

    @property
    def objects(self) -> list[TruthObject]:
        return self.world.objects

    def stamp_ns(self, t_s: float) -> int:
        return self.start_ns + int(round(t_s * 1e9))

    # --- camera ---------------------------------------------------------------------------------

    def scene_time(self, t_s: float) -> float:
        """Time within the current repetition of the dive (``t_s`` itself unless looping)."""
        return t_s % self.traj.period_s if self.loop else t_s

    def render_frame(self, t_s: float, frame_index: int) -> Frame:
        p, R = self.traj.at(t_s)
        return self.camera.render(p, R, self.scene_time(t_s), frame_index)

    def visible_objects(self, t_s: float, frame: Frame, min_area_px: int = 12) -> list[VisibleObject]:
        """Objects with at least ``min_area_px`` pixels in the frame's ground-truth index map."""
        p, R = self.traj.at(t_s)
        cam, R_wc = self.camera.camera_pose(p, R)
        h, w = frame.ids.shape
        boxes = frame.boxes or {int(k): (0, 0, w, h) for k in np.unique(frame.ids) if k >= 0}
        out = []
        for k in sorted(boxes):
            x0, y0, x1, y1 = boxes[k]
            sub = frame.ids[y0:y1, x0:x1] == k
            cu, cv, bx, by, bw, bh, area = mask_stats(sub)
            if area < min_area_px:
                continue
            mask = np.zeros((h, w), dtype=bool)
            mask[y0:y1, x0:x1] = sub
            obj = self.world.objects[k]
            c_cam = R_wc.T @ (np.asarray(obj.position) - cam)
            uv = self.camera.model.project(c_cam[None, :])[0]
            out.append(
                VisibleObject(
                    obj.id,
                    obj.class_id,
                    obj.class_name,
                    mask,
                    cu + x0,
                    cv + y0,
                    (bx + x0, by + y0, bw, bh),
                    area,
                    (float(uv[0]), float(uv[1])),
                )
            )
        return out

    # --- sonar ----------------------------------------------------------------------------------

    def sonar_settings(self) -> SonarSettings:
        s = self.scenario.sonar
        return SonarSettings(
            model=s.model,
            master_mode=s.frequency_mode,
            range_m=s.range_m,
            range_resolution_m=s.range_resolution_m,
            beams=s.beams,
            gain_percent=s.gain_percent,
            gamma=s.gamma,
            speckle=s.speckle,
            noise_floor=s.noise_floor,
            absorption_db_per_m=s.absorption_db_per_m,
            multipath_gain=s.multipath_gain,
            elevation_samples=s.elevation_samples,
        )

    def sonar_pose(self, t_s: float) -> tuple[np.ndarray, np.ndarray]:
        """(sonar origin in world, world_R_sonar) at time t."""
        p, R = self.traj.at(t_s)
        return p + R @ self.body_T_sonar.t, R @ self.body_T_sonar.R

    def render_ping(self, t_s: float, settings: SonarSettings, rng: np.random.Generator) -> np.ndarray:
        o, R = self.sonar_pose(t_s)
        return self.sonar.render(o, R, settings, rng)
