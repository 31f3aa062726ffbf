"""``oasis service``: install the systemd unit and default config; summarise the stack's health."""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
from pathlib import Path

from onboard.cli.common import add_action

# The command's implementation is imported inside run() so that `oasis --help` and every other command start
# fast (docs/architecture.md, CLI layer).

# Commands import their implementation inside the functions: `oasis --help` imports every command module,
# so a top-level import here would slow every oasis command (start-up time).

HELP = "install the systemd service (unit + default config) or summarise the onboard stack's health"


def add_arguments(p: argparse.ArgumentParser) -> None:
    sub = p.add_subparsers(dest="action", metavar="ACTION", required=True)
    inst = add_action(sub, "install", "write /etc/systemd/system/oasis.service and /etc/oasis/oasis.toml")
    inst.add_argument("--dry-run", action="store_true", help="print what would be written, write nothing")
    inst.add_argument("--prefix", default="/", metavar="DIR", help="install under DIR instead of / (packaging, tests)")
    inst.add_argument(
        "--exec",
        dest="exec_path",
        default=None,
        metavar="PATH",
        help="the oasis program the unit runs (default: this installation's)",
    )
    inst.add_argument(
        "--user",
        default="oasis",
        help="the service's system user (default oasis; created if missing, in groups dialout and video)",
    )
    inst.add_argument(
        "--allow-user-writable",
        action="store_true",
        help="install even if a non-root user can modify the program or its venv (root would run it)",
    )
    inst.add_argument("--watchdog", type=int, default=10, metavar="S", help="WatchdogSec= in seconds (default 10)")
    inst.add_argument("--force", action="store_true", help="overwrite an existing /etc/oasis/oasis.toml")
    inst.add_argument("--enable", action="store_true", help="then `systemctl enable --now oasis` (prefix / only)")
    st = add_action(sub, "status", "summarise every unit's health as published on the bus")
    st.add_argument(
        "--connect",
        action="append",
        default=None,
        metavar="ENDPOINT",
        help="vehicle endpoint, e.g. tcp/192.168.2.2:7448 (default: this host's supervisor)",
    )
    st.add_argument(
        "--wait", type=float, default=2.5, metavar="S", help="listen this long (default 2.5 s; health is 1 Hz)"
    )
    st.add_argument("--json", action="store_true", help="print the health messages as JSON")


def run(args: argparse.Namespace) -> int:
    from onboard import config

    cfg = config.load(args.config, args.overrides)
    if args.action == "install":
        return _install(cfg, args)
    return _status(cfg, args)


def _install(cfg, args: argparse.Namespace) -> int:
    from onboard.service import units

    opts = units.UnitOptions(
        exec_path=args.exec_path or units.default_exec_path(), user=args.user, watchdog_s=max(1, int(args.watchdog))
    )
    prefix = Path(args.prefix)
    real = prefix.resolve() == Path("/")
    unsafe = units.unsafe_exec_paths(opts.exec_path)
    if unsafe:
        head = (
            f"ExecStart={opts.exec_path}: code a non-root user can modify (systemd starts it; install OASIS "
            "root-owned, e.g. `sudo python3 -m venv /opt/oasis/.venv && sudo /opt/oasis/.venv/bin/pip install .` "
            "and pass --exec /opt/oasis/.venv/bin/oasis):"
        )
        print(
            ("oasis service install: " if real and not args.allow_user_writable else "warning: ")
            + head
            + "".join(f"\n  {u}" for u in unsafe),
            file=sys.stderr,
        )
        if real and not args.allow_user_writable and not args.dry_run:
            print("refusing (--allow-user-writable overrides)", file=sys.stderr)
            return 1
    if real and not args.dry_run and not units.user_exists(opts.user):
        cmd = units.create_user_command(opts.user, opts.groups)
        if os.geteuid() != 0:
            print(f"the service user {opts.user} does not exist; create it with: sudo {' '.join(cmd)}", file=sys.stderr)
            return 1
        r = subprocess.run(cmd, capture_output=True, text=True)
        if r.returncode != 0:
            print(f"oasis service install: {' '.join(cmd)}: {r.stderr.strip()}", file=sys.stderr)
            return 1
        print(f"created system user {opts.user}: {' '.join(cmd)}")
    files = units.plan_install(prefix, cfg, opts, force=args.force)
    if args.dry_run:
        for f in files:
            verb = {"write": "would write", "overwrite": "would replace", "keep": "would keep (exists)"}[f.action]
            print(f"# --- {verb}: {f.path}")
            if f.action != "keep":
                sys.stdout.write(f.content)
            print()
        return 0
    try:
        for line in units.apply_install(files):
            print(line)
    except PermissionError as exc:
        print(f"oasis service install: {exc} (run as root, or use --prefix)", file=sys.stderr)
        return 1
    if prefix.resolve() == Path("/"):
        rc, out = units.systemctl("daemon-reload")
        if rc == 0:
            print("systemctl daemon-reload: ok")
        else:
            print(f"systemctl daemon-reload: {out}")
        if args.enable:
            rc, out = units.systemctl("enable", "--now", units.UNIT_NAME)
            print(f"systemctl enable --now {units.UNIT_NAME}: {'ok' if rc == 0 else out}")
            return 0 if rc == 0 else 1
        print(f"start it with: systemctl enable --now {units.UNIT_NAME}; logs: journalctl -u oasis -f")
    return 0


def _status(cfg, args: argparse.Namespace) -> int:
    from onboard.bus import Bus
    from onboard.service import status, units

    try:
        zcfg = status.status_zenoh(cfg, args.connect)
    except ValueError as exc:
        print(f"oasis service status: {exc}", file=sys.stderr)
        return 2
    try:
        bus = Bus.open(cfg, zenoh_cfg=zcfg)
    except Exception as exc:  # zenoh.ZError: nothing listens there
        print(
            f"oasis service status: cannot reach the vehicle at {', '.join(zcfg.connect) or zcfg.listen}: {exc}",
            file=sys.stderr,
        )
        return 3
    try:
        snap = status.collect(bus, args.wait)
    finally:
        bus.close()
    if args.json:
        print(json.dumps({name: _as_dict(msg) for name, msg in snap.health.items()}, indent=2, default=str))
    code, lines = status.summarise(snap, status.expected_units(cfg), stale_after_s=cfg.monitor.stale_after_s)
    if not args.json:
        print("\n".join(lines))
        if os.path.exists("/run/systemd/system"):
            rc, out = units.systemctl(
                "show", units.UNIT_NAME, "-p", "ActiveState", "-p", "SubState", "-p", "NRestarts", "-p", "StatusText"
            )
            if rc == 0 and out:
                print("systemd: " + ", ".join(out.splitlines()))
    return code


def _as_dict(msg) -> dict:
    out = {}
    for name in msg.__dataclass_fields__:
        if name == "__msgtype__":
            continue
        value = getattr(msg, name)
        if hasattr(value, "tolist"):
            value = value.tolist()
        elif hasattr(value, "__dataclass_fields__"):
            value = _as_dict(value)
        out[name] = value
    return out
