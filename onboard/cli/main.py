"""``oasis``: the OASIS command line.

Each subcommand lives in its own module exposing ``HELP`` (one line), ``add_arguments(parser)``
and ``run(args) -> int``. Modules import heavy dependencies inside ``run`` so ``oasis --help``
stays fast. To add a subcommand, add its module to :data:`COMMANDS`.
"""

from __future__ import annotations

import argparse
import importlib
import logging
import sys
from collections.abc import Sequence

from onboard import __version__
from onboard.cli.common import common_options
from onboard.config import ConfigError

# (name, module) in the order shown by --help
COMMANDS: tuple[tuple[str, str], ...] = (
    ("config", "onboard.cli.config_cmd"),
    ("bus", "onboard.cli.bus_cmd"),
    ("driver", "onboard.cli.driver_cmd"),
    ("sim", "onboard.cli.sim_cmd"),
    ("record", "onboard.cli.record_cmd"),
    ("replay", "onboard.cli.replay_cmd"),
    ("import", "onboard.cli.import_cmd"),
    ("run", "onboard.cli.run_cmd"),
    ("map", "onboard.cli.map_cmd"),
    ("service", "onboard.cli.service_cmd"),
    ("security", "onboard.cli.security_cmd"),
    ("monitor", "onboard.cli.monitor_cmd"),
    ("autopilot", "onboard.cli.autopilot_cmd"),
    ("bench", "onboard.cli.bench_cmd"),
    ("models", "onboard.cli.models_cmd"),
    ("eval", "onboard.cli.eval_cmd"),
    ("demo", "onboard.cli.demo_cmd"),
)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="oasis",
        description="OASIS: opti-acoustic semantic SLAM for the BlueROV2 (camera + multibeam sonar, "
        "unknown objects, iSAM2, position back to ArduSub).",
    )
    parser.add_argument("--version", action="version", version=f"oasis {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", title="commands")
    common = common_options()
    for name, module_name in COMMANDS:
        module = importlib.import_module(module_name)
        p = sub.add_parser(name, help=module.HELP, description=module.HELP, parents=[common])
        module.add_arguments(p)
        p.set_defaults(_run=module.run)
    return parser


def _setup_logging(verbosity: int) -> None:
    level = logging.WARNING if verbosity == 0 else logging.INFO if verbosity == 1 else logging.DEBUG
    logging.basicConfig(level=level, format="%(asctime)s %(levelname)s %(name)s: %(message)s")


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "_run", None):
        parser.print_help()
        return 2
    _setup_logging(args.verbose)
    try:
        return int(args._run(args) or 0)
    except ConfigError as exc:
        print(f"oasis: configuration error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
