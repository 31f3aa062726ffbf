"""``oasis bench demo``: N consecutive live demos (``oasis demo``), each scored, then their spread.

Per run and as median / min / max: APE of the odometry, of the map's estimate and of what was sent to the autopilot
(nav/corrected), the sent stream's RPE, declared resets, consistency-gate switches, landmarks and map
precision/recall; and whether the sent APE stayed within ``--margin`` (10 %) of the odometry's, the issue-11 target.
Each demo writes into ``--out``/run-K (its results.md, results.json, stack log, and with ``--record`` the bus as
MCAP, replayable with ``oasis replay --lockstep`` when a run goes wrong). The live timing differs every run; that
spread is the point. ``--write-docs`` writes the table into docs/RESULTS.md (section ``demo``). State the load.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
from pathlib import Path
from typing import Any

from onboard.harness.eval import results_doc
from onboard.harness.eval.demo import DemoOptions, run_demo

HELP = "N consecutive live demos: odometry / map / sent APE, sent RPE, resets, gate switches, map P/R per run"
PROJECT_ROOT = Path(__file__).resolve().parents[3]


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--runs", type=int, default=5, help="consecutive demos (default 5)")
    p.add_argument("--scenario", default="run3", help="built-in dive or scenario TOML (default run3)")
    p.add_argument("--duration", type=float, default=None, metavar="S", help="simulate only the first S seconds")
    p.add_argument("--scenario-set", dest="scenario_overrides", action="append", default=[], metavar="KEY=VALUE")
    p.add_argument("--out", type=Path, default=Path("out/bench_demo"), metavar="DIR")
    p.add_argument("--record", action="store_true", help="record each demo's bus to DIR/run-K/bus.mcap")
    p.add_argument("--margin", type=float, default=0.10, help="sent APE may exceed the odometry's by this fraction")
    p.add_argument("--write-docs", action="store_true", help="write the table into docs/RESULTS.md (section demo)")


def run_row(results: dict) -> dict[str, Any]:
    """One table row from a demo's results.json."""
    integ = results.get("integrity") or {}
    st, c = integ.get("streams") or {}, integ.get("correction") or {}
    main = next((m for k, m in results.get("methods", {}).items() if k != "odometry"), {})
    mp = main.get("map") or {}

    def ape(key: str) -> float | None:
        return (st.get(key) or {}).get("ape_rmse_m")

    return {
        "odometry_ape": ape("odometry"),
        "map_ape": ape("map"),
        "sent_ape": ape("sent"),
        "sent_rpe": (st.get("sent") or {}).get("rpe_per_m"),
        "odometry_rpe": (st.get("odometry") or {}).get("rpe_per_m"),
        "resets": c.get("resets"),
        "gate_in": c.get("gate_enters"),
        "gate_out": c.get("gate_leaves"),
        "flip_flops": c.get("flip_flops"),
        "landmarks": mp.get("estimated"),
        "precision": mp.get("precision"),
        "recall": mp.get("recall"),
        "wall_s": results.get("wall_s"),
    }


COLUMNS = (
    ("odometry_ape", "odometry APE (m)", "{:.3f}"),
    ("map_ape", "map APE (m)", "{:.3f}"),
    ("sent_ape", "sent APE (m)", "{:.3f}"),
    ("sent_rpe", "sent RPE (m/m)", "{:.3f}"),
    ("odometry_rpe", "odometry RPE (m/m)", "{:.3f}"),
    ("resets", "resets", "{:d}"),
    ("gate_in", "gate in", "{:d}"),
    ("gate_out", "gate out", "{:d}"),
    ("flip_flops", "flip-flops", "{:d}"),
    ("landmarks", "landmarks", "{:d}"),
    ("precision", "precision", "{:.2f}"),
    ("recall", "recall", "{:.2f}"),
)


def _cell(v: Any, fmt: str) -> str:
    if v is None:
        return "–"
    if fmt == "{:d}":
        return str(round(v))
    return fmt.format(v)


