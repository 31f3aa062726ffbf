"""``oasis eval``: the paper's Table II (map precision/recall) and Table III (APE ablation) on simulated dives."""

from __future__ import annotations

import argparse
from pathlib import Path

# The command's implementation is imported inside run() so that `oasis --help` and every other command start
# fast (docs/architecture.md, CLI layer).

# Commands import their implementation inside the functions: `oasis --help` imports every command module,
# so a top-level import here would slow every oasis command (start-up time).

HELP = "evaluate the pipeline on the simulated dives (Runs 1-5): map precision/recall and APE per method, with figures"


def _csv(text: str) -> list[str]:
    return [t for t in (s.strip() for s in text.split(",")) if t]


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--quick",
        action="store_true",
        help="the CI subset: the first 130 s of Run 3, camera 2 Hz, Odometry and +Semantics (PA); "
        "exits 1 when +Semantics does not beat Odometry on APE or its map is below the floors",
    )
    p.add_argument(
        "--runs",
        type=_csv,
        default=None,
        metavar="LIST",
        help="runs to evaluate: 1,3 or run1,run3 or scenario TOML paths (default: all five)",
    )
    p.add_argument(
        "--methods",
        type=_csv,
        default=None,
        metavar="LIST",
        help="odometry, geometric, uncertainty, semantic-pa, semantic-umap, oracle, orb-vo (the ORB visual "
        "odometry baseline; default: all available)",
    )
    p.add_argument(
        "--out",
        type=Path,
        default=Path("out/eval"),
        metavar="DIR",
        help="where results.md, results.json and figures/ go (default out/eval)",
    )
    p.add_argument(
        "--cache",
        type=Path,
        default=Path("out/cache"),
        metavar="DIR",
        help="cache of simulated recordings and front-end outputs (default out/cache)",
    )
    p.add_argument(
        "--duration", type=float, default=None, metavar="S", help="simulate only the first S seconds of each run"
    )
    p.add_argument("--seed", type=int, default=None, help="override the scenarios' random seed")
    p.add_argument(
        "--seeds",
        type=int,
        default=1,
        metavar="N",
        help="evaluate each run with N seeds (consecutive from --seed or the scenario's own); the tables "
        "show the mean and the min-max over the seeds (default 1)",
    )
    p.add_argument(
        "--jobs",
        type=int,
        default=None,
        metavar="N",
        help="worker processes for the runs x seeds x methods (default: the cores; 1 = in this process)",
    )
    p.add_argument(
        "--executor",
        choices=("process", "dask", "ray"),
        default="process",
        help="where the jobs run: worker processes here (default), or a Dask or Ray cluster "
        "(optional packages: pip install 'oasis-slam[cluster]' / ray)",
    )
    p.add_argument(
        "--address",
        default=None,
        metavar="ADDR",
        help="the Dask scheduler or Ray cluster address (default: start a local one)",
    )
    p.add_argument(
        "--scenario-set",
        dest="scenario_overrides",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="override a scenario key, e.g. --scenario-set trajectory.laps=1 (repeatable)",
    )
    p.add_argument(
        "--replay-correction",
        action="store_true",
        help="re-run only the applied correction over the cached mapper outputs of --runs / --methods "
        "(default +Semantics (PA)) and print the sent-vs-map table: seconds per run, for trying "
        "--set correction.KEY=VALUE (front end and mapper are made and cached when missing)",
    )
    p.add_argument("--no-figures", dest="figures", action="store_false", help="tables only")
    p.add_argument("--write-docs", action="store_true", help="also write docs/RESULTS.md and docs/figures/")
    p.add_argument("--no-progress", dest="progress", action="store_false", help="no progress bars")


def run(args: argparse.Namespace) -> int:
    from onboard.harness.eval.runner import EvalOptions, evaluate

    opts = EvalOptions(
        out=args.out,
        cache=args.cache,
        quick=args.quick,
        methods=args.methods,
        duration_s=args.duration,
        seed=args.seed,
        scenario_overrides=args.scenario_overrides,
        config_file=args.config,
        config_overrides=args.overrides,
        figures=args.figures,
        write_docs=args.write_docs,
        progress=args.progress,
        seeds=max(1, args.seeds),
        jobs=args.jobs,
        executor=args.executor,
        address=args.address,
    )
    if args.runs:
        opts.runs = args.runs
    if args.replay_correction:
        from onboard.harness.eval.correction_replay import replay_runs, replay_table

        print(replay_table(replay_runs(opts, log=print)))
        return 0
    code, _ = evaluate(opts)
    return code
