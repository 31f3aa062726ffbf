"""Offline generation: a whole simulated dive straight into one MCAP recording.

``write_recording(scenario, "dive.mcap")`` writes the streams the drivers would publish live
(camera/image JPEG + camera/info, sonar/ping, autopilot/imu, autopilot/attitude,
autopilot/pressure, dvl/velocity + dvl/dead_reckoning or nav/fix) in their registry types, plus
ground truth: sim/truth_pose (50 Hz), sim/truth_objects (at start and every 5 s) and
sim/truth_masks (one per camera frame, RLE masks). Ground-truth files ride as MCAP
attachments (``truth_trajectory.tum``, ``truth_objects.json``, ``scenario.toml``) and, with
``truth_files=True``, beside the recording (``<stem>.tum``, ``<stem>.objects.json``).

Messages are written in stamp order; the same scenario and seed give byte-identical messages.
"""

from __future__ import annotations

import heapq
import json
import math
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from onboard.harness.sim import messages as sm
from onboard.harness.sim.camera import encode_jpeg
from onboard.harness.sim.core import Simulation
from onboard.harness.sim.nav_sensors import AttitudeModel, DeadReckoning, DvlModel, FixModel, ImuModel, PressureModel
from onboard.harness.sim.scenario import Scenario, scenario_to_toml
from onboard.harness.sim.trajectory import Trajectory
from onboard.harness.sim.world import World
from onboard.bus.recording import RecordingWriter
from onboard.frames import quat_from_rot, rot_from_rpy_batch

TRUTH_POSE_HZ = 50.0
TRUTH_OBJECTS_PERIOD_S = 5.0
CAMERA_INFO_HZ = 1.0
CHUNK_S = 10.0  # nav streams are generated in chunks of this length


@dataclass
class Summary:
    """What a generation run produced and how fast."""

    scenario: str
    path: str
    duration_s: float
    counts: dict[str, int] = field(default_factory=dict)
    wall_s: float = 0.0
    camera_ms: list[float] = field(default_factory=list)  # wall time per rendered frame
    sonar_ms: list[float] = field(default_factory=list)  # wall time per rendered ping
    camera_cpu_ms: list[float] = field(default_factory=list)  # CPU time (all threads) per rendered frame
    sonar_cpu_ms: list[float] = field(default_factory=list)
    visible_objects: int = 0
    visible_in_sonar_aperture: int = 0
    bytes: int = 0
    cpu_s: float = 0.0
    camera_rate_hz: float = 0.0
    sonar_rate_hz: float = 0.0

    @property
    def sonar_coverage(self) -> float:
        """Fraction of visible (frame, object) pairs whose centre lies inside the sonar's nominal aperture."""
        return self.visible_in_sonar_aperture / self.visible_objects if self.visible_objects else 0.0

    def as_dict(self) -> dict[str, Any]:
        med = lambda xs: float(np.median(xs)) if xs else float("nan")  # noqa: E731
        return {
            "scenario": self.scenario,
            "path": self.path,
            "duration_s": self.duration_s,
            "counts": self.counts,
            "wall_s": self.wall_s,
            "camera_ms_median": med(self.camera_ms),
            "sonar_ms_median": med(self.sonar_ms),
            "camera_cpu_ms_median": med(self.camera_cpu_ms),
            "sonar_cpu_ms_median": med(self.sonar_cpu_ms),
            "sonar_coverage": self.sonar_coverage,
            "bytes": self.bytes,
            "cpu_s": self.cpu_s,
            "camera_rate_hz": self.camera_rate_hz,
            "sonar_rate_hz": self.sonar_rate_hz,
        }


def _times(rate_hz: float, duration_s: float, phase_s: float = 0.0) -> np.ndarray:
    n = int(math.floor((duration_s - phase_s) * rate_hz + 1e-9)) + 1
    return phase_s + np.arange(max(n, 0)) / rate_hz


def _chunks(times: np.ndarray) -> Iterator[np.ndarray]:
    if times.size == 0:
        return
    edges = np.arange(0.0, times[-1] + CHUNK_S, CHUNK_S)
    idx = np.searchsorted(times, edges)
    for a, b in zip(idx[:-1], idx[1:], strict=False):
        if b > a:
            yield times[a:b]
    if idx[-1] < times.size:
        yield times[idx[-1] :]


