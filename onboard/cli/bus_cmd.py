"""``oasis bus``: the stream registry and a live echo of decoded messages."""

from __future__ import annotations

import argparse
import sys
import time
from typing import Any

import numpy as np

from onboard.cli.common import add_action

# The command's implementation is imported inside run() so that `oasis --help` and every other command start
# fast (docs/architecture.md, CLI layer).

# Commands import their implementation inside the functions: `oasis --help` imports every command module,
# so a top-level import here would slow every oasis command (start-up time).

HELP = "list the stream registry, or echo a stream's decoded messages live"


def add_arguments(p: argparse.ArgumentParser) -> None:
    sub = p.add_subparsers(dest="action", metavar="ACTION", required=True)
    add_action(sub, "list", "print every stream: name, Zenoh key, message type, nominal rate")
    echo = add_action(sub, "echo", "print decoded messages of a stream as they arrive")
    echo.add_argument("stream", help="stream name, e.g. nav/odometry or health/* ; 'all' for every stream")
    echo.add_argument("--count", "-n", type=int, default=0, help="stop after N messages (0 = forever)")
    echo.add_argument("--timeout", type=float, default=0.0, help="stop after this many seconds (0 = never)")
    echo.add_argument("--full", action="store_true", help="print whole arrays instead of summaries")


def run(args: argparse.Namespace) -> int:
    from onboard import config

    cfg = config.load(args.config, args.overrides)
    if args.action == "list":
        return _list(cfg.vehicle.id)
    return _echo(cfg, args)


def _list(vehicle: str) -> int:
    from onboard.bus.streams import STREAMS

    rows = [
        (
            s.name,
            s.key(vehicle, **{p: "*" for p in s.params}),
            s.msgtype,
            "on change" if s.rate_hz == 0 else f"{s.rate_hz:g} Hz",
            s.description,
        )
        for s in STREAMS.values()
    ]
    widths = [max(len(r[i]) for r in rows) for i in range(4)]
    head = ("STREAM", "KEY", "TYPE", "RATE")
    widths = [max(w, len(h)) for w, h in zip(widths, head)]
    print("  ".join(h.ljust(w) for h, w in zip(head, widths)) + "  DESCRIPTION")
    for r in rows:
        print("  ".join(c.ljust(w) for c, w in zip(r[:4], widths)) + "  " + r[4])
    return 0


def summarize(value: Any, full: bool = False, depth: int = 0) -> str:
    """A compact one-line-per-field rendering of a decoded message."""
    pad = "  " * depth
    if isinstance(value, np.ndarray):
        if full or value.size <= 9:
            return np.array2string(
                value, precision=4, separator=", ", max_line_width=200, threshold=10**9 if full else 20
            )
        return f"<{value.dtype} array, {value.size} values>"
    if isinstance(value, list):
        if not value:
            return "[]"
        return f"[{len(value)} items]\n" + "\n".join(
            f"{pad}  - {summarize(v, full, depth + 2).lstrip()}" for v in (value if full else value[:5])
        )
    if hasattr(value, "__dataclass_fields__"):
        lines = []
        for name in value.__dataclass_fields__:
            if name == "__msgtype__":
                continue
            lines.append(f"{pad}{name}: {summarize(getattr(value, name), full, depth + 1)}")
        return "\n" + "\n".join(lines)
    return repr(value)


def _echo(cfg: Any, args: argparse.Namespace) -> int:
    from onboard.bus import Bus, stream
    from onboard.bus.streams import STREAMS

    bus = Bus.open(cfg)
    seen = 0
    done = False

    def show(name: str, msg: Any) -> None:
        nonlocal seen, done
        if done:
            return
        seen += 1
        sys.stdout.write(f"--- {name} #{seen}{summarize(msg, args.full)}\n")
        sys.stdout.flush()
        if args.count and seen >= args.count:
            done = True

    try:
        if args.stream == "all":
            bus.subscribe_all(lambda spec, name, msg: show(name, msg))
        else:
            matches = [s for s in STREAMS.values() if s.matches(args.stream) or s.name == args.stream]
            if not matches:
                stream(args.stream)  # raises with the list of names
            spec = matches[0]
            params = {}
            if spec.params:
                concrete = args.stream.split("/")
                template = spec.name.split("/")
                params = {t[1:-1]: c for t, c in zip(template, concrete) if t.startswith("{")}
            bus.subscribe(spec.name, lambda msg: show(args.stream, msg), **params)
        start = time.monotonic()
        while not done:
            if args.timeout and time.monotonic() - start > args.timeout:
                break
            time.sleep(0.05)
    finally:
        bus.close()
    return 0
