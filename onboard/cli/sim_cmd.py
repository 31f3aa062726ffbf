"""``oasis sim SCENARIO``: a simulated dive, live (wire-level device emulators) or offline (MCAP).

oasis sim run3                           # live: Oculus, A50, ArduSub MAVLink, MJPEG camera on 127.0.0.1
oasis sim run3 --rate 2                  # twice real time
oasis sim run3 --at-end loop             # repeat the dive forever (default: stop when it ends)
oasis sim run3 --offline dive.mcap       # the whole dive into a recording, with ground truth
oasis sim --list                         # the built-in scenarios
"""

from __future__ import annotations

import argparse
import json
import signal
import sys
import threading
import time

# The command's implementation is imported inside run() so that `oasis --help` and every other command start
# fast (docs/architecture.md, CLI layer).

# Commands import their implementation inside the functions: `oasis --help` imports every command module,
# so a top-level import here would slow every oasis command (start-up time).

HELP = "simulated dive: live device emulators (Oculus, A50 DVL, ArduSub, camera) or an offline MCAP recording"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("scenario", nargs="?", default="run3", help="built-in name (run1..run5) or a scenario TOML file")
    p.add_argument("--list", action="store_true", help="list the built-in scenarios and exit")
    p.add_argument("--offline", metavar="OUT.mcap", help="write the dive to an MCAP recording instead of running live")
    p.add_argument("--truth-files", action="store_true", help="offline: also write <stem>.tum and <stem>.objects.json")
    p.add_argument("--rate", type=float, default=1.0, help="live: real-time factor (2 = twice as fast)")
    p.add_argument(
        "--at-end",
        choices=("stop", "loop", "hold"),
        default="stop",
        help="live: when the dive's trajectory ends, stop the emulators (default), repeat the dive "
        "(the vehicle glides back to its start pose and flies the laps again) or hold the last pose",
    )
    p.add_argument(
        "--camera-rate",
        type=float,
        default=None,
        metavar="HZ",
        help="offline: camera frames per second written (default: camera.offline_rate_hz, else rate_hz)",
    )
    p.add_argument("--duration", type=float, default=None, help="simulated seconds (default: the scenario's)")
    p.add_argument(
        "--scenario-set",
        dest="scenario_overrides",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="override a scenario key, e.g. --scenario-set camera.rate_hz=2 (repeatable)",
    )
    p.add_argument("--only", default="oculus,dvl,mavlink,camera", help="live: emulators to run (comma separated)")
    p.add_argument("--host", default="127.0.0.1", help="live: address the servers bind to")
    p.add_argument("--oculus-port", type=int, default=52100, help="Oculus TCP port")
    p.add_argument(
        "--oculus-status", default="127.0.0.1:52102", metavar="HOST:PORT", help="where the Oculus status datagrams go"
    )
    p.add_argument("--dvl-port", type=int, default=16171, help="A50 JSON TCP port")
    p.add_argument("--camera-port", type=int, default=8080, help="MJPEG HTTP port")
    p.add_argument(
        "--mavlink",
        default="udpout:127.0.0.1:14770",
        help="pymavlink connection of the ArduSub endpoint (udpout:HOST:PORT or tcpin:HOST:PORT)",
    )
    p.add_argument("--no-bus", action="store_true", help="live: do not publish ground truth on the bus")


def run(args: argparse.Namespace) -> int:
    from onboard.harness.sim.scenario import BUILTIN, ScenarioError, load_scenario

    if args.list:
        for name in BUILTIN:
            sc = load_scenario(name)
            print(f"{name}: {sc.description} ({sc.run_duration_s():.0f} s, {len(sc.objects)} objects)")
        return 0
    overrides = list(args.scenario_overrides)
    if args.duration is not None:
        overrides.append(f"duration_s={args.duration}")
    try:
        scenario = load_scenario(args.scenario, overrides)
    except ScenarioError as exc:
        print(f"oasis sim: {exc}", file=sys.stderr)
        return 2
    if args.offline:
        return _offline(scenario, args)
    return _live(scenario, args)


def _offline(scenario, args: argparse.Namespace) -> int:
    from onboard.harness.sim.offline import write_recording

    last = [0.0]

    def progress(t: float, total: float) -> None:
        if time.monotonic() - last[0] > 2.0:
            last[0] = time.monotonic()
            print(f"  {t:7.1f} / {total:.1f} s simulated", file=sys.stderr)

    summary = write_recording(
        scenario, args.offline, progress=progress, truth_files=args.truth_files, camera_rate_hz=args.camera_rate
    )
    print(json.dumps(summary.as_dict(), indent=2))
    return 0


def _live(scenario, args: argparse.Namespace) -> int:
    from onboard.harness.sim.runner import Ports, SimulationRunner

    host, _, port = args.oculus_status.rpartition(":")
    ports = Ports(
        host=args.host,
        oculus_tcp=args.oculus_port,
        oculus_status_host=host or "127.0.0.1",
        oculus_status_port=int(port),
        dvl_tcp=args.dvl_port,
        camera_http=args.camera_port,
        mavlink=args.mavlink,
    )
    bus = None
    if not args.no_bus:
        from onboard import config
        from onboard.bus import Bus

        bus = Bus.open(config.load(args.config, args.overrides))
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    enable = tuple(x.strip() for x in args.only.split(",") if x.strip())
    runner = SimulationRunner(scenario, ports, rate=args.rate, enable=enable, bus=bus, loop=args.at_end == "loop")
    runner.start()
    end = scenario.run_duration_s() if (args.duration is not None or args.at_end == "stop") else None
    if end is not None:
        plan = f"stops at {end:.0f} s simulated"
    else:
        plan = "repeated without end" if args.at_end == "loop" else "then the vehicle holds its last pose"
    print(
        f"oasis sim: {scenario.name} live at x{args.rate:g}, dive {runner.dive_s:.0f} s simulated, {plan}; "
        "Ctrl-C to stop",
        file=sys.stderr,
    )
    for name, emu in runner.emulators.items():
        where = getattr(emu, "url", None) or getattr(emu, "endpoint", None) or f"{args.host}:{getattr(emu, 'port', '')}"
        print(f"  {name}: {where}", file=sys.stderr)
    next_status = time.monotonic() + 5.0
    try:
        while not stop.wait(0.5):
            if time.monotonic() >= next_status:
                next_status += 5.0
                print(json.dumps(runner.status()), file=sys.stderr)
            if end is not None and runner.clock.now_s() >= end:
                print(
                    f"oasis sim: {scenario.name}: the dive ended at {end:.0f} s simulated; stopping the emulators "
                    "(--at-end loop repeats the dive, --at-end hold keeps the vehicle hovering)",
                    file=sys.stderr,
                )
                break
    finally:
        runner.stop()
        if bus is not None:
            bus.close()
    return 0