class _Events:
    """Time-ordered merge of per-stream message generators."""

    def __init__(self) -> None:
        self._heap: list[tuple[int, int, int, Iterator]] = []
        self._order = 0

    def add(self, gen: Iterator[tuple[int, str, Any]], priority: int) -> None:
        try:
            first = next(gen)
        except StopIteration:
            return
        self._order += 1
        heapq.heappush(self._heap, (first[0], priority, self._order, first, gen))  # type: ignore[arg-type]

    def __iter__(self) -> Iterator[tuple[int, str, Any]]:
        while self._heap:
            stamp, prio, order, item, gen = heapq.heappop(self._heap)  # type: ignore[misc]
            yield item
            try:
                nxt = next(gen)
            except StopIteration:
                continue
            heapq.heappush(self._heap, (nxt[0], prio, order, nxt, gen))  # type: ignore[arg-type]


def tum_line(t_s: float, p: np.ndarray, q_wxyz: np.ndarray) -> str:
    """One TUM trajectory line: ``timestamp tx ty tz qx qy qz qw`` (seconds, metres)."""
    w, x, y, z = q_wxyz
    return f"{t_s:.9f} {p[0]:.6f} {p[1]:.6f} {p[2]:.6f} {x:.9f} {y:.9f} {z:.9f} {w:.9f}"


def offline_camera_rate_hz(scenario: Scenario) -> float:
    """Frames per second an offline recording of the scenario carries (``camera.offline_rate_hz`` or ``rate_hz``)."""
    cam = scenario.camera
    return cam.offline_rate_hz if cam.offline_rate_hz > 0 else cam.rate_hz


def nav_generators(
    sc: Scenario, traj: Trajectory, world: World, T: float, stamp: Callable[[float], int]
) -> list[Iterator[tuple[int, str, Any]]]:
    """Message generators of the navigation streams, each ``(stamp_ns, stream, msg)`` in stamp order.

    autopilot/imu, autopilot/attitude, autopilot/pressure, then dvl/velocity + dvl/dead_reckoning
    (``dvl.enabled``) and nav/fix (``fix.enabled``), over ``T`` seconds; ``stamp`` turns run time (s)
    into a run-clock stamp (ns). Needs no renderer, so a nav-only run (:mod:`onboard.harness.eval.navdrift`)
    is cheap.
    """
    # --- autopilot ---------------------------------------------------------------------------------
    imu_model = ImuModel(sc, traj)
    g_var = sc.imu.gyro_noise_rps**2 * sc.imu.rate_hz
    a_var = sc.imu.accel_noise_mps2**2 * sc.imu.rate_hz

    def imu_gen():
        for chunk in _chunks(_times(sc.imu.rate_hz, T, 0.002)):
            smp = imu_model.sample(chunk)
            for i, t in enumerate(chunk):
                s = stamp(float(t))
                yield s, "autopilot/imu", sm.imu(s, smp.gyro[i], smp.accel[i], g_var, a_var)

    att_model = AttitudeModel(sc, traj)

    def att_gen():
        for chunk in _chunks(_times(sc.attitude.rate_hz, T, 0.004)):
            _rpy, Rs = att_model.sample(chunk)
            for i, t in enumerate(chunk):
                s = stamp(float(t))
                yield s, "autopilot/attitude", sm.attitude(s, Rs[i])

    pr_model = PressureModel(sc, traj)

    def pressure_gen():
        for chunk in _chunks(_times(sc.pressure.rate_hz, T, 0.006)):
            pa = pr_model.sample(chunk)
            for i, t in enumerate(chunk):
                s = stamp(float(t))
                yield s, "autopilot/pressure", sm.pressure(s, pa[i], sc.pressure.sigma_pa)

    # --- DVL or fixes ------------------------------------------------------------------------------
    def dvl_gen():
        model = DvlModel(sc, traj, world)
        dr = DeadReckoning()
        dr_period = 1.0 / sc.dvl.position_rate_hz
        next_dr = 0.0
        for chunk in _chunks(_times(sc.dvl.rate_hz, T, 0.009)):
            smp = model.sample(chunk)
            _p, rpy = traj.pose(chunk)
            Rs = rot_from_rpy_batch(rpy[:, 0], rpy[:, 1], rpy[:, 2])
            for i, t in enumerate(chunk):
                s = stamp(float(t))
                yield (
                    s,
                    "dvl/velocity",
                    sm.dvl_velocity(
                        s,
                        smp.velocity_body[i],
                        bool(smp.valid[i]),
                        float(smp.fom[i]),
                        float(smp.altitude[i]),
                        float(smp.sigma[i]),
                    ),
                )
                pos, att = dr.update(float(t), smp.velocity_dvl[i], bool(smp.valid[i]), Rs[i] @ model.body_T_dvl.R)
                if t + 1e-9 >= next_dr:
                    next_dr += dr_period
                    q = quat_from_rot(rot_from_rpy_batch(att[0:1], att[1:2], att[2:3])[0])
                    std = 0.01 + 0.002 * float(t)
                    yield (
                        s,
                        "dvl/dead_reckoning",
                        sm.pose_cov(s, "dvl_odom", pos, q, np.array([std, std, std]) ** 2, 1e-4),
                    )

    def fix_gen():
        model = FixModel(sc, traj)
        for chunk in _chunks(_times(sc.fix.rate_hz, T, 0.5)):
            pos, present = model.sample(chunk)
            for i, t in enumerate(chunk):
                if not present[i]:
                    continue
                s = stamp(float(t))
                var = np.array([sc.fix.sigma_m, sc.fix.sigma_m, sc.fix.sigma_z_m]) ** 2
                yield s, "nav/fix", sm.pose_cov(s, "world", pos[i], np.array([1.0, 0, 0, 0]), var, None)

    gens: list[Iterator[tuple[int, str, Any]]] = [imu_gen(), att_gen(), pressure_gen()]
    if sc.dvl.enabled:
        gens.append(dvl_gen())
    if sc.fix.enabled:
        gens.append(fix_gen())
    return gens


