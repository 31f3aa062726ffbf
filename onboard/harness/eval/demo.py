"""``oasis demo``: one built-in dive end to end on the live path, then its scores and figures.

    simulator emulators (Oculus TCP/UDP, A50 TCP JSON, ArduSub MAVLink UDP, MJPEG HTTP camera)
      -> the real drivers -> Zenoh -> perception -> fusion -> EKF -> mapper
      -> MAVLink position output -> the emulated autopilot

The onboard stack runs under the supervisor (``oasis run``, one worker process per unit, as on
the vehicle; ``--in-process`` runs it in one process), configured for the dive by
``Scenario.oasis_config()`` plus the emulators' loopback ports. This process hosts the simulator
(which also publishes the ground truth on the bus) and a bus client that collects
``nav/odometry``, ``nav/corrected``, ``map/landmarks`` and ``health/*`` for the live status line
and the final scores. Nothing here is replayed: frames the perception cannot keep up with are
dropped exactly as they would be on the vehicle (see the health counters in the report).
"""

from __future__ import annotations

import math
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from drivers.oculus.protocol import PING_RATE_HZ
from drivers.record.recorder import Recorder
from onboard import config as cfgmod
from onboard.bus import Bus
from onboard.config import (
    OasisConfig,
    PerceptionConfig,
    ZenohConfig,
    apply_overrides,
    asdict,
    from_dict,
    to_toml,
)
from onboard.harness.eval import dataset, report
from onboard.harness.eval.collect import SCORED_STREAMS, Collector, LandmarkArrays
from onboard.harness.eval.dataset import lap_indices
from onboard.harness.eval.metrics import Trajectory, umeyama_se3
from onboard.harness.eval.score import MethodScore, correction_events, score_method, trajectory_errors
from onboard.runtime import health_name
from onboard.service import registry

# longest perception latency (s) the demo's fusion pairing and supervisor tolerate on a shared 2-core computer
DEMO_MAX_LATENCY_S = 15.0
# The demo renders the dive, serves it over the wire protocols and runs the whole stack on one computer
# (CI: 2 cores). Perception costs ~1.1 CPU-s per frame, the camera renderer ~0.19 CPU-s per frame and the
# sonar renderer ~24 ms per ping (`oasis bench sim`), so at the vehicle defaults (2 Hz frames, 15 Hz pings)
# the demand is above 3 cores: perception then fell to ~0.5 Hz with 2 s latency and the emulators starved.
# At 1 Hz frames (what the CI evaluation uses) and 10 Hz pings it fits.
DEMO_CAMERA_HZ = 1.0  # frames per second the camera emulator serves and perception processes
DEMO_PING_RATE = 0  # Oculus ping rate code 0: normal, 10 Hz (a frame always has a ping within 0.05 s)
SHOWN_UNITS = (
    "driver_oculus",
    "driver_dvl",
    "driver_camera",
    "driver_ardusub",
    "perception",
    "fusion",
    "ekf",
    "mapper",
    "correction",
    "autopilot_output",
)


@dataclass
class DemoOptions:
    scenario: str = "run3"
    scenario_overrides: list[str] = field(default_factory=list)
    duration_s: float | None = None
    rate: float = 1.0
    out: Path = Path("out/demo")
    in_process: bool = False
    config_file: str | None = None
    config_overrides: list[str] = field(default_factory=list)
    startup_timeout_s: float = 120.0
    figures: bool = True
    verbose: int = 0
    record: Path | None = None  # record the whole bus to this MCAP (replay it with oasis replay --lockstep)
    prerendered: bool = True  # stream the dive rendered beforehand (see prerendered_dive) instead of rendering live
    cache: Path = Path("out/cache")  # where the pre-rendered dive is kept (the evaluation's recordings cache)


def _free_port(kind: int = socket.SOCK_STREAM) -> int:
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@dataclass
class DemoPorts:
    router: int
    oculus_tcp: int
    oculus_status: int
    dvl_tcp: int
    camera_http: int
    mavlink_udp: int

    @staticmethod
    def allocate() -> DemoPorts:
        return DemoPorts(
            _free_port(),
            _free_port(),
            _free_port(socket.SOCK_DGRAM),
            _free_port(),
            _free_port(),
            _free_port(socket.SOCK_DGRAM),
        )


