"""``oasis driver NAME``: run one hardware driver, publishing on its registry streams.

Each driver is a module exposing ``HELP`` and ``run_driver(config, bus, stop, args) -> int`` where
``stop`` is a ``threading.Event`` set on SIGINT/SIGTERM; the module may also expose
``add_arguments(parser)``. Registered in :data:`onboard.service.registry.DRIVERS` (the service layer owns the
unit table; the CLI only reads it).
"""

from __future__ import annotations

import argparse
import importlib
import signal
import threading

from onboard.cli.common import add_action
from onboard.service.registry import DRIVERS

# The command's implementation is imported inside run() so that `oasis --help` and every other command start
# fast (docs/architecture.md, CLI layer).

# Commands import their implementation inside the functions: `oasis --help` imports every command module,
# so a top-level import here would slow every oasis command (start-up time).

HELP = "run a hardware driver (oculus, dvl, camera, ardusub) and publish its streams"


def add_arguments(p: argparse.ArgumentParser) -> None:
    sub = p.add_subparsers(dest="driver", metavar="DRIVER", required=True)
    for name, module_name in DRIVERS.items():
        module = importlib.import_module(module_name)
        dp = add_action(sub, name, module.HELP)
        if hasattr(module, "add_arguments"):
            module.add_arguments(dp)
        dp.set_defaults(_driver=module_name)


def run(args: argparse.Namespace) -> int:
    from onboard import config
    from onboard.bus import Bus

    cfg = config.load(args.config, args.overrides)
    module = importlib.import_module(args._driver)
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    bus = Bus.open(cfg)
    try:
        return int(module.run_driver(cfg, bus, stop, args) or 0)
    finally:
        bus.close()
