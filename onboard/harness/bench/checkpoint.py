"""``oasis bench checkpoint``: what state that survives a restart costs (onboard/state.py).

A synthetic mapping dive (onboard/harness/synthetic/mapping.py) runs through the mapper; every
``--every`` keyframes the mapper's checkpoint is taken as the live component takes it (incremental
conversion of the new factors and keyframes on its loop, then npz encoding + fsync), and at the end
a fresh mapper resumes it (one batch iSAM2 rebuild). Also the EKF's checkpoint. Prints the cost per
checkpoint against the size of the graph; ``--write-docs`` puts the table into docs/RESULTS.md
(section ``checkpoint``).
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path

# The modules a benchmark measures are imported inside the functions that run it: `oasis` builds every
# benchmark's parser at start-up (onboard/cli/bench_cmd.py), and importing the stack here would add seconds
# to every command.

HELP = "cost of the EKF and mapper checkpoints (convert, write, resume) against the size of the graph"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--laps", type=float, default=4.0, help="laps of the synthetic dive (default 4: ~750 keyframes)")
    p.add_argument("--every", type=int, default=100, help="checkpoint every N keyframes (default 100)")
    p.add_argument("--seed", type=int, default=1)
    p.add_argument(
        "--write-docs", action="store_true", help="write the table into docs/RESULTS.md (section checkpoint)"
    )


def run(args: argparse.Namespace) -> int:
    import numpy as np

    from onboard.config import OasisConfig
    from onboard.harness.synthetic.mapping import DiveSpec, make_dive
    from onboard.harness.synthetic.nav import run_ekf, simulate
    from onboard.mapping.checkpoint import mapper_state
    from onboard.mapping.mapper import Mapper
    from onboard.nav.ekf import EkfComponent
    from onboard.state import encode_tree

    os.environ["OASIS_DIVE_ID"] = "bench-checkpoint"
    cfg = OasisConfig()
    cfg.run.state_dir = tempfile.mkdtemp(prefix="oasis-bench-ckpt-")
    cfg.run.checkpoint_interval_s = 1e6  # checkpoints taken here, not by the component's own clock
    dive = make_dive(DiveSpec(seed=args.seed, laps=args.laps))
    mapper = Mapper(cfg)
    rows = []
    next_at = args.every
    for stream, _stamp, msg in dive.messages():
        mapper.handle(stream, msg)
        if len(mapper.keyframes) >= next_at:
            next_at += args.every
            t0 = time.perf_counter()
            state = mapper_state(mapper)
            t1 = time.perf_counter()
            data = encode_tree({"state": state})
            t2 = time.perf_counter()
            mapper._store.save(state, 0)
            t3 = time.perf_counter()
            rows.append(
                (
                    len(mapper.keyframes),
                    mapper.isam.getFactorsUnsafe().size(),
                    len(mapper.table.promoted()),
                    1e3 * (t1 - t0),
                    1e3 * (t2 - t1),
                    1e3 * (t3 - t2),
                    len(data) / 1e6,
                )
            )
    t0 = time.perf_counter()
    resumed = Mapper(cfg)
    restore_ms = 1e3 * (time.perf_counter() - t0)
    ekf = EkfComponent(cfg)
    run_ekf(ekf, simulate(20.0, seed=args.seed))
    ekf_ms = []
    for _ in range(20):
        t0 = time.perf_counter()
        ekf.save_checkpoint()
        ekf_ms.append(1e3 * (time.perf_counter() - t0))

    lines = [
        "| keyframes | factors | landmarks | convert on the mapper loop (ms) | npz encode (ms) | "
        "write: encode + fsync + rename (ms) | file (MB) |",
        "|---|---|---|---|---|---|---|",
    ]
    for kf, nf, nl, conv, enc, wr, mb in rows:
        lines.append(f"| {kf} | {nf} | {nl} | {conv:.1f} | {enc:.1f} | {wr:.1f} | {mb:.2f} |")
    text = "\n".join(lines)
    text += (
        f"\n\nResume of the last checkpoint ({len(resumed.keyframes)} keyframes, {len(resumed.table.promoted())} "
        f"landmarks; one batch iSAM2 rebuild): {restore_ms:.0f} ms. EKF checkpoint (write): median "
        f"{np.median(ekf_ms):.1f} ms. The live mapper converts on its loop and writes on a background thread "
        f"every run.checkpoint_interval_s."
    )
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    text += (
        f"\n\nMeasured by `oasis bench checkpoint --laps {args.laps:g} --every {args.every}` (load average {load:.1f})."
    )
    print(text)
    if args.write_docs:
        from onboard.harness.eval.results_doc import write_section

        write_section(
            Path("docs/RESULTS.md"), "checkpoint", "## State that survives a restart: checkpoint cost\n\n" + text
        )
        print("docs/RESULTS.md: section checkpoint written")
    return 0