def demo_config(scenario: Any, ports: DemoPorts, opts: DemoOptions) -> OasisConfig:
    """The onboard configuration of the demo: the scenario's sensors, the emulators' loopback ports."""
    base = cfgmod.load(opts.config_file) if opts.config_file else OasisConfig()
    cfg = scenario.oasis_config(base)
    overrides = [
        f'zenoh.listen=["tcp/127.0.0.1:{ports.router}"]',
        "zenoh.connect=[]",
        "zenoh.multicast_scouting=false",
        'sonar.address="127.0.0.1"',
        f"sonar.tcp_port={ports.oculus_tcp}",
        f"sonar.status_port={ports.oculus_status}",
        'dvl.address="127.0.0.1"',
        f"dvl.port={ports.dvl_tcp}",
        f'camera.source="http://127.0.0.1:{ports.camera_http}/stream.mjpg"',
        f'autopilot.endpoint="udpin:127.0.0.1:{ports.mavlink_udp}"',
        f'run.state_dir="{(opts.out / "state").resolve()}"',  # the dive's checkpoints beside its results
    ]
    overrides += demo_rate_overrides(scenario, opts)
    user = list(opts.config_overrides)
    data = apply_overrides(asdict(cfg), overrides + user)
    # The demo runs simulator, renderer and the whole stack on one (often 2-core) computer, so perception
    # can take several seconds per frame: keep the sonar pings of that whole window for the fusion's pairing
    # (its default covers the ~1 s latency of the vehicle's computer), and let a unit stall that long on one
    # frame before the supervisor restarts it. These follow from the settings above; the user's still win.
    ping_hz = PING_RATE_HZ.get(int(data["sonar"]["ping_rate"]), 0.0)  # standby: no pings
    derived = [
        f"fusion.ping_buffer_size={max(int(data['fusion']['ping_buffer_size']), math.ceil(ping_hz * DEMO_MAX_LATENCY_S))}",
        f"run.health_timeout_s={max(float(data['run']['health_timeout_s']), DEMO_MAX_LATENCY_S)}",
    ]
    derived += [
        f"{key}.reconnect_max_s=1.0" for key in ("sonar", "dvl") if "reconnect_max_s" in data.get(key, {})
    ]  # the emulators come up after the drivers
    data = apply_overrides(data, derived + user)
    return from_dict(data)


class LiveStatus:
    """One status line a second on stderr: sim time, units' health, map size, drift, MAVLink output."""

    def __init__(self, collector: Collector, runner: Any, end_s: float, stream: Any = None) -> None:
        self.col = collector
        self.runner = runner
        self.end_s = end_s
        self.stream = stream or sys.stderr
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)())

    def line(self) -> str:
        t = self.runner.clock.now_s()
        parts = [f"t {t:6.1f}/{self.end_s:.0f} s"]
        health = dict(self.col.health)
        states = []
        for name in SHOWN_UNITS:
            h = health.get(name)
            if h is None:
                continue
            flag = health_name(h.state)
            states.append(name.replace("driver_", "") + ("" if flag == "OK" else f":{flag}"))
        parts.append("units " + " ".join(states) if states else "units (no health yet)")
        lms = self.col.landmarks()
        parts.append(f"map {int((~lms.tentative).sum())}+{int(lms.tentative.sum())} landmarks")
        drift = self.drift_m()
        if drift is not None:
            parts.append(f"err odom {drift[0]:.2f} m corrected {drift[1]:.2f} m")
        mav = self.runner.emulators.get("mavlink")
        if mav is not None:
            got = sum(
                mav.accepted[k] for k in ("VISION_POSITION_ESTIMATE", "ODOMETRY", "GLOBAL_VISION_POSITION_ESTIMATE")
            )
            parts.append(f"ArduSub got {got} positions")
        return " | ".join(parts)

    def drift_m(self) -> tuple[float, float] | None:
        """Newest horizontal error of odometry and corrected pose, origin-aligned (first poses coincide)."""
        truth = self.col.trajectory("sim/truth_pose")
        odo = self.col.trajectory("nav/odometry")
        cor = self.col.trajectory("nav/corrected")
        if len(truth) < 2 or len(odo) < 2:
            return None
        offset = _interp(truth, odo.stamps_ns[0]) - odo.positions[0]
        e_o = float(np.linalg.norm((_interp(truth, odo.stamps_ns[-1]) - odo.positions[-1] - offset)[:2]))
        e_c = e_o
        if len(cor) >= 1:
            e_c = float(np.linalg.norm((_interp(truth, cor.stamps_ns[-1]) - cor.positions[-1] - offset)[:2]))
        return e_o, e_c

    def show(self) -> None:
        text = "[demo] " + self.line()
        if self.tty:
            self.stream.write("\r" + text[:240] + "\x1b[K")
        else:
            self.stream.write(text + "\n")
        self.stream.flush()


