"""``oasis security init``: the CA, vehicle and topside certificates for the bus's mutual TLS."""

from __future__ import annotations

import argparse
import sys

from onboard.cli.common import add_action, give_to_user

# The command's implementation is imported inside run() so that `oasis --help` and every other command start
# fast (docs/architecture.md, CLI layer).

# Commands import their implementation inside the functions: `oasis --help` imports every command module,
# so a top-level import here would slow every oasis command (start-up time).

HELP = "create the certificates for the bus's mutual TLS and access control (oasis security init)"
DEFAULT_DIR = "/var/lib/oasis/pki"


def add_arguments(p: argparse.ArgumentParser) -> None:
    sub = p.add_subparsers(dest="action", metavar="ACTION", required=True)
    init = add_action(sub, "init", "generate a CA, a vehicle and a topside certificate (keys mode 0600)")
    init.add_argument("--dir", default=DEFAULT_DIR, metavar="DIR", help=f"where to write them (default {DEFAULT_DIR})")
    init.add_argument(
        "--address",
        action="append",
        default=[],
        metavar="IP_OR_NAME",
        help="an address topside dials the vehicle at (repeatable; 127.0.0.1, ::1, localhost and "
        "192.168.2.2 are always included)",
    )
    init.add_argument("--days", type=int, default=3650, help="validity in days (default 3650)")
    init.add_argument(
        "--force", action="store_true", help="replace an existing set (every topside needs the new files)"
    )
    init.add_argument(
        "--owner",
        default="oasis",
        help="run as root: give the files to this user, the service's (default oasis, if it exists)",
    )


def run(args: argparse.Namespace) -> int:
    from onboard.bus.pki import TOPSIDE_NAME, VEHICLE_NAME, create_pki

    try:
        files = create_pki(args.dir, vehicle_addresses=args.address, days=args.days, force=args.force)
    except FileExistsError as exc:
        print(f"oasis security init: {exc}", file=sys.stderr)
        return 1
    except PermissionError as exc:
        print(f"oasis security init: {exc} (run as root or the oasis user, or pick --dir)", file=sys.stderr)
        return 1
    d = files.directory
    owner = give_to_user([d, *d.iterdir()], args.owner)
    print(
        f"wrote {d}/ca.pem ca.key vehicle.pem vehicle.key topside.pem topside.key (keys mode 0600"
        + (f", owner {owner})" if owner else ")")
    )
    print(f"vehicle CN {VEHICLE_NAME}, topside CN {TOPSIDE_NAME}. Keep ca.key off the vehicle if you can: it")
    print("signs new identities." + ("" if owner else f" The service reads them as its user: chown -R oasis:oasis {d}"))
    print()
    print("# Vehicle: add to /etc/oasis/oasis.toml (the tether address goes in listen)")
    print("[zenoh]")
    print("tls = true")
    print('listen = ["tls/192.168.2.2:7448"]')
    print(f'ca_certificate = "{d}/ca.pem"')
    print(f'certificate = "{d}/vehicle.pem"')
    print(f'private_key = "{d}/vehicle.key"')
    print()
    print(f"# Topside: copy {d}/ca.pem, {d}/topside.pem and {d}/topside.key (keep it 0600), e.g.")
    print(f"#   scp <vehicle>:{d}/{{ca.pem,topside.pem,topside.key}} ~/.config/oasis/   then in the topside config:")
    print("[zenoh]")
    print("tls = true")
    print('ca_certificate = "/home/<you>/.config/oasis/ca.pem"')
    print('certificate = "/home/<you>/.config/oasis/topside.pem"')
    print('private_key = "/home/<you>/.config/oasis/topside.key"')
    print("[monitor]")
    print('connect = ["tls/192.168.2.2:7448"]')
    return 0
