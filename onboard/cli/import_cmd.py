"""``oasis import BAG OUT.mcap``: convert a ROS 1 / ROS 2 bag into an OASIS recording.

See drivers/record/bag_import.py for the supported types, the default topic mapping and frames.
"""

from __future__ import annotations

import argparse
import sys

# The command's implementation is imported inside run() so that `oasis --help` and every other command start
# fast (docs/architecture.md, CLI layer).

# Commands import their implementation inside the functions: `oasis --help` imports every command module,
# so a top-level import here would slow every oasis command (start-up time).

HELP = "convert a ROS 1/ROS 2 bag (camera, IMU, pressure, odometry, Oculus/marine_acoustic sonar, DVL) to an OASIS recording"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("bag", metavar="BAG", help="ROS 1 .bag file or ROS 2 bag folder/.db3/.mcap")
    p.add_argument("output", nargs="?", metavar="OUT.mcap", help="OASIS recording to write (not with --list)")
    p.add_argument(
        "--also", action="append", default=[], metavar="BAG", help="more bags merged into the same recording"
    )
    p.add_argument(
        "--map",
        action="append",
        default=[],
        metavar="TOPIC=STREAM",
        help="put TOPIC on STREAM (e.g. /oculus/ping=sonar/ping); TOPIC=none drops it (repeatable)",
    )
    p.add_argument(
        "--frames",
        choices=("ros", "oasis"),
        default="ros",
        help="ros: the bag follows REP 103 (ENU/FLU), converted to NED/FRD; oasis: already NED/FRD",
    )
    p.add_argument(
        "--stamp",
        choices=("header", "bag"),
        default="header",
        help="stamp messages with their header stamp, or the bag's record time",
    )
    p.add_argument("--list", action="store_true", help="only print each topic, its type and the stream it would go to")


def run(args: argparse.Namespace) -> int:
    from drivers.record.bag_import import import_bag, list_topics, parse_mapping
    from onboard import config

    bags = [args.bag, *args.also]
    if not args.list and not args.output:
        print("oasis import: OUT.mcap is required (or --list)", file=sys.stderr)
        return 2
    try:
        mapping = parse_mapping(args.map)
    except ValueError as exc:
        print(f"oasis import: {exc}", file=sys.stderr)
        return 2
    if args.list:
        from drivers.record.bag_import import ImportReport

        print("\n".join(ImportReport(topics=list_topics(bags, mapping)).lines()))
        return 0
    cfg = config.load(args.config, args.overrides)
    report = import_bag(bags, args.output, mapping=mapping, frames=args.frames, stamp=args.stamp, config=cfg)
    print("\n".join(report.lines()))
    print(
        f"wrote {report.written} messages to {report.output}" + (f" ({report.failed} failed)" if report.failed else "")
    )
    return 0 if report.written else 1