def _interp(traj: Trajectory, stamp_ns: int) -> np.ndarray:
    t = traj.stamps_ns.astype(np.float64)
    return np.array([np.interp(float(stamp_ns), t, traj.positions[:, k]) for k in range(3)])


class AutopilotLog:
    """Positions the emulated ArduSub accepted, with the ground truth at their arrival (sim time)."""

    def __init__(self, runner: Any) -> None:
        self.runner = runner
        self.seen: set[float] = set()
        self.rows: list[tuple[float, np.ndarray, np.ndarray]] = []  # sim t, received NED, truth NED

    def poll(self) -> None:
        mav = self.runner.emulators.get("mavlink")
        if mav is None:
            return
        for rec in mav.received():
            if rec.type not in ("VISION_POSITION_ESTIMATE", "ODOMETRY") or rec.wall_time in self.seen:
                continue
            self.seen.add(rec.wall_time)
            f = rec.fields
            p = np.array([f.get("x", np.nan), f.get("y", np.nan), f.get("z", np.nan)], dtype=float)
            truth, _ = self.runner.sim.traj.at(rec.sim_time_s)
            self.rows.append((rec.sim_time_s, p, np.asarray(truth, dtype=float)))

    def ape(self) -> dict | None:
        rows = [r for r in sorted(self.rows, key=lambda r: r[0]) if np.all(np.isfinite(r[1]))]
        if len(rows) < 3:
            return None
        est = np.array([r[1] for r in rows])
        ref = np.array([r[2] for r in rows])
        try:
            al = umeyama_se3(est, ref)
        except ValueError:
            return None
        err = np.linalg.norm(al.apply(est) - ref, axis=1)
        return {"messages": len(rows), "ape_rmse_m": float(np.sqrt(np.mean(err**2))), "max_m": float(err.max())}


def _wait_port(port: int, timeout_s: float, proc: subprocess.Popen | None) -> bool:
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        if proc is not None and proc.poll() is not None:
            return False
        try:
            with socket.create_connection(("127.0.0.1", port), timeout=0.5):
                return True
        except OSError:
            time.sleep(0.2)
    return False


def _missing_units(cfg: OasisConfig) -> dict[str, str]:
    try:
        return registry.plan(cfg).missing()
    except registry.UnitError as exc:
        return {"plan": str(exc)}


def demo_scenario_overrides(opts: DemoOptions) -> list[str]:
    """Scenario overrides of the demo: the camera emulator serves frames at the perception's rate
    (``DEMO_CAMERA_HZ``) unless the user sets ``camera.rate_hz``: perception keeps only the newest frame,
    so rendering more only takes CPU from it on a small computer. Then ``--duration``."""
    overrides = list(opts.scenario_overrides)
    if opts.prerendered:
        overrides[:0] = prerendered_scenario_overrides(overrides)
    elif not any(o.split("=", 1)[0].strip() == "camera.rate_hz" for o in overrides):
        overrides.insert(0, f"camera.rate_hz={DEMO_CAMERA_HZ:g}")
    if opts.duration_s:
        overrides.append(f"duration_s={opts.duration_s}")
    return overrides


def stack_command(cfg_path: Path, opts: DemoOptions) -> list[str]:
    """The command that starts the onboard stack (``oasis run``) on the demo's configuration."""
    cmd = [sys.executable, "-m", "onboard.cli.main", "run", "--config", str(cfg_path)]
    if opts.in_process:
        cmd.append("--in-process")
    return cmd + ["-v"] * opts.verbose


class DemoFailed(RuntimeError):
    """The demo cannot go on; the message says why and where to look."""


def _raise_on_sigterm(signum: int, frame: Any) -> None:
    raise SystemExit(128 + signum)


