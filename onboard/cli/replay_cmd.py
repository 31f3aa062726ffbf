"""``oasis replay IN.mcap``: republish a recording on the bus, on the same keys.

Original timing by default (``--rate`` scales it, 0 = as fast as possible); ``--start`` seeks;
``--lockstep`` publishes each message only once every ``BusNode(lockstep=True)`` has handled
everything before it (onboard/bus/lockstep.py), so an evaluation over the bus drops nothing.
The replay clock (recording time) drives this process's bus clock and is published on
``oasis/<vehicle>/@lockstep/clock``.
"""

from __future__ import annotations

import argparse
import os
import signal
import sys
import tempfile
import threading
import time
from pathlib import Path

# The command's implementation is imported inside run() so that `oasis --help` and every other command start
# fast (docs/architecture.md, CLI layer).

# Commands import their implementation inside the functions: `oasis --help` imports every command module,
# so a top-level import here would slow every oasis command (start-up time).

HELP = "replay an MCAP recording on the bus (original timing, --rate, --start, --lockstep)"


def _list(text: str | None) -> list[str] | None:
    return [s.strip() for s in text.split(",") if s.strip()] if text else None


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("input", metavar="IN.mcap", help="recording to replay")
    p.add_argument(
        "--rate",
        type=float,
        default=None,
        metavar="X",
        help="speed factor (default 1; 0 = as fast as possible; with --lockstep default 0)",
    )
    p.add_argument(
        "--start",
        "--seek",
        dest="start",
        type=float,
        default=0.0,
        metavar="SECONDS",
        help="skip this many seconds from the start of the recording",
    )
    p.add_argument("--duration", type=float, default=None, metavar="SECONDS", help="replay only this much")
    p.add_argument("--streams", metavar="A,B", help="only these streams (shell patterns, e.g. 'camera/*,sonar/ping')")
    p.add_argument("--exclude", metavar="A,B", help="not these streams (e.g. 'nav/*,map/*' to recompute them live)")
    p.add_argument("--lockstep", action="store_true", help="wait for lockstep consumers before every message")
    p.add_argument("--nodes", metavar="A,B", help="lockstep: wait for these nodes before starting")
    p.add_argument("--wait-nodes", type=int, default=0, metavar="N", help="lockstep: wait for at least N nodes")
    p.add_argument(
        "--lockstep-timeout",
        type=float,
        default=10.0,
        metavar="S",
        help="lockstep: give up waiting for a node after S seconds (it is reported)",
    )
    p.add_argument(
        "--warmup",
        type=float,
        default=1.0,
        metavar="S",
        help="wait after declaring publishers so subscribers connect before the first message",
    )
    p.add_argument(
        "--info", action="store_true", help="print the recording's streams, time range and metadata, and exit"
    )
    p.add_argument("--quiet", "-q", action="store_true", help="no status line")


def _info(path: str) -> int:
    from onboard.bus.recording import RecordingReader

    with RecordingReader(path) as r:
        t0, t1 = r.time_range_ns()
        print(f"{path}: {(t1 - t0) / 1e9:.3f} s, {t0} .. {t1} ns")
        for name, (msgtype, count) in sorted(r.streams().items()):
            rate = count / max((t1 - t0) / 1e9, 1e-9)
            print(f"  {name:28s} {msgtype:40s} {count:8d} msgs  {rate:7.2f} Hz")
        for name, data in r.metadata().items():
            print(f"  metadata {name}: {data}")
    return 0


def usable_recording(path: str) -> str | None:
    """``path`` if it is a finished recording, else a recovered copy of it (None if that fails).

    A recorder killed by a signal or a power cut leaves no footer; rather than fail, recover it
    (``drivers.record.recorder.recover``) to ``<name>.recovered.mcap`` beside it (or in the
    temporary directory when that is not writable) and use that. An existing recovered copy
    newer than the file is reused.
    """
    from drivers.record.recorder import is_complete, recover

    src = Path(path)
    if not src.is_file():
        print(f"oasis replay: {path}: no such file", file=sys.stderr)
        return None
    if is_complete(src):
        return path
    out = src.with_name(src.stem + ".recovered.mcap")
    if not os.access(src.parent, os.W_OK):
        out = Path(tempfile.gettempdir()) / out.name
    if out.is_file() and out.stat().st_mtime >= src.stat().st_mtime and is_complete(out):
        print(f"oasis replay: {path} is incomplete (no footer); using the recovered copy {out}", file=sys.stderr)
        return str(out)
    print(
        f"oasis replay: {path} is incomplete (no footer: the recorder was killed or lost power); "
        f"recovering it into {out} (same as `oasis record {out} --recover {path}`)",
        file=sys.stderr,
    )
    n, reason = recover(src, out)
    print(f"oasis replay: recovered {n} messages ({reason})", file=sys.stderr)
    return str(out) if n else None


def run(args: argparse.Namespace) -> int:
    usable = usable_recording(args.input)
    if usable is None:
        return 1
    args.input = usable
    if args.info:
        return _info(args.input)
    from drivers.record.replayer import Replayer
    from onboard import config
    from onboard.bus import Bus
    from onboard.clock import ManualClock

    cfg = config.load(args.config, args.overrides)
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    bus = Bus.open(cfg, ManualClock())
    coordinator = None
    try:
        if args.lockstep:
            from onboard.bus.lockstep import LockstepCoordinator

            coordinator = LockstepCoordinator(bus, timeout_s=args.lockstep_timeout)
            names = _list(args.nodes)
            if names or args.wait_nodes:
                if not coordinator.wait_for_nodes(names, args.wait_nodes, timeout_s=60.0):
                    print(
                        f"oasis replay: lockstep nodes not found (have: {', '.join(coordinator.nodes) or 'none'})",
                        file=sys.stderr,
                    )
                    return 1
            else:
                time.sleep(min(1.0, args.warmup))  # tokens of running nodes arrive with history
            coordinator.begin()
            print(f"lockstep with {len(coordinator.nodes)} node(s): {', '.join(sorted(coordinator.nodes)) or '-'}")
        rate = args.rate if args.rate is not None else (0.0 if args.lockstep else 1.0)
        rp = Replayer(
            bus,
            args.input,
            rate=rate,
            start_s=args.start,
            duration_s=args.duration,
            streams=_list(args.streams),
            exclude=_list(args.exclude),
            lockstep=coordinator,
            warmup_s=args.warmup,
        )
        done = threading.Event()
        status = threading.Thread(target=_status_loop, args=(rp, done, args.quiet), daemon=True)
        status.start()
        try:
            stats = rp.run(stop)
        finally:
            done.set()
            status.join(2.0)
            rp.close()
        print(
            f"\nreplayed {stats.total} messages in {stats.wall_s:.1f} s"
            + (f"; lockstep waits {stats.lockstep_waits}, timeouts {stats.lockstep_timeouts}" if coordinator else "")
        )
        return 0
    finally:
        if coordinator is not None:
            coordinator.close()
        bus.close()


def _status_loop(rp: object, done: threading.Event, quiet: bool) -> None:
    tty = sys.stdout.isatty()
    while not done.wait(0.5 if tty else 5.0):
        if quiet:
            continue
        line = rp.status_line()  # type: ignore[attr-defined]
        sys.stdout.write(("\r" + line) if tty else line + "\n")
        sys.stdout.flush()
