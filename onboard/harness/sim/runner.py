"""Live simulation: every device emulator driven from one simulated clock.

    runner = SimulationRunner(load_scenario("run3"), Ports(oculus_tcp=0, dvl_tcp=0, camera_http=0), rate=1.0)
    runner.start()
    ... the real drivers connect to runner.oculus.port, runner.dvl.port, runner.camera.url, mavlink ...
    runner.restart("dvl", down_s=2.0)   # forced disconnect for reconnect tests
    runner.stop()

Port 0 binds an ephemeral port (read it back from the emulator after ``start``). Everything binds
to 127.0.0.1 by default. With a ``bus``, ground truth is published live too (sim/truth_pose
50 Hz, sim/truth_objects 0.2 Hz, sim/truth_masks per rendered frame), stamped with the bus clock.

End of the dive: by default the vehicle holds its last pose once the trajectory ends (every
device keeps streaming, as a hovering vehicle's would) and :attr:`SimulationRunner.dive_over`
turns true, so a caller can stop (``oasis sim`` does, with a message). With ``loop=True`` the
dive repeats without end: the vehicle glides back to its start pose during the final dwell and
flies the laps again, every stream continuous (:class:`onboard.harness.sim.trajectory.Trajectory`).

Pre-rendered dive: with ``prerendered=<recording>`` (the scenario's offline recording, see
:mod:`onboard.harness.sim.prerendered`) the camera and the Oculus serve the frames and pings rendered
beforehand instead of rendering them here, so the computer runs the onboard stack, not the renderer;
the navigation sensors (cheap) stay live.

Randomness is seeded per sensor from the scenario seed (IMU, attitude, pressure, DVL by sensor
name; each Oculus ping by its ping number; camera noise by frame number), so a live run is
reproducible up to the sample times the wall clock picks.
"""

from __future__ import annotations

import dataclasses
import logging
import threading
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from onboard.bus import types as msgs
from onboard.harness.sim import messages as sm
from onboard.harness.sim.core import Simulation
from onboard.harness.sim.emulators.a50 import A50Emulator
from onboard.harness.sim.emulators.base import Emulator, SimClock
from onboard.harness.sim.emulators.mjpeg import MjpegCamera
from onboard.harness.sim.emulators.oculus import OculusEmulator
from onboard.harness.sim.prerendered import PrerenderedFeed
from onboard.harness.sim.scenario import Scenario

log = logging.getLogger("oasis.sim")
EMULATORS = ("oculus", "dvl", "mavlink", "camera")


@dataclass
class Ports:
    """Where the emulators listen or send (all loopback by default; 0 = any free port)."""

    host: str = "127.0.0.1"
    oculus_tcp: int = 52100
    oculus_status_host: str = "127.0.0.1"
    oculus_status_port: int = 52102
    dvl_tcp: int = 16171
    camera_http: int = 8080
    mavlink: str = "udpout:127.0.0.1:14770"