def run_demo(opts: DemoOptions, log: Any = None) -> int:
    """Run the demo; 0 = scored, 1 = the pipeline failed or produced nothing, 2 = could not start.

    The onboard stack runs in its own process group and is always stopped on the way out (also on
    Ctrl-C, which ends the dive early and still scores it, and on SIGTERM)."""
    log = log or (lambda s: print(s, file=sys.stderr, flush=True))
    try:
        from onboard.harness.sim.runner import Ports, SimulationRunner  # as in dataset._sim: a clear DemoFailed
        from onboard.harness.sim.scenario import load_scenario
    except ImportError as exc:
        log(f"[demo] FAILED: the simulator is not available: {exc}")
        return 2
    overrides = demo_scenario_overrides(opts)
    try:
        scenario = load_scenario(opts.scenario, overrides)
    except Exception as exc:  # noqa: BLE001 - unknown run, bad file or override: say so
        log(f"[demo] FAILED: cannot load the scenario {opts.scenario!r}: {exc}")
        return 2
    end_s = scenario.run_duration_s()
    ports = DemoPorts.allocate()
    cfg = demo_config(scenario, ports, opts)
    missing = _missing_units(cfg)
    if missing:
        log("[demo] FAILED: cannot run the live pipeline, these units are missing:")
        for name, why in missing.items():
            log(f"[demo]   - {name}: {why}")
        return 2
    opts.out.mkdir(parents=True, exist_ok=True)
    cfg_path = opts.out / "oasis-demo.toml"
    cfg_path.write_text(to_toml(cfg), encoding="utf-8")
    stack_log_path = opts.out / "stack.log"
    cmd = stack_command(cfg_path, opts)
    log(f"[demo] {scenario.name}: {scenario.description}")
    try:
        recording = prerendered_dive(opts, overrides, log)
    except Exception as exc:  # noqa: BLE001 - the simulator failed to render: say so, start nothing
        log(f"[demo] FAILED: rendering the dive: {exc.__class__.__name__}: {exc}")
        return 2
    log(f"[demo] starting the onboard stack: {' '.join(cmd[2:])} (log: {stack_log_path})")
    # every demo run is a dive of its own: never continue the previous run's state (onboard/state.py)
    env = dict(os.environ, PYTHONUNBUFFERED="1", OASIS_NEW_DIVE="1")
    for key in ("OASIS_DIVE_ID", "OASIS_EPOCH_OFFSET_NS"):
        env.pop(key, None)
    env.pop("NOTIFY_SOCKET", None)
    old_term = (
        signal.signal(signal.SIGTERM, _raise_on_sigterm)
        if threading.current_thread() is threading.main_thread()
        else None
    )
    stack_log = open(stack_log_path, "w", encoding="utf-8")
    proc = subprocess.Popen(cmd, stdout=stack_log, stderr=subprocess.STDOUT, env=env, start_new_session=True)
    runner = bus = recorder = None
    col = Collector()
    t_wall0 = time.monotonic()
    try:
        if not _wait_port(ports.router, opts.startup_timeout_s, proc):
            code = proc.poll()
            why = (
                f"exited with code {code}"
                if code is not None
                else f"did not open its bus in {opts.startup_timeout_s:g} s"
            )
            raise DemoFailed(f"the onboard stack {why}; see {stack_log_path}{_log_tail(stack_log_path)}")

        bus = Bus.open(
            cfg,
            zenoh_cfg=ZenohConfig(
                mode="client",
                listen=[],
                connect=[f"tcp/127.0.0.1:{ports.router}"],
                multicast_scouting=False,
                gossip_scouting=False,
                shared_memory=False,
            ),
        )
        for name in (
            "nav/odometry",
            "nav/corrected",
            "map/landmarks",
            "sim/truth_pose",
            "sim/truth_objects",
            *INTEGRITY_STREAMS,
        ):
            bus.subscribe(name, (lambda n: lambda msg: col.on(n, msg))(name))
        recorder = start_recording(bus, opts, log)
        bus.subscribe("health/{component}", lambda msg: col.on(f"health/{msg.component}", msg), component="*")
        want = set(cfg.run.components) | {f"driver_{d}" for d in cfg.run.drivers}
        log(f"[demo] waiting for {len(want)} units to report health ...")
        end_wait = time.monotonic() + opts.startup_timeout_s
        while time.monotonic() < end_wait and not want.issubset(col.health) and proc.poll() is None:
            time.sleep(0.5)
        if proc.poll() is not None:
            raise DemoFailed(
                f"the onboard stack exited ({proc.returncode}) while starting; see {stack_log_path}"
                f"{_log_tail(stack_log_path)}"
            )
        if not want.issubset(col.health):
            log(f"[demo] still no health from: {', '.join(sorted(want - set(col.health)))} (continuing)")
        sim_ports = Ports(
            host="127.0.0.1",
            oculus_tcp=ports.oculus_tcp,
            oculus_status_host="127.0.0.1",
            oculus_status_port=ports.oculus_status,
            dvl_tcp=ports.dvl_tcp,
            camera_http=ports.camera_http,
            mavlink=f"udpout:127.0.0.1:{ports.mavlink_udp}",
        )
        baseline = {name: (int(h.processed), int(h.dropped), int(h.failed)) for name, h in col.health.items()}
        runner = SimulationRunner(scenario, sim_ports, rate=opts.rate, bus=bus, prerendered=recording)
        runner.start()
        log(f"[demo] dive started: {end_s:.0f} s simulated at x{opts.rate:g} (Ctrl-C ends it early)")
        status = LiveStatus(col, runner, end_s)
        ap = AutopilotLog(runner)
        stop = threading.Event()
        old = signal.signal(signal.SIGINT, lambda *_: stop.set())
        try:
            while not stop.wait(1.0):
                status.show()
                ap.poll()
                if runner.clock.now_s() >= end_s + 2.0 or proc.poll() is not None:
                    break
        finally:
            signal.signal(signal.SIGINT, old)
        if status.tty:
            sys.stderr.write("\n")
        ap.poll()
        if proc.poll() is not None:
            log(f"[demo] WARNING the onboard stack exited early ({proc.returncode}); see {stack_log_path}")
        wall = time.monotonic() - t_wall0
        offered = offered_line(runner, col, baseline)
        log("[demo] " + offered)
        return _finish(opts, scenario, cfg, col, ap, wall, log, baseline, offered)
    except DemoFailed as exc:
        log(f"[demo] FAILED: {exc}")
        return 2
    except Exception as exc:  # noqa: BLE001 - one clear line (the traceback with -v), then clean up
        log(f"[demo] FAILED: {exc.__class__.__name__}: {exc} (stack log: {stack_log_path})")
        if opts.verbose:
            import traceback

            traceback.print_exc()
        return 1
    finally:
        if runner is not None:
            try:
                runner.stop()
            except Exception as exc:  # noqa: BLE001 - keep cleaning up
                log(f"[demo] WARNING stopping the simulator: {exc}")
        _stop_process(proc)
        stop_recording(recorder, log)
        if bus is not None:
            try:
                bus.close()
            except Exception:  # noqa: BLE001
                pass
        stack_log.close()
        if old_term is not None:
            signal.signal(signal.SIGTERM, old_term)


