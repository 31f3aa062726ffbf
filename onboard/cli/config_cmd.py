"""``oasis config``: print the effective configuration or validate a file."""

from __future__ import annotations

import argparse
import sys

from onboard.cli.common import add_action

# The command's implementation is imported inside run() so that `oasis --help` and every other command start
# fast (docs/architecture.md, CLI layer).

# Commands import their implementation inside the functions: `oasis --help` imports every command module,
# so a top-level import here would slow every oasis command (start-up time).

HELP = "show the effective configuration, or check a config file"


def add_arguments(p: argparse.ArgumentParser) -> None:
    sub = p.add_subparsers(dest="action", metavar="ACTION", required=True)
    show = add_action(sub, "show", "print the effective configuration as commented TOML")
    show.add_argument("--no-comments", action="store_true", help="omit the documentation comments")
    check = add_action(sub, "check", "validate a config file; exit 0 if valid, 2 with the reason if not")
    check.add_argument("file", help="TOML file to validate")


def run(args: argparse.Namespace) -> int:
    from onboard import config

    if args.action == "show":
        cfg = config.load(args.config, args.overrides)
        sys.stdout.write(config.to_toml(cfg, comments=not args.no_comments))
        return 0
    config.load(args.file, args.overrides)  # raises ConfigError, reported by main
    print(f"{args.file}: valid")
    return 0
