"""``oasis record OUT.mcap``: record every registry stream of the vehicle to MCAP.

Prints one live status line (per-stream rate and size). Ctrl-C or SIGTERM finish the file
cleanly; the file is also flushed and fsynced every ``[record] fsync_interval_s`` (1 s), so a killed
recorder or a power cut leaves a file that ``oasis record FIXED.mcap --recover BROKEN.mcap`` (or
simply ``oasis replay BROKEN.mcap``) turns into a valid one, past damaged chunks too.
"""

from __future__ import annotations

import argparse
import shutil
import signal
import sys
import threading
import time

# The command's implementation is imported inside run() so that `oasis --help` and every other command start
# fast (docs/architecture.md, CLI layer).

# Commands import their implementation inside the functions: `oasis --help` imports every command module,
# so a top-level import here would slow every oasis command (start-up time).

HELP = "record every bus stream of the vehicle to an MCAP file (Foxglove / ROS 2 readable)"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("output", metavar="OUT.mcap", help="recording to write")
    p.add_argument("--duration", type=float, default=0.0, metavar="S", help="stop after S seconds (0 = until Ctrl-C)")
    p.add_argument("--compression", choices=("zstd", "lz4", "none"), default="zstd", help="chunk compression")
    p.add_argument("--chunk-size", type=int, default=1024 * 1024, metavar="BYTES", help="MCAP chunk size")
    p.add_argument(
        "--fsync-interval",
        "--flush-interval",
        dest="fsync_interval",
        type=float,
        default=None,
        metavar="S",
        help="close the open chunk, flush and fsync this often: a kill -9 or power cut loses at most "
        "this much (default [record] fsync_interval_s, 1 s)",
    )
    p.add_argument("--meta", action="append", default=[], metavar="KEY=VALUE", help="metadata stored in the file")
    p.add_argument("--quiet", "-q", action="store_true", help="no status line")
    p.add_argument(
        "--recover",
        metavar="BROKEN.mcap",
        help="do not record: copy the complete records of a cut-off recording into OUT.mcap",
    )


def run(args: argparse.Namespace) -> int:
    if args.recover:
        from drivers.record.recorder import recover

        n, reason = recover(args.recover, args.output)
        print(f"recovered {n} messages from {args.recover} into {args.output} (stopped at: {reason})")
        return 0

    from drivers.record.recorder import Recorder
    from onboard import config
    from onboard.bus import Bus

    cfg = config.load(args.config, args.overrides)
    meta = dict(kv.split("=", 1) for kv in args.meta if "=" in kv)
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    bus = Bus.open(cfg)
    tty = sys.stdout.isatty()
    try:
        rec = Recorder(
            bus,
            args.output,
            metadata={"recorder": meta} if meta else None,
            compression=args.compression,
            chunk_size=args.chunk_size,
            fsync_interval_s=args.fsync_interval if args.fsync_interval is not None else cfg.record.fsync_interval_s,
        ).start()
        t_end = time.monotonic() + args.duration if args.duration > 0 else None
        next_plain = time.monotonic() + 5.0
        try:
            while not stop.wait(0.5):
                if t_end is not None and time.monotonic() >= t_end:
                    break
                if args.quiet:
                    continue
                width = shutil.get_terminal_size((160, 20)).columns
                if tty:
                    sys.stdout.write("\r" + rec.status_line(width - 1).ljust(width - 1))
                    sys.stdout.flush()
                elif time.monotonic() >= next_plain:
                    next_plain = time.monotonic() + 5.0
                    print(rec.status_line(400), flush=True)
        finally:
            rec.stop()
        if tty and not args.quiet:
            sys.stdout.write("\n")
        print(
            f"{rec.status_line(400)}\nwrote {rec.written} messages to {args.output}"
            + (f" ({rec.dropped} dropped)" if rec.dropped else ""),
            flush=True,
        )
    finally:
        bus.close()
    return 0