class SimulationRunner:
    """Owns the simulated clock and the emulators; start/stop all or one."""

    def __init__(
        self,
        scenario: Scenario,
        ports: Ports | None = None,
        *,
        rate: float = 1.0,
        enable: tuple[str, ...] = EMULATORS,
        bus: Any = None,
        status_period_s: float = 1.0,
        loop: bool = False,
        prerendered: str | Path | None = None,
    ) -> None:
        self.scenario = scenario
        if prerendered is not None and loop:
            raise ValueError("a pre-rendered dive covers one pass: it cannot loop")
        self.feed = PrerenderedFeed(prerendered) if prerendered is not None else None
        self.ports = ports or Ports()
        self.loop = loop
        self.sim = Simulation(scenario, loop=loop)
        self.clock = SimClock(rate)
        self.bus = bus
        self.emulators: dict[str, Emulator] = {}
        p = self.ports
        unknown = set(enable) - set(EMULATORS)
        if unknown:
            raise ValueError(f"unknown emulators {sorted(unknown)}; known: {', '.join(EMULATORS)}")
        if "oculus" in enable:
            self.emulators["oculus"] = OculusEmulator(
                self.sim,
                self.clock,
                host=p.host,
                tcp_port=p.oculus_tcp,
                status_addr=(p.oculus_status_host, p.oculus_status_port),
                status_period_s=status_period_s,
                prerendered=self.feed,
            )
        if "dvl" in enable and scenario.dvl.enabled:
            self.emulators["dvl"] = A50Emulator(self.sim, self.clock, host=p.host, port=p.dvl_tcp)
        if "mavlink" in enable:
            from onboard.harness.sim.emulators.ardusub import ArduSubEmulator  # pymavlink import is heavy

            self.emulators["mavlink"] = ArduSubEmulator(self.sim, self.clock, endpoint=p.mavlink)
        if "camera" in enable:
            self.emulators["camera"] = MjpegCamera(
                self.sim,
                self.clock,
                host=p.host,
                port=p.camera_http,
                on_frame=self._publish_masks if bus is not None else None,
                prerendered=self.feed,
                on_recorded_masks=self._publish_recorded_masks if bus is not None else None,
            )
        self._stop = threading.Event()
        self._truth_thread: threading.Thread | None = None
        self._pubs: dict[str, Any] = {}

    # typed accessors
    @property
    def oculus(self) -> OculusEmulator:
        return self.emulators["oculus"]  # type: ignore[return-value]

    @property
    def dvl(self) -> A50Emulator:
        return self.emulators["dvl"]  # type: ignore[return-value]

    @property
    def mavlink(self) -> Any:
        return self.emulators["mavlink"]

    @property
    def camera(self) -> MjpegCamera:
        return self.emulators["camera"]  # type: ignore[return-value]

    def start(self) -> SimulationRunner:
        if self.feed is not None:
            self.feed.start(self.clock)
        for emu in self.emulators.values():
            emu.start()
        if self.bus is not None:
            for name in ("sim/truth_pose", "sim/truth_objects", "sim/truth_masks"):
                self._pubs[name] = self.bus.publisher(name)
            self._stop.clear()
            self._truth_thread = threading.Thread(target=self._truth_loop, name="sim-truth", daemon=True)
            self._truth_thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        if self._truth_thread is not None:
            self._truth_thread.join(timeout=3.0)
            self._truth_thread = None
        for emu in self.emulators.values():
            emu.stop()
        if self.feed is not None:
            self.feed.stop()
        for pub in self._pubs.values():
            try:
                pub.close()
            except Exception:  # noqa: BLE001
                pass
        self._pubs = {}

    def stop_emulator(self, name: str) -> None:
        self.emulators[name].stop()

    def start_emulator(self, name: str) -> None:
        self.emulators[name].start()

    def restart(self, name: str, down_s: float = 0.0) -> None:
        """Forced disconnect of one emulator: stop it, stay down ``down_s`` wall seconds, start again."""
        self.emulators[name].restart(down_s)

    def __enter__(self) -> SimulationRunner:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    @property
    def dive_s(self) -> float:
        """Simulated length of one dive (the scenario's ``duration_s`` or its trajectory's end)."""
        return self.sim.duration_s

    @property
    def dive_over(self) -> bool:
        """True once the simulated clock has passed the end of the dive (never when looping)."""
        return not self.loop and self.clock.now_s() >= self.dive_s

    def status(self) -> dict[str, Any]:
        """Sim time and each emulator's running flag, error count and counters."""
        import dataclasses

        t = self.clock.now_s()
        out: dict[str, Any] = {"sim_time_s": round(t, 3), "dive_s": round(self.dive_s, 1)}
        if self.loop:
            out["repetition"] = int(t // self.sim.traj.period_s) + 1
        for name, emu in self.emulators.items():
            entry: dict[str, Any] = {"running": emu.running, "errors": emu.errors}
            counters = getattr(emu, "counters", None)
            if dataclasses.is_dataclass(counters):
                entry.update(dataclasses.asdict(counters))
            out[name] = entry
        return out

    # --- ground truth on the bus ---------------------------------------------------------------------

    def _truth_loop(self) -> None:
        period = 1.0 / 50.0
        next_objects = 0.0
        t_next = self.clock.now_s()
        while not self._stop.is_set():
            delay = self.clock.wall_delay(t_next)
            if delay > 0:
                self._stop.wait(min(delay, 0.2))
                continue
            t = self.clock.now_s()
            t_next = max(t_next + period, t)
            st = self.sim.traj.state(np.array([t]))
            stamp = self.bus.clock.now_ns()
            try:
                self._pubs["sim/truth_pose"].put(
                    sm.truth_pose(stamp, st.position[0], st.R[0], st.velocity_body[0], st.omega_body[0])
                )
                if t >= next_objects:
                    next_objects = t + 5.0
                    self._pubs["sim/truth_objects"].put(sm.truth_objects(stamp, self.sim.objects))
            except Exception as exc:  # noqa: BLE001 - never let the truth thread die
                log.warning("truth publish failed: %s", exc)

    def _publish_recorded_masks(self, masks: Any) -> None:
        pub = self._pubs.get("sim/truth_masks")
        if pub is None:
            return
        pub.put(dataclasses.replace(masks, header=msgs.header(self.bus.clock.now_ns(), masks.header.frame_id)))

    def _publish_masks(self, t_s: float, frame: Any) -> None:
        pub = self._pubs.get("sim/truth_masks")
        if pub is None:
            return
        cam = self.sim.camera.model
        visible = self.sim.visible_objects(t_s, frame)
        pub.put(sm.truth_masks(self.bus.clock.now_ns(), cam.width, cam.height, visible))
