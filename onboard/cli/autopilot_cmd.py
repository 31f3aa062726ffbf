"""``oasis autopilot``: the ArduSub side of OASIS's output (parameters).

    oasis autopilot params --check            # read what the output needs; list what differs (exit 1)
    oasis autopilot params --apply            # PARAM_SET each differing one after a y/N question
    oasis autopilot params --apply --yes      # without asking
    oasis autopilot params --write FILE       # a QGroundControl parameter file of the same list
    oasis autopilot params --markdown         # the README table
    oasis autopilot signing --generate        # a MAVLink 2 signing key (autopilot.signing_key_file, 0600)
    oasis autopilot signing --provision       # SETUP_SIGNING: give ArduSub the key, then check it signs with it

The list is :func:`drivers.ardusub.params.required_params` for the effective configuration. The
connection is ``autopilot.endpoint`` (or ``--endpoint``); on BlueOS, while ``oasis run`` holds that
endpoint, use another router endpoint, e.g. ``--endpoint tcp:127.0.0.1:5777``.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from onboard.cli.common import add_action, give_to_user

# The command's implementation is imported inside run() so that `oasis --help` and every other command start
# fast (docs/architecture.md, CLI layer).

# Commands import their implementation inside the functions: `oasis --help` imports every command module,
# so a top-level import here would slow every oasis command (start-up time).

HELP = (
    "ArduSub parameters the output needs (check, apply, write a QGroundControl .params file); "
    "MAVLink 2 signing key (generate, provision)"
)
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
    sign = add_action(sub, "signing", "MAVLink 2 signing: generate the key file, provision it to ArduSub")
    do = sign.add_mutually_exclusive_group(required=True)
    do.add_argument("--generate", action="store_true", help="write 32 random bytes to the key file (mode 0600)")
    do.add_argument(
        "--provision",
        action="store_true",
        help="send the key to ArduSub (SETUP_SIGNING) and wait for a HEARTBEAT signed with it",
    )
    sign.add_argument("--key-file", help="the key file (default autopilot.signing_key_file)")
    sign.add_argument("--force", action="store_true", help="with --generate: replace an existing key file")
    sign.add_argument(
        "--owner",
        default="oasis",
        help="with --generate as root: give the key file to this user, the service's (default oasis, if it exists)",
    )
    sign.add_argument("--endpoint", help="pymavlink connection string (default autopilot.endpoint)")
    sign.add_argument("--timeout", type=float, default=10.0, help="seconds to wait for the autopilot")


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
    if args.action == "signing":
        return _signing(cfg, args)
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
        print(
            f"oasis autopilot: no heartbeat from system {cfg.autopilot.target_system} on {endpoint} within "
            f"{args.timeout:g} s",
            file=sys.stderr,
        )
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
            print(
                "all parameters as OASIS needs them"
                if not differ and not missing
                else f"{len(differ)} parameter(s) differ: oasis autopilot params --apply"
            )
            return EXIT_OK if not differ and not missing else EXIT_DIFFERS

        def confirm(c) -> bool:
            if args.yes:
                return True
            answer = input(f"set {c.param.name} from {c.param.text(c.actual)} to {c.param.text()}? [y/N] ")
            return answer.strip().lower() in ("y", "yes")

        done = ap.apply(client, differ, confirm)
        failed = [c for c, value in done if value is None or not c.param.matches(value)]
        for c, value in done:
            print(
                f"{'set' if c not in failed else 'FAILED'} {c.param.name} = "
                f"{'-' if value is None else c.param.text(value)}"
            )
        reboot = [c.param.name for c, _ in done if c.param.reboot and c not in failed]
        if reboot:
            print(
                f"reboot the autopilot for {', '.join(reboot)} to take effect "
                "(QGroundControl: Vehicle Setup -> Parameters -> Tools -> Reboot Vehicle; BlueOS: Autopilot Firmware -> Reboot)"
            )
        left = len(differ) - len(done) + len(failed)
        return EXIT_OK if not left and not missing else EXIT_DIFFERS
    finally:
        conn.close()


def _signing(cfg, args: argparse.Namespace) -> int:
    """``oasis autopilot signing``: the key file, and SETUP_SIGNING with a check that ArduSub signs with it."""
    from drivers.ardusub import signing

    key_file = args.key_file or cfg.autopilot.signing_key_file
    if not key_file:
        print(
            "oasis autopilot signing: no key file: set autopilot.signing_key_file (e.g. /var/lib/oasis/mavlink.key) "
            "or pass --key-file",
            file=sys.stderr,
        )
        return EXIT_CONFIG
    if args.generate:
        try:
            signing.create_key_file(key_file, force=args.force)
        except FileExistsError as exc:
            print(f"oasis autopilot signing: {exc}", file=sys.stderr)
            return EXIT_CONFIG
        owner = give_to_user([Path(key_file)], args.owner)
        print(
            f"wrote {key_file} (32 bytes, mode 0600{', owner ' + owner if owner else ''}). "
            "Next: oasis autopilot signing --provision, then set "
            f'autopilot.signing_key_file = "{key_file}"'
        )
        return EXIT_OK
    try:
        key = signing.load_key(key_file)
    except signing.SigningKeyError as exc:
        print(f"oasis autopilot signing: {exc}", file=sys.stderr)
        return EXIT_CONFIG
    endpoint = args.endpoint or cfg.autopilot.endpoint
    conn = _connect(cfg, endpoint, args.timeout)  # without a key: signed or not, its heartbeats are read
    if conn is None:
        print(
            f"oasis autopilot signing: no heartbeat from system {cfg.autopilot.target_system} on {endpoint}",
            file=sys.stderr,
        )
        return EXIT_UNREACHABLE
    try:
        signing.provision(conn, key, cfg.autopilot.target_system)
        signing.enable(conn, key)
        deadline = time.monotonic() + args.timeout
        next_send = time.monotonic() + 1.0
        while time.monotonic() < deadline:
            conn.recv_match(type="HEARTBEAT", blocking=True, timeout=0.5)
            if signing.counters(conn).get("good", 0) > 0:
                print(
                    f"ArduSub (system {cfg.autopilot.target_system}) signs with the key in {key_file}. "
                    "It keeps the key across reboots; set autopilot.signing_key_file to use it."
                )
                return EXIT_OK
            if time.monotonic() >= next_send:  # a lost datagram: send it again (signed now, as a keyed link wants)
                signing.provision(conn, key, cfg.autopilot.target_system)
                next_send = time.monotonic() + 1.0
        print(
            f"oasis autopilot signing: no HEARTBEAT signed with the new key within {args.timeout:g} s "
            f"(counters {signing.counters(conn)}); ArduSub may hold another key: provision over channel 0 "
            "(BlueOS' router or USB), which accepts unsigned SETUP_SIGNING",
            file=sys.stderr,
        )
        return EXIT_DIFFERS
    finally:
        conn.close()
