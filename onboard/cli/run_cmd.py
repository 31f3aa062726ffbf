"""``oasis run``: the onboard stack (drivers + processing components), supervised.

By default a supervisor starts one worker process per group of ``[run]`` units and restarts any
that dies or whose health stops (onboard/service/supervisor.py). ``--only`` runs some units in
this process without supervision (the supervisor's workers are exactly that); ``--in-process``
runs everything in one process (development; no restarts).
"""

from __future__ import annotations

import argparse
import os
import signal
import sys
import threading

# The command's implementation is imported inside run() so that `oasis --help` and every other command start
# fast (docs/architecture.md, CLI layer).

# Commands import their implementation inside the functions: `oasis --help` imports every command module,
# so a top-level import here would slow every oasis command (start-up time).

HELP = "run the onboard stack (drivers and components from [run]), supervised, with systemd notifications"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--no-drivers",
        action="store_true",
        help="components only, against `oasis replay` (same as --set 'run.drivers=[]')",
    )
    p.add_argument(
        "--replay",
        action="store_true",
        help="against `oasis replay`: no drivers, and the workers follow the replay clock "
        "(--set run.drivers=[] --set run.clock=replay)",
    )
    p.add_argument(
        "--only",
        metavar="UNITS",
        default="",
        help="run these comma-separated units in this process, unsupervised (what the workers run)",
    )
    p.add_argument(
        "--in-process",
        action="store_true",
        help="run every unit in this one process (threads, no restarts; for development)",
    )
    p.add_argument(
        "--skip-missing",
        action="store_true",
        help="start without the units whose code is not installed (default: refuse to start)",
    )
    p.add_argument("--list", action="store_true", help="print the units and process groups, then exit")
    p.add_argument(
        "--new-dive",
        action="store_true",
        help="start a new dive: do not resume the state of the last one even if it is recent "
        "(same as OASIS_NEW_DIVE=1; see run.state_dir, run.resume_max_age_s)",
    )
    p.add_argument("--parent-pid", type=int, default=None, help=argparse.SUPPRESS)


def _install_stop_handlers() -> threading.Event:
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    return stop


def _print_plan(plan, missing: dict[str, str]) -> None:
    for g in plan.groups:
        print(f"process {g.name}")
        for u in g.units:
            flag = f"  MISSING: {missing[u.name]}" if u.name in missing else ""
            print(f"  {u.kind:<9} {u.name:<17} health/{u.health_name:<17} {u.target}{flag}")
    for note in plan.notes:
        print(f"note: {note}")


def run(args: argparse.Namespace) -> int:
    from onboard import config
    from onboard.service import journal, registry

    cfg = config.load(args.config, args.overrides)
    overrides = list(args.overrides)
    if args.no_drivers or args.replay:
        cfg.run.drivers = []
        overrides.append("run.drivers=[]")
    if args.replay:
        cfg.run.clock = "replay"
        overrides.append("run.clock=replay")
    try:
        if args.only:
            units = [registry.unit(n.strip(), cfg) for n in args.only.split(",") if n.strip()]
            plan = registry.Plan(units, [registry.Group(tuple(units))])
        else:
            plan = registry.plan(cfg)
    except registry.UnitError as exc:
        print(f"oasis run: {exc}", file=sys.stderr)
        return 2
    missing = plan.missing()
    if args.list:
        _print_plan(plan, missing)
        return 0
    if missing:
        lines = "\n".join(f"  {name}: {reason}" for name, reason in missing.items())
        if not args.skip_missing:
            print(
                f"oasis run: these units cannot be started:\n{lines}\n"
                "Fix the installation, remove them from [run] drivers/components, or pass --skip-missing.",
                file=sys.stderr,
            )
            return 2
        print(f"oasis run: starting without:\n{lines}", file=sys.stderr)
        plan = plan.without(set(missing))
    if not plan.units:
        print("oasis run: nothing to run", file=sys.stderr)
        return 2

    stop = _install_stop_handlers()
    if getattr(args, "new_dive", False) or args.replay:  # a replay is not the continuation of a dive
        os.environ["OASIS_NEW_DIVE"] = "1"  # read by onboard.state.establish_run (supervisor or this process)
    if args.only or args.in_process:
        from onboard.state import establish_run

        establish_run(cfg)  # a worker keeps the supervisor's dive and epoch; a standalone process resolves its own
    if args.only:
        return _run_worker(cfg, plan, args, stop, journal)
    if args.in_process:
        return _run_in_process(cfg, plan, args, stop, journal)
    from onboard.service.sdnotify import SystemdNotifier
    from onboard.service.supervisor import Supervisor

    journal.configure("supervisor")
    notifier = SystemdNotifier.from_env(unset=True)
    path = config.resolve_path(args.config)
    sup = Supervisor(
        cfg,
        plan,
        config_path=str(path) if path else None,
        overrides=overrides,
        verbosity=args.verbose,
        notifier=notifier,
    )
    try:
        return sup.run(stop)
    except ValueError as exc:  # e.g. a router endpoint the workers cannot dial
        print(f"oasis run: {exc}", file=sys.stderr)
        return 2


def _run_worker(cfg, plan, args, stop, journal) -> int:
    from onboard.service.worker import Worker

    journal.configure(plan.groups[0].name)
    return Worker(cfg, plan.units, parent_pid=args.parent_pid, base_args=args).run(stop)


def _run_in_process(cfg, plan, args, stop, journal) -> int:
    from onboard.service.sdnotify import SystemdNotifier, WatchdogKeeper
    from onboard.service.worker import Worker

    journal.configure("oasis")
    notifier = SystemdNotifier.from_env(unset=True)
    worker = Worker(cfg, plan.units, base_args=args)
    keeper = WatchdogKeeper(notifier, lambda: worker.alive(cfg.run.health_timeout_s))

    def started(w: Worker) -> None:
        notifier.ready(f"{len(plan.units)} units in one process")

    code = worker.run(stop, on_started=started, on_poll=lambda w: keeper.poll())
    notifier.stopping()
    return code