def table(rows: list[dict], margin: float) -> tuple[str, bool]:
    """Markdown: one line per run, then median / min / max, and the verdict (sent APE <= (1 + margin) odometry)."""
    head = "| run | " + " | ".join(label for _, label, _ in COLUMNS) + " | sent vs odometry |"
    lines = [head, "|---|" + "---:|" * (len(COLUMNS) + 1)]
    ok_all = bool(rows)
    for i, r in enumerate(rows, 1):
        if r.get("failed"):
            lines.append(f"| {i} | " + " | ".join("–" for _ in COLUMNS) + f" | demo failed ({r['failed']}) |")
            ok_all = False
            continue
        so, ss = r.get("odometry_ape"), r.get("sent_ape")
        verdict = "–"
        if so and ss is not None:
            ok = ss <= (1 + margin) * so
            ok_all &= ok
            verdict = f"{100 * (ss - so) / so:+.0f} % {'ok' if ok else 'WORSE'}"
        else:
            ok_all = False
        lines.append(f"| {i} | " + " | ".join(_cell(r.get(k), f) for k, _, f in COLUMNS) + f" | {verdict} |")
    good = [r for r in rows if not r.get("failed")]
    for name, fn in (("median", statistics.median), ("min", min), ("max", max)):
        cells = []
        for k, _, f in COLUMNS:
            vals = [r[k] for r in good if r.get(k) is not None]
            cells.append(_cell(fn(vals), "{:.3f}" if f == "{:d}" and name == "median" else f) if vals else "–")
        lines.append(f"| {name} | " + " | ".join(cells) + " | |")
    return "\n".join(lines), ok_all


def run(args: argparse.Namespace) -> int:
    rows: list[dict] = []
    for k in range(1, args.runs + 1):
        out = args.out / f"run-{k}"
        opts = DemoOptions(
            scenario=args.scenario,
            scenario_overrides=list(args.scenario_overrides),
            duration_s=args.duration,
            out=out,
            config_file=args.config,
            config_overrides=list(args.overrides),
            figures=False,
            record=out / "bus.mcap" if args.record else None,
        )
        print(f"[bench demo] run {k}/{args.runs} -> {out}", flush=True)
        code = run_demo(opts)
        path = out / "results.json"
        if code != 0 or not path.is_file():
            rows.append({"failed": f"exit {code}"})
            continue
        rows.append(run_row(json.loads(path.read_text(encoding="utf-8"))))
        print(
            f"[bench demo] run {k}: "
            + ", ".join(f"{label} {_cell(rows[-1].get(key), f)}" for key, label, f in COLUMNS[:6]),
            flush=True,
        )
    text, ok = table(rows, args.margin)
    load = os.getloadavg()
    cmd = (
        f"oasis bench demo --runs {args.runs} --scenario {args.scenario}"
        + (f" --duration {args.duration:g}" if args.duration else "")
        + "".join(f" --scenario-set {o}" for o in args.scenario_overrides)
        + "".join(f" --set {o}" for o in args.overrides)
    )
    md = (
        f"`{cmd}` ({args.runs} consecutive live demos; load average {load[0]:.1f} / {load[1]:.1f} / {load[2]:.1f} "
        f"on {os.cpu_count()} cores at the end). APE after SE(3) alignment, RPE per metre; sent = nav/corrected, "
        f"what the MAVLink output sends to ArduSub. Target: sent APE never worse than the odometry's by more than "
        f"{100 * args.margin:.0f} %: **{'met' if ok else 'missed'}**.\n\n" + text + "\n"
    )
    print(md)
    if args.write_docs:
        p = results_doc.write_section(
            PROJECT_ROOT / "docs" / "RESULTS.md", "demo", "## Live demo spread (`oasis bench demo`)\n\n" + md
        )
        print(f"[bench demo] wrote {p}")
    return 0 if ok else 1