def write_recording(
    scenario: Scenario,
    out_path: str | Path,
    *,
    progress: Callable[[float, float], None] | None = None,
    truth_files: bool = False,
    vehicle: str = "bluerov2",
    camera_rate_hz: float | None = None,
    sonar_rate_hz: float | None = None,
) -> Summary:
    """Generate a scenario into an MCAP file; returns a :class:`Summary` (counts, timings, coverage).

    ``camera_rate_hz`` / ``sonar_rate_hz`` override the scenario's offline frame and ping rates
    (camera: ``camera.offline_rate_hz``, else ``camera.rate_hz``; sonar: ``sonar.rate_hz``).
    Frames are rendered only at the rate they are written.
    """
    t_wall0 = time.perf_counter()
    t_cpu0 = time.process_time()
    sim = Simulation(scenario)
    sc = scenario
    T = sim.duration_s
    out_path = Path(out_path)
    summary = Summary(scenario=sc.name, path=str(out_path), duration_s=T)
    stamp = sim.stamp_ns
    events = _Events()

    # --- camera + ground-truth masks -----------------------------------------------------------
    cam_rate = float(camera_rate_hz) if camera_rate_hz else offline_camera_rate_hz(sc)
    ping_rate = float(sonar_rate_hz) if sonar_rate_hz else sc.sonar.rate_hz
    summary.camera_rate_hz, summary.sonar_rate_hz = cam_rate, ping_rate
    cam_times = _times(cam_rate, T, 0.0)
    cam_model = sim.camera.model
    h_ap, v_ap = (math.radians(a) / 2 for a in sim.sonar_settings().mode[:2])

    def camera_gen() -> Iterator[tuple[int, str, Any]]:
        for k, t in enumerate(cam_times):
            t0, c0 = time.perf_counter(), time.process_time()
            frame = sim.render_frame(float(t), k)
            summary.camera_ms.append((time.perf_counter() - t0) * 1e3)
            summary.camera_cpu_ms.append((time.process_time() - c0) * 1e3)
            jpeg = encode_jpeg(frame.bgr, sc.camera.jpeg_quality)
            visible = sim.visible_objects(float(t), frame)
            o_s, R_ws = sim.sonar_pose(float(t))
            for v in visible:
                d = R_ws.T @ (np.asarray(sim.objects[v.id].position) - o_s)
                summary.visible_objects += 1
                if abs(math.atan2(d[1], d[0])) <= h_ap and abs(math.atan2(d[2], math.hypot(d[0], d[1]))) <= v_ap:
                    summary.visible_in_sonar_aperture += 1
            s = stamp(float(t))
            yield s, "camera/image", sm.compressed_image(s, jpeg)
            yield s, "sim/truth_masks", sm.truth_masks(s, cam_model.width, cam_model.height, visible)
            if progress is not None:
                progress(float(t), T)

    def camera_info_gen():
        for t in _times(CAMERA_INFO_HZ, T, 0.0):
            s = stamp(float(t))
            yield s, "camera/info", sm.camera_info(s, cam_model)

    # --- sonar -----------------------------------------------------------------------------------
    settings = sim.sonar_settings()
    bearings = sim.sonar.bearings_rad(settings)

    def sonar_gen():
        for k, t in enumerate(_times(ping_rate, T, 0.013)):
            rng = np.random.default_rng([sc.seed, 911, k])
            t0, c0 = time.perf_counter(), time.process_time()
            inten = sim.render_ping(float(t), settings, rng)
            img = sim.sonar.quantise(inten, settings, sc.sonar.bits)
            summary.sonar_ms.append((time.perf_counter() - t0) * 1e3)
            summary.sonar_cpu_ms.append((time.process_time() - c0) * 1e3)
            s = stamp(float(t))
            yield (
                s,
                "sonar/ping",
                sm.sonar_ping(
                    s,
                    settings,
                    img,
                    bearings,
                    ping_id=k + 1,
                    device_id=sc.sonar.device_id,
                    speed_of_sound_mps=sim.speed_of_sound,
                ),
            )

    # --- ground truth ----------------------------------------------------------------------------
    tum_lines: list[str] = []

    def truth_gen():
        for chunk in _chunks(_times(TRUTH_POSE_HZ, T, 0.0)):
            st = sim.traj.state(chunk)
            vb = st.velocity_body
            for i, t in enumerate(chunk):
                s = stamp(float(t))
                tum_lines.append(tum_line(s * 1e-9, st.position[i], quat_from_rot(st.R[i])))
                yield s, "sim/truth_pose", sm.truth_pose(s, st.position[i], st.R[i], vb[i], st.omega_body[i])

    def truth_objects_gen():
        for t in _times(1.0 / TRUTH_OBJECTS_PERIOD_S, T, 0.0):
            s = stamp(float(t))
            yield s, "sim/truth_objects", sm.truth_objects(s, sim.objects)

    gens: list[Iterator] = [
        truth_objects_gen(),
        camera_info_gen(),
        truth_gen(),
        *nav_generators(sc, sim.traj, sim.world, T, stamp),
        sonar_gen(),
        camera_gen(),
    ]
    for prio, g in enumerate(gens):
        events.add(g, prio)

    meta = {
        "sim": {
            "scenario": sc.name,
            "description": sc.description,
            "seed": str(sc.seed),
            "duration_s": f"{T:.3f}",
            "start_ns": str(sim.start_ns),
        }
    }
    writer = RecordingWriter(out_path, vehicle=vehicle, metadata=meta)
    try:
        for s, stream_name, msg in events:
            writer.write(stream_name, msg, s)
            summary.counts[stream_name] = summary.counts.get(stream_name, 0) + 1
        objects_json = objects_document(sim)
        writer.add_attachment(
            "truth_trajectory.tum", ("\n".join(tum_lines) + "\n").encode(), "text/plain", sim.start_ns
        )
        writer.add_attachment("truth_objects.json", objects_json.encode(), "application/json", sim.start_ns)
        writer.add_attachment("scenario.toml", scenario_to_toml(sc).encode(), "application/toml", sim.start_ns)
        summary.bytes = writer.bytes
    finally:
        writer.close()
    if truth_files:
        stem = out_path.with_suffix("")
        Path(f"{stem}.tum").write_text("\n".join(tum_lines) + "\n")
        Path(f"{stem}.objects.json").write_text(objects_json)
    summary.wall_s = time.perf_counter() - t_wall0
    summary.cpu_s = time.process_time() - t_cpu0
    return summary


def objects_document(sim: Simulation) -> str:
    """Ground-truth objects as JSON (world NED, metres, radians)."""
    sc = sim.scenario
    doc = {
        "scenario": sc.name,
        "frame": "world (local NED, origin at the pool centre on the surface)",
        "pool": {
            "shape": sc.pool.shape,
            "length_m": sc.pool.length_m,
            "width_m": sc.pool.width_m,
            "diameter_m": sc.pool.diameter_m,
            "depth_m": sc.pool.depth_m,
        },
        "objects": [o.as_dict() for o in sim.objects],
    }
    return json.dumps(doc, indent=2, sort_keys=True) + "\n"