def demo_rate_overrides(scenario: Any, opts: DemoOptions) -> list[str]:
    """Perception and sonar rates of the demo. Pre-rendered (the default): the vehicle's own, i.e.
    ``perception.rate_hz`` as configured (2 Hz by default) and the Oculus ping rate code nearest the
    scenario's ping rate (the rate the pings were rendered at). Rendering live: ``DEMO_CAMERA_HZ`` and
    ``DEMO_PING_RATE``, which leave the renderers room on a 2-core computer."""
    if not opts.prerendered:
        return [f"perception.rate_hz={DEMO_CAMERA_HZ:g}", f"sonar.ping_rate={DEMO_PING_RATE}"]
    code = min(PING_RATE_HZ, key=lambda c: abs(PING_RATE_HZ[c] - float(scenario.sonar.rate_hz)))
    return [f"sonar.ping_rate={code}"]


def prerendered_scenario_overrides(user: list[str]) -> list[str]:
    """The recording carries frames at the perception's default rate (``camera.offline_rate_hz``; the
    built-in runs already say 2 Hz, so the evaluation's cached recordings serve the demo too), unless the
    user sets that key: every frame offered is then one the perception is meant to process."""
    if any(o.split("=", 1)[0].strip() == "camera.offline_rate_hz" for o in user):
        return []
    return [f"camera.offline_rate_hz={PerceptionConfig().rate_hz:g}"]


