"""``oasis demo``: the main job, one simulated dive end to end on the live path, scored at the end."""

from __future__ import annotations

import argparse
from pathlib import Path

# The command's implementation is imported inside run() so that `oasis --help` and every other command start
# fast (docs/architecture.md, CLI layer).

# Commands import their implementation inside the functions: `oasis --help` imports every command module,
# so a top-level import here would slow every oasis command (start-up time).

HELP = (
    "a simulated dive end to end on the live path (emulators -> drivers -> Zenoh -> perception -> mapper -> "
    "MAVLink to the emulated autopilot), then APE, map precision/recall and figures"
)


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("scenario", nargs="?", default="run3", help="built-in dive (run1..run5) or a scenario TOML file")
    p.add_argument("--duration", type=float, default=None, metavar="S", help="simulate only the first S seconds")
    p.add_argument(
        "--rate", type=float, default=1.0, help="simulated seconds per wall second (1 = real time, as on the vehicle)"
    )
    p.add_argument(
        "--scenario-set",
        dest="scenario_overrides",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="override a scenario key (repeatable)",
    )
    p.add_argument(
        "--out",
        type=Path,
        default=Path("out/demo"),
        metavar="DIR",
        help="results.md, results.json, figures/, the stack's config and log (default out/demo)",
    )
    p.add_argument(
        "--in-process",
        action="store_true",
        help="run the onboard stack in one process instead of one supervised process per unit",
    )
    p.add_argument("--no-figures", dest="figures", action="store_false", help="numbers only")
    p.add_argument(
        "--record",
        type=Path,
        default=None,
        metavar="FILE.mcap",
        help="record the whole bus of the dive to an MCAP (replay it with oasis replay --lockstep)",
    )
    p.add_argument(
        "--live-render",
        dest="prerendered",
        action="store_false",
        help="render camera frames and sonar pings live in the emulators, on this computer's CPU beside "
        "the stack (default: render the dive once, cache it in --cache, and stream it)",
    )
    p.add_argument(
        "--cache",
        type=Path,
        default=Path("out/cache"),
        metavar="DIR",
        help="where the pre-rendered dive is cached (the evaluation's recordings; default out/cache)",
    )
    p.add_argument(
        "--startup-timeout",
        type=float,
        default=120.0,
        metavar="S",
        help="how long the onboard stack may take to come up",
    )


def run(args: argparse.Namespace) -> int:
    from onboard.harness.eval.demo import DemoOptions, run_demo

    opts = DemoOptions(
        scenario=args.scenario,
        scenario_overrides=args.scenario_overrides,
        duration_s=args.duration,
        rate=args.rate,
        out=args.out,
        in_process=args.in_process,
        config_file=args.config,
        config_overrides=args.overrides,
        startup_timeout_s=args.startup_timeout,
        figures=args.figures,
        verbose=args.verbose,
        record=args.record,
        prerendered=args.prerendered,
        cache=args.cache,
    )
    return run_demo(opts)
