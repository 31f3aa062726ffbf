"""Options and helpers shared by the ``oasis`` subcommands."""

from __future__ import annotations

import argparse
import os
import pwd
from collections.abc import Iterable
from pathlib import Path


def common_options(nested: bool = False) -> argparse.ArgumentParser:
    """Options every subcommand takes. ``nested=True`` for sub-actions (``oasis config show``),
    so that an option given before the action is not reset by the action's defaults."""
    common = argparse.ArgumentParser(add_help=False)
    d = (lambda v: argparse.SUPPRESS) if nested else (lambda v: v)
    common.add_argument(
        "--config",
        "-c",
        metavar="FILE",
        default=d(None),
        help="config file (default: $OASIS_CONFIG, else /etc/oasis/oasis.toml if present, else built-in defaults)",
    )
    common.add_argument(
        "--set",
        dest="overrides",
        action="append",
        default=d([]),
        metavar="KEY=VALUE",
        help="override one config key, e.g. --set sonar.range_m=20 (repeatable)",
    )
    common.add_argument("--verbose", "-v", action="count", default=d(0), help="more log output (-vv for debug)")
    return common


def add_action(sub: argparse._SubParsersAction, name: str, help: str) -> argparse.ArgumentParser:
    """Add a sub-action parser (``oasis bus echo``) that also takes the common options."""
    return sub.add_parser(name, help=help, description=help, parents=[common_options(nested=True)])


def give_to_user(paths: Iterable[Path], user: str) -> str:
    """chown ``paths`` to ``user`` when running as root and the user exists (the service reads them);
    the user's name, or "" when nothing was changed."""
    if os.geteuid() != 0 or not user:
        return ""
    try:
        pw = pwd.getpwnam(user)
    except KeyError:
        return ""
    for p in paths:
        os.chown(p, pw.pw_uid, pw.pw_gid)
    return user