def prerendered_dive(opts: DemoOptions, scenario_overrides: list[str], log: Any) -> Path | None:
    """The dive's offline recording (camera frames, sonar pings, ground truth) that the emulators stream,
    rendered on the first run and cached like the evaluation's recordings (``opts.cache``, keyed by the
    scenario and the simulator's code), so the computer runs the onboard stack and not the renderer.
    None with ``prerendered`` off (the emulators render live)."""
    if not opts.prerendered:
        log("[demo] rendering live in the emulators (--live-render): the renderer shares the CPU with the stack")
        return None
    scenario_mod, _offline = dataset._sim()
    sc = scenario_mod.load_scenario(opts.scenario, scenario_overrides or None)
    stem = Path(opts.scenario).stem if opts.scenario.endswith(".toml") else opts.scenario
    cached = opts.cache / f"{stem}-{dataset.scenario_key(sc)}.mcap"
    if cached.is_file():
        log(f"[demo] streaming the pre-rendered dive {cached} (camera frames and sonar pings rendered beforehand)")
    else:
        log(
            f"[demo] first run of this dive: rendering it once into {cached} (camera frames and sonar pings; later "
            f"runs reuse it while the scenario and the simulator are unchanged). This takes a while ..."
        )
    dive = dataset.load_dive(
        opts.scenario,
        opts.cache,
        overrides=scenario_overrides,
        progress=True,
        log=lambda line: log(line.replace("[eval]", "[demo]")),
    )
    if dive.generated_s:
        log(f"[demo] rendered in {dive.generated_s:.0f} s")
    return dive.recording


def offered_line(runner: Any, col: Collector, baseline: dict[str, tuple[int, int, int]]) -> str:
    """Frames the camera offered vs frames the perception processed, and the pings' origin."""
    cam = runner.emulators.get("camera")
    offered = int(getattr(cam, "frames_rendered", 0)) if cam is not None else 0
    h = col.health.get("perception")
    perceived = max(0, int(h.processed) - baseline.get("perception", (0, 0, 0))[0]) if h is not None else 0
    share = f" ({100.0 * perceived / offered:.0f} %)" if offered else ""
    line = f"Camera frames offered {offered}, perceived {perceived}{share}"
    oc = runner.emulators.get("oculus")
    if oc is not None:
        line += (
            f"; sonar pings pre-rendered {oc.counters.pings_prerendered}, "
            f"rendered live {oc.counters.pings_rendered_live}"
        )
    return line + "."


# what the navigation-integrity scores read besides nav/odometry and nav/corrected (issue 11)
INTEGRITY_STREAMS = ("nav/map_estimate", "nav/correction_status")


def start_recording(bus: Any, opts: DemoOptions, log: Any) -> Any:
    """``--record``: every bus stream of the dive to an MCAP, so a live failure can be replayed in lockstep."""
    if opts.record is None:
        return None
    opts.record.parent.mkdir(parents=True, exist_ok=True)
    log(f"[demo] recording the bus to {opts.record} (replay: oasis replay --lockstep {opts.record})")
    return Recorder(bus, opts.record, metadata={"oasis_demo": opts.scenario}).start()


def stop_recording(recorder: Any, log: Any) -> None:
    if recorder is None:
        return
    try:
        recorder.stop()
        log(f"[demo] recorded {recorder.written} messages ({recorder.dropped} dropped) to {recorder.path}")
    except Exception as exc:  # noqa: BLE001 - the scores must not be lost to the recording
        log(f"[demo] WARNING the recording did not close cleanly: {exc}")


def integrity_scores(col: Collector, truth: Trajectory, settings: Any) -> dict:
    """APE / RPE of the odometry, the map's estimate and the sent stream, and the correction's declared resets and
    gate switches (as ``oasis eval`` scores them)."""
    streams = {k: trajectory_errors(truth, col.trajectory(s), settings) for k, s in SCORED_STREAMS.items()}
    dive_s = (truth.stamps_ns[-1] - truth.stamps_ns[0]) * 1e-9 if len(truth) > 1 else 0.0
    return {
        "streams": streams,
        "correction": correction_events(col.correction_statuses, dive_s, settings.gate_flip_flop_s),
    }


