"""``oasis bench NAME``: benchmarks that print numbers (medians, p95, ratios).

Each benchmark is a module exposing ``HELP``, ``add_arguments(parser)`` and ``run(args) -> int``,
registered in :data:`BENCHMARKS`. Benchmarks never assert timings; they report them.
"""

from __future__ import annotations

import argparse
import importlib

from onboard.cli.common import add_action

HELP = "run a benchmark and print its numbers (median, p95)"

# name -> module
BENCHMARKS: dict[str, str] = {
    "oculus": "onboard.harness.bench.oculus",
    "dvl": "onboard.harness.bench.dvl",
    "perception": "onboard.harness.bench.perception",
    "ekf": "onboard.harness.bench.ekf",
    "fusion": "onboard.harness.bench.fusion",
    "sim": "onboard.harness.bench.sim",
    "sim-realism": "onboard.harness.bench.sim_realism",
    "mapper": "onboard.harness.bench.mapper",
    "mavlink": "onboard.harness.bench.ardusub",
    "record": "onboard.harness.bench.record",
    "fuzz": "onboard.harness.bench.fuzz",
    "backpressure": "onboard.harness.bench.backpressure",
    "demo": "onboard.harness.bench.demo",
    "checkpoint": "onboard.harness.bench.checkpoint",
}


def add_arguments(p: argparse.ArgumentParser) -> None:
    sub = p.add_subparsers(dest="benchmark", metavar="BENCHMARK", required=True)
    for name, module_name in BENCHMARKS.items():
        try:
            module = importlib.import_module(module_name)
        except ImportError as exc:  # a benchmark whose optional deps are missing
            bp = add_action(sub, name, f"(unavailable: {exc})")
            bp.set_defaults(_bench=None)
            continue
        bp = add_action(sub, name, module.HELP)
        module.add_arguments(bp)
        bp.set_defaults(_bench=module.run)


def run(args: argparse.Namespace) -> int:
    if args._bench is None:
        print(f"benchmark {args.benchmark} is unavailable here")
        return 2
    return int(args._bench(args) or 0)
