"""``oasis monitor``: the topside view of the vehicle over Zenoh (dashboard, Foxglove, recording)."""

from __future__ import annotations

import argparse
import logging
import os
import signal
import sys

# The command's implementation is imported inside run() so that `oasis --help` and every other command start
# fast (docs/architecture.md, CLI layer).

# Commands import their implementation inside the functions: `oasis --help` imports every command module,
# so a top-level import here would slow every oasis command (start-up time).

HELP = "topside dashboard of the vehicle over Zenoh; --foxglove serves a Foxglove view, --record writes MCAP"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--connect",
        action="append",
        default=None,
        metavar="ENDPOINT",
        help="vehicle endpoint, e.g. tcp/192.168.2.2:7448 (repeatable; default [monitor] connect)",
    )
    p.add_argument("--mode", choices=("client", "peer"), default=None, help="Zenoh mode (default [monitor] mode)")
    p.add_argument(
        "--foxglove",
        action="store_true",
        help="also serve a Foxglove WebSocket (subprotocol foxglove.sdk.v1); open it in Foxglove with "
        "docs/monitor/oasis-foxglove-layout.json",
    )
    p.add_argument(
        "--foxglove-host", default=None, metavar="HOST", help="interface to bind (default [monitor] foxglove_host)"
    )
    p.add_argument(
        "--foxglove-port", type=int, default=None, metavar="PORT", help="port (default [monitor] foxglove_port)"
    )
    p.add_argument("--record", default=None, metavar="OUT.mcap", help="record everything received to an MCAP file")
    p.add_argument(
        "--once", action="store_true", help="print one frame once data arrived (or after --duration) and exit"
    )
    p.add_argument("--duration", type=float, default=None, metavar="S", help="exit after S seconds")
    p.add_argument("--no-color", action="store_true", help="no ANSI colours")
    p.add_argument("--headless", action="store_true", help="no dashboard (with --foxglove/--record on a server)")
    p.add_argument(
        "--write-layout",
        default=None,
        metavar="FILE",
        help="write the Foxglove layout JSON to FILE ('-' for stdout) and exit",
    )


def run(args: argparse.Namespace) -> int:
    from onboard import config

    if args.write_layout:
        from onboard.monitor.layout import layout_json

        if args.write_layout == "-":
            sys.stdout.write(layout_json())
        else:
            with open(args.write_layout, "w", encoding="utf-8") as f:
                f.write(layout_json())
        return 0
    cfg = config.load(args.config, args.overrides)
    from onboard.monitor.app import MonitorApp

    try:
        app = MonitorApp(
            cfg,
            connect=args.connect,
            mode=args.mode,
            foxglove=args.foxglove,
            foxglove_host=args.foxglove_host,
            foxglove_port=args.foxglove_port,
            record=args.record,
        )
    except Exception as exc:  # e.g. the Foxglove port is taken
        print(f"oasis monitor: {exc}", file=sys.stderr)
        return 2
    # SIGTERM (systemd, a test) only raises a flag that the loops below check: raising KeyboardInterrupt from the
    # handler could land inside a native zenoh call and abort the process instead of closing it cleanly.
    signal.signal(signal.SIGTERM, lambda *_: app.request_stop())
    app.start()
    rc = 0
    try:
        if args.headless:
            import time

            end = None if args.duration is None else time.monotonic() + args.duration
            while (end is None or time.monotonic() < end) and not app.stop_requested:
                app.poll()
                time.sleep(0.5)
        else:
            rc = app.run(duration_s=args.duration, once=args.once, color=False if args.no_color else None)
    except KeyboardInterrupt:
        rc = 0
    finally:
        app.close()
    # Everything the monitor owns is closed above. Zenoh's native threads may still be winding down, and the
    # interpreter's finalisation racing them aborted the process (SIGABRT after a clean close, about one
    # SIGTERM in 30 in tests/onboard/monitor/test_monitor_live.py), so the process ends here instead.
    logging.shutdown()
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(rc)