def integrity_line(integrity: dict) -> str:
    st, c = integrity["streams"], integrity["correction"]

    def f(key: str, what: str, fmt: str) -> str:
        v = (st.get(key) or {}).get(what)
        return "–" if v is None else fmt.format(v)

    return (
        f"What ArduSub was sent: APE {f('sent', 'ape_rmse_m', '{:.3f}')} m, RPE {f('sent', 'rpe_per_m', '{:.3f}')} "
        f"m/m (odometry {f('odometry', 'ape_rmse_m', '{:.3f}')} m / {f('odometry', 'rpe_per_m', '{:.3f}')}, "
        f"map estimate {f('map', 'ape_rmse_m', '{:.3f}')} m / {f('map', 'rpe_per_m', '{:.3f}')}); "
        f"{c.get('resets', 0)} declared resets, gate in/out {c.get('gate_enters', 0)}/{c.get('gate_leaves', 0)}, "
        f"{c.get('flip_flops', 0)} flip-flops."
    )


def _log_tail(path: Path, lines: int = 8) -> str:
    """The last lines of the stack's log, indented, for a failure message."""
    try:
        tail = path.read_text(encoding="utf-8", errors="replace").splitlines()[-lines:]
    except OSError:
        return ""
    return ("; its last lines:\n" + "\n".join("[demo]   | " + t for t in tail)) if tail else ""


