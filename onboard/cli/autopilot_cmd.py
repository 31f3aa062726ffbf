"""``oasis autopilot``: the ArduSub side of OASIS's output (parameters).

    oasis autopilot params --check            # read what the output needs; list what differs (exit 1)
    oasis autopilot params --apply            # PARAM_SET each differing one after a y/N question
    oasis autopilot params --apply --yes      # without asking
    oasis autopilot params --write FILE       # a QGroundControl parameter file of the same list
    oasis autopilot params --markdown         # the README table

The list is :func:`drivers.ardusub.params.required_params` for the effective configuration. The
connection is ``autopilot.endpoint`` (or ``--endpoint``); on BlueOS, while ``oasis run`` holds that
endpoint, use another router endpoint, e.g. ``--endpoint tcp:127.0.0.1:5777``.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from onboard.cli.common import add_action

HELP = "ArduSub parameters the output needs: check, apply, or write a QGroundControl .params file"
EXIT_OK, EXIT_DIFFERS, EXIT_CONFIG, EXIT_UNREACHABLE = 0, 1, 2, 3


def add_arguments(p: argparse.ArgumentParser) -> None:
    sub = p.add_subparsers(dest="action", metavar="ACTION", required=True)
    params = add_action(sub, "params", "check or set the ArduSub parameters OASIS's output needs")
    what = params.add_mutually_exclusive_group(required=True)
    what.add_argument("--check", action="store_true", help="read them and list those that differ (exit 1 if any)")
    what.add_argument("--apply", action="store_true", help="set the differing ones (asks y/N for each unless --yes)")
    what.add_argument("--write", metavar="FILE", help="write a QGroundControl parameter file (- for stdout)")
    what.add_argument("--markdown", action="store_true", help="print the list as a Markdown table")
    params.add_argument("--yes", "-y", action="store_true", help="with --apply: do not ask")
    params.add_argument("--endpoint", help="pymavlink connection string (default autopilot.endpoint)")
    params.add_argument("--timeout", type=float, default=10.0, help="seconds to wait for the autopilot's heartbeat")


def _connect(cfg, endpoint: str, timeout_s: float):
    from drivers.ardusub.mav import open_connection

    conn = open_connection(endpoint, cfg.autopilot.source_system, cfg.autopilot.source_component)
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        hb = conn.recv_match(type="HEARTBEAT", blocking=True, timeout=0.5)
        if hb is not None and hb.get_srcSystem() == cfg.autopilot.target_system and hb.get_srcComponent() == 1:
            return conn
    conn.close()
    return None


def run(args: argparse.Namespace) -> int:
    from drivers.ardusub import params as ap
    from onboard import config as oc

    cfg = oc.load(args.config, args.overrides)
    wanted = ap.required_params(cfg)
    if args.markdown:
        sys.stdout.write(ap.markdown_table(wanted))
        return EXIT_OK
    if args.write:
        text = ap.qgc_params_file(wanted, system=cfg.autopilot.target_system)
        if args.write == "-":
            sys.stdout.write(text)
        else:
            Path(args.write).parent.mkdir(parents=True, exist_ok=True)
            Path(args.write).write_text(text)
            print(f"wrote {args.write} ({len(wanted)} parameters)")
        return EXIT_OK
    endpoint = args.endpoint or cfg.autopilot.endpoint
    conn = _connect(cfg, endpoint, args.timeout)
    if conn is None:
        print(f"oasis autopilot: no heartbeat from system {cfg.autopilot.target_system} on {endpoint} within "
              f"{args.timeout:g} s", file=sys.stderr)
        return EXIT_UNREACHABLE
    try:
        client = ap.ParamClient(conn, cfg.autopilot.target_system)
        checks = ap.check(client, wanted)
        for c in checks:
            have = "-" if c.actual is None else c.param.text(c.actual)
            print(f"{c.status:8s} {c.param.name:18s} have {have:>6s}  need {c.param.text():>6s}  {c.param.why}")
        differ = [c for c in checks if c.status == "differs"]
        missing = [c for c in checks if c.status == "missing"]
        if missing:
            print(f"{len(missing)} parameter(s) not on this firmware: {', '.join(c.param.name for c in missing)}")
        if args.check:
            print("all parameters as OASIS needs them" if not differ and not missing
                  else f"{len(differ)} parameter(s) differ: oasis autopilot params --apply")
            return EXIT_OK if not differ and not missing else EXIT_DIFFERS

        def confirm(c) -> bool:
            if args.yes:
                return True
            answer = input(f"set {c.param.name} from {c.param.text(c.actual)} to {c.param.text()}? [y/N] ")
            return answer.strip().lower() in ("y", "yes")

        done = ap.apply(client, differ, confirm)
        failed = [c for c, value in done if value is None or not c.param.matches(value)]
        for c, value in done:
            print(f"{'set' if c not in failed else 'FAILED'} {c.param.name} = "
                  f"{'-' if value is None else c.param.text(value)}")
        reboot = [c.param.name for c, _ in done if c.param.reboot and c not in failed]
        if reboot:
            print(f"reboot the autopilot for {', '.join(reboot)} to take effect "
                  "(QGroundControl: Vehicle Setup -> Parameters -> Tools -> Reboot Vehicle; BlueOS: Autopilot Firmware -> Reboot)")
        left = len(differ) - len(done) + len(failed)
        return EXIT_OK if not left and not missing else EXIT_DIFFERS
    finally:
        conn.close()
