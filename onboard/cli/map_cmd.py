"""``oasis map``: keep a dive's landmark map for the next dive in the same site (onboard/mapping/prior_map.py)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from onboard.cli.common import add_action

# The command's implementation is imported inside run() so that `oasis --help` and every other command start
# fast (docs/architecture.md, CLI layer).

# Commands import their implementation inside the functions: `oasis --help` imports every command module,
# so a top-level import here would slow every oasis command (start-up time).

HELP = "save the current dive's landmark map, or load one to start the next dive from (returning to a site)"


def add_arguments(p: argparse.ArgumentParser) -> None:
    sub = p.add_subparsers(dest="action", metavar="ACTION", required=True)
    save = add_action(sub, "save", "write the landmarks of the mapper's newest checkpoint (run.state_dir) to FILE")
    save.add_argument("file", metavar="FILE", help="map file to write (npz)")
    save.add_argument(
        "--checkpoint",
        metavar="FILE",
        help="a mapper checkpoint to read instead of the state directory's mapper.ckpt.npz",
    )
    load = add_action(
        sub,
        "load",
        "check FILE and install it as the prior map of the next dive that starts fresh "
        "(same as --set mapper.prior_map=FILE on that run)",
    )
    load.add_argument("file", metavar="FILE", help="map file written by `oasis map save`")
    show = add_action(sub, "show", "print the landmarks of a map file")
    show.add_argument("file", metavar="FILE")


def run(args: argparse.Namespace) -> int:
    from onboard import config
    from onboard.mapping import prior_map
    from onboard.state import decode_tree, state_dir

    cfg = config.load(args.config, args.overrides)
    try:
        if args.action == "save":
            ckpt = Path(args.checkpoint) if args.checkpoint else state_dir(cfg) / "mapper.ckpt.npz"
            try:
                tree = decode_tree(ckpt.read_bytes())
            except FileNotFoundError:
                print(
                    f"oasis map save: no mapper checkpoint at {ckpt} (is `oasis run` running, with run.persist?)",
                    file=sys.stderr,
                )
                return 1
            landmarks = prior_map.landmarks_of_checkpoint(tree)
            prior_map.save_map(Path(args.file), landmarks, source=f"dive {tree.get('dive_id', '?')}")
            print(f"{len(landmarks)} landmarks of dive {tree.get('dive_id', '?')} -> {args.file}")
            return 0
        if args.action == "load":
            target = prior_map.install_map(cfg, Path(args.file))
            print(f"{args.file} installed as {target}: the next dive that does not resume starts from it")
            return 0
        for r in prior_map.load_map(Path(args.file)):
            p = r["position"]
            sig = float(max(r["cov"].diagonal()) ** 0.5)
            emb = r.get("embedding")
            print(
                f"L{r['id']:<4} N {p[0]:8.2f}  E {p[1]:8.2f}  D {p[2]:7.2f}  sigma {sig:.2f} m  "
                f"seen {r.get('count', 0)}  embedding {'-' if emb is None else 'x'.join(map(str, emb.shape))}"
            )
        return 0
    except ValueError as exc:
        print(f"oasis map {args.action}: {exc}", file=sys.stderr)
        return 1