def _group_alive(pgid: int) -> bool:
    try:
        os.killpg(pgid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def _stop_process(proc: subprocess.Popen, timeout_s: float = 15.0) -> None:
    """Stop the onboard stack and every process of its group (the supervisor's workers too, even
    when the supervisor itself has already exited): SIGTERM, then SIGKILL after ``timeout_s``."""
    pgid = proc.pid  # start_new_session=True: the stack leads its own process group
    if _group_alive(pgid):
        try:
            os.killpg(pgid, signal.SIGTERM)
        except ProcessLookupError:
            pass
    end = time.monotonic() + timeout_s
    try:
        proc.wait(timeout_s)
    except subprocess.TimeoutExpired:
        pass
    while _group_alive(pgid) and time.monotonic() < end:
        time.sleep(0.1)
    if _group_alive(pgid):
        try:
            os.killpg(pgid, signal.SIGKILL)
        except ProcessLookupError:
            pass
    if proc.poll() is None:
        proc.wait(5.0)


def _health_summary(col: Collector, baseline: dict[str, tuple[int, int, int]]) -> dict[str, dict]:
    """Final health of every unit; counts are those of the dive (what happened before the simulator
    started, such as drivers retrying to connect, is subtracted)."""
    out = {}
    for name, h in sorted(col.health.items()):
        p0, d0, f0 = baseline.get(name, (0, 0, 0))
        out[name] = {
            "state": health_name(h.state),
            "status": str(h.status),
            # a restarted unit starts counting from zero again: never below zero
            "processed": max(0, int(h.processed) - p0),
            "dropped": max(0, int(h.dropped) - d0),
            "failed": max(0, int(h.failed) - f0),
            "latency_ms": float(h.latency_ms),
            "last_error": str(h.last_error),
        }
    return out


def _finish(
    opts: DemoOptions,
    scenario: Any,
    cfg: OasisConfig,
    col: Collector,
    ap: AutopilotLog,
    wall_s: float,
    log: Any,
    baseline: dict[str, tuple[int, int, int]],
    offered: str = "",
) -> int:
    truth = col.trajectory("sim/truth_pose")
    objects = col.truth()
    settings = cfg.eval
    scores: dict[str, MethodScore] = {}
    # one mapper runs live: its map is scored with the corrected trajectory's alignment only
    for key, label, stream, lms in (
        ("odometry", "Odometry (EKF)", "nav/odometry", LandmarkArrays.empty()),
        (
            f"semantic-{cfg.perception.embedding}",
            f"OASIS ({cfg.association.method}, {cfg.perception.embedding})",
            "nav/corrected",
            col.landmarks(),
        ),
    ):
        scores[key] = score_method(key, label, truth, col.trajectory(stream), lms, objects, settings)
    autopilot = ap.ape()
    integrity = integrity_scores(col, truth, settings)
    results = {
        "scenario": scenario.name,
        "description": scenario.description,
        "seed": scenario.seed,
        "rate": opts.rate,
        "wall_s": wall_s,
        "settings": asdict(settings),
        "counts": dict(col.counts),
        "methods": {k: s.as_dict() for k, s in scores.items()},
        "autopilot": autopilot,
        "health": _health_summary(col, baseline),
        "integrity": integrity,
    }
    report.write_json(opts.out / "results.json", results)
    lines = [f"OASIS demo: {scenario.name} ({scenario.description}), live at x{opts.rate:g}, {wall_s:.0f} s wall", ""]
    lines.append("| trajectory | APE RMSE (m) | RPE (m/m) | poses | landmarks | precision | recall | duplicates |")
    lines.append("|---|---:|---:|---:|---:|---:|---:|---:|")
    for s in scores.values():
        ape = f"{s.ape.rmse:.3f}" if s.ape else "–"
        rpe = f"{s.rpe.per_metre:.3f}" if s.rpe and s.rpe.stats.n else "–"
        if s.method == "odometry":
            lines.append(f"| {s.label} | {ape} | {rpe} | {len(s.trajectory)} | – | – | – | – |")
            continue
        lines.append(
            f"| {s.label} | {ape} | {rpe} | {len(s.trajectory)} | {s.match.n_estimated} | "
            f"{s.match.precision:.2f} | {s.match.recall:.2f} | {s.match.duplicates} |"
        )
    odo, main = list(scores.values())
    if odo.ape is not None and main.ape is not None and odo.ape.rmse > 0:
        lines += [
            "",
            f"Corrected vs odometry APE: {100 * (main.ape.rmse - odo.ape.rmse) / odo.ape.rmse:+.0f} % "
            f"({odo.ape.rmse:.3f} -> {main.ape.rmse:.3f} m).",
        ]
    lines.append("")
    lines.append(
        f"Map precision/recall at {settings.match_radius_m:g} m (one-to-one Hungarian after the corrected "
        f"trajectory's SE(3) alignment); {len(objects) if objects else 0} ground-truth objects."
    )
    lines.append(integrity_line(integrity))
    if autopilot:
        lines.append(
            f"ArduSub (emulated) accepted {autopilot['messages']} positions; their APE against the truth at "
            f"arrival is {autopilot['ape_rmse_m']:.3f} m (max {autopilot['max_m']:.2f} m)."
        )
    else:
        lines.append("ArduSub (emulated) received no position estimates.")
    if offered:
        lines.append(offered)
    for name, h in results["health"].items():
        if h["state"] != "OK" or h["failed"] or h["dropped"]:
            lines.append(
                f"- {name}: {h['state']} ({h['status']}); processed {h['processed']}, dropped {h['dropped']}, "
                f"failed {h['failed']}{'; last error: ' + h['last_error'] if h['last_error'] else ''}"
            )
    figures = []
    if opts.figures and len(truth) > 1:
        try:
            from onboard.harness.eval import plots  # matplotlib: optional extra (plots)

            if plots.available():
                fig = opts.out / "figures"
                series = [(k, s.label, s.ape.aligned_est) for k, s in scores.items() if s.ape is not None]
                laps = lap_indices(scenario, truth)
                figures.append(
                    plots.plot_trajectories(
                        fig / "trajectory.png",
                        truth,
                        series,
                        laps,
                        f"{scenario.name} live: trajectories (aligned, SE(3))",
                    )
                )
                main = list(scores.values())[-1]
                figures.append(
                    plots.plot_map(
                        fig / "map.png",
                        objects.positions if objects else np.zeros((0, 3)),
                        objects.class_names if objects else [],
                        main,
                        truth,
                        f"{scenario.name} live: map",
                    )
                )
                figures.append(
                    plots.plot_pr_vs_radius(fig / "pr_radius.png", list(scores.values()), f"{scenario.name} live")
                )
        except Exception as exc:  # noqa: BLE001 - figures must not lose the numbers
            log(f"[demo] WARNING figures failed: {exc.__class__.__name__}: {exc}")
    if figures:
        lines.append("")
        lines.append("Figures: " + ", ".join(str(p) for p in figures))
    text = "\n".join(lines) + "\n"
    (opts.out / "results.md").write_text(text, encoding="utf-8")
    print(text)
    ok = all(s.ape is not None for s in scores.values()) and col.counts.get("nav/corrected", 0) > 0
    if not ok:
        log(
            "[demo] the pipeline produced no corrected trajectory; see the health lines above and "
            f"{opts.out / 'stack.log'}"
        )
    return 0 if ok else 1
