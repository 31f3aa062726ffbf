"""Re-run only the applied map->odom correction (onboard/mapping/correction.py) over a cached mapper output.

The back end is the mapper, then the correction (pipeline.BACKEND). The mapper is the costly part and does not
depend on ``[correction]``; so :func:`mapper_output` runs the mapper once over a dive's cached front end and keeps,
in the order the lockstep pipeline dispatched them, exactly what the correction reads (``nav/odometry``,
``nav/map_correction``) plus the map's own estimate (``nav/map_estimate``, for the score). :func:`replay` then runs
the real :class:`~onboard.mapping.correction.CorrectionComponent` over that file in lockstep (a few seconds for a
whole run) and :func:`score_replay` scores what it sends exactly as ``oasis eval`` does (``trajectory_errors``,
``correction_events``): ``[correction]`` settings compare in seconds per run instead of a back end per setting.
``oasis eval --replay-correction`` (:func:`replay_runs`, :func:`replay_table`) does it for the runs and methods given,
with ``--set correction.KEY=VALUE`` to try a setting.

The cache file is ``<front end stem>-mapper-<digest>.mcap`` next to the front end; the digest covers the front-end
file, the configuration without ``[correction]`` (and the other sections the mapper does not read) and the source
(on disk, pipeline.module_digest) of every module under MAPPER_MODULES except the correction's own, so a changed mapper never hits a
stale entry.
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from onboard.bus.recording import RecordingReader, RecordingWriter
from onboard.config import OasisConfig, asdict
from onboard.harness.eval import pipeline
from onboard.harness.eval.collect import SCORED_STREAMS, Collector
from onboard.harness.eval.metrics import Trajectory
from onboard.harness.eval.score import correction_events, trajectory_errors

CORRECTION_INPUTS = ("nav/odometry", "nav/map_correction")
KEPT = (*CORRECTION_INPUTS, "nav/map_estimate")
MAPPER_MODULES = (
    "onboard.mapping",
    "onboard.bus",
    "onboard.frames",
    "onboard.runtime",
    "onboard.state",
    "onboard.harness.eval.pipeline",
    "onboard.harness.eval.correction_replay",
)
_NOT_MAPPER = ("onboard.mapping.correction",)


def _mapper_digest(frontend: Path, config: OasisConfig) -> str:
    data = asdict(config)
    for k in ("correction", "output", "eval", "zenoh", "run", "service"):
        data.pop(k, None)
    h = hashlib.sha256()
    st = frontend.stat()
    h.update(f"{frontend.name}:{st.st_size}:{st.st_mtime_ns}".encode())
    h.update(json.dumps(data, sort_keys=True).encode())
    h.update(pipeline.module_digest(MAPPER_MODULES, exclude=_NOT_MAPPER).encode())  # minus the correction's own source
    return h.hexdigest()[:12]


def mapper_output(frontend: Path, config: OasisConfig) -> Path:
    """The cached mapper output of a front-end MCAP under ``config`` (made on the first call)."""
    out = frontend.with_name(f"{frontend.stem}-mapper-{_mapper_digest(frontend, config)}.mcap")
    if out.is_file():
        return out
    tmp = pipeline.partial_path(out)
    writer = RecordingWriter(tmp, metadata={"stage": "mapper", "source": frontend.name})

    def keep(stream: str, stamp_ns: int, msg: Any) -> None:
        if stream in KEPT:
            writer.write(stream, msg, log_time_ns=stamp_ns)  # dispatch stamp: replays in the same order

    try:
        mapper = pipeline.make_component("mapper", config)
        with RecordingReader(frontend) as reader:
            t0, t1 = reader.time_range_ns()
            # the mapper's own tick rate, as in the full back end (nav/map_estimate comes from its tick)
            pipeline.run_stage([mapper], reader.decoded(), taps=[keep], start_ns=t0, end_ns=t1)
    except BaseException:
        writer.close()
        tmp.unlink(missing_ok=True)
        raise
    finally:
        writer.close()
    tmp.replace(out)
    return out


@dataclass
class Replay:
    """What the correction sent over a cached mapper output, and the map's estimate beside it."""

    sent: Trajectory
    map_estimate: Trajectory
    odometry: Trajectory
    collector: Collector
    cpu_s: float


def replay(mapper_file: Path, config: OasisConfig) -> Replay:
    """Run the correction component alone (lockstep) over a :func:`mapper_output` file."""
    comp = pipeline.make_component("correction", config)
    col = Collector()
    with RecordingReader(mapper_file) as reader:
        t0, t1 = reader.time_range_ns()
        stats = pipeline.run_stage([comp], reader.decoded(), taps=[col.tap], start_ns=t0, end_ns=t1, tick_hz=10.0)
    return Replay(
        col.trajectory(SCORED_STREAMS["sent"]),
        col.trajectory(SCORED_STREAMS["map"]),
        col.trajectory(SCORED_STREAMS["odometry"]),
        col,
        stats.cpu_s,
    )


def score_replay(rep: Replay, truth: Trajectory, config: OasisConfig) -> dict[str, Any]:
    """The streams' APE/RPE and the correction's events, as ``oasis eval`` reports them for a method."""
    settings = config.eval
    streams = {k: trajectory_errors(truth, rep.collector.trajectory(s), settings) for k, s in SCORED_STREAMS.items()}
    dive_s = (truth.stamps_ns[-1] - truth.stamps_ns[0]) * 1e-9
    return {
        "streams": streams,
        "correction": correction_events(rep.collector.correction_statuses, dive_s, settings.gate_flip_flop_s),
    }


@dataclass
class ReplayRow:
    """One run x method of :func:`replay_runs`: :func:`score_replay`'s streams and events, and the replay's cost."""

    run: str
    method: str
    scores: dict[str, Any]
    cpu_s: float


def replay_runs(opts: Any, log: Callable[[str], None] = print) -> list[ReplayRow]:
    """For each run and (non-visual) method of ``opts`` (runner.EvalOptions; default method +Semantics (PA)): the
    cached front end (made if missing), the cached mapper output (made if missing), then the correction alone."""
    from onboard.harness.eval import dataset, methods, runner  # runner imports the whole evaluation: only here

    chosen, notes = methods.select(opts.methods or ["semantic-pa"])  # raises on an unknown method
    for note in notes:
        log(f"[eval] {note}")
    overrides = list(opts.scenario_overrides)
    if opts.duration_s:
        overrides.append(f"duration_s={opts.duration_s}")
    if opts.seed is not None:
        overrides.append(f"seed={opts.seed}")
    rows: list[ReplayRow] = []
    for raw in opts.runs:
        name = dataset.run_name(raw)
        dive = dataset.load_dive(name, opts.cache, overrides=overrides, log=log, progress=opts.progress)
        dt = runner.dive_truth(dive, opts)
        for method in (m for m in chosen if not m.visual):
            mcfg = method.config(dt.config)
            frontend, _ = runner.frontend_for(dive, mcfg, opts, log)
            rep = replay(mapper_output(frontend, mcfg), mcfg)
            rows.append(ReplayRow(dive.title, method.label, score_replay(rep, dt.truth, mcfg), rep.cpu_s))
    return rows


def _m(v: Any, fmt: str) -> str:
    return "-" if v is None else format(v, fmt)


def replay_table(rows: list[ReplayRow]) -> str:
    """Markdown: APE (m) of the odometry, the map's estimate and the sent stream, the sent APE over the map's, the
    sent RPE over the odometry's, declared resets (per 10 minutes) and gate enters / leaves / flip-flops."""
    out = [
        "| Run | method | odometry APE | map APE | sent APE | sent vs map | sent RPE / odometry's "
        "| resets (/10 min) | gate in / out / flip-flops | replay CPU s |",
        "|---|---|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for r in rows:
        st, ev = r.scores["streams"], r.scores["correction"]
        o, m, s = (st[k]["ape_rmse_m"] for k in ("odometry", "map", "sent"))
        ro, rs = st["odometry"]["rpe_per_m"], st["sent"]["rpe_per_m"]
        rel = None if s is None or not m else s / m - 1.0
        rpe = None if rs is None or not ro else rs / ro
        out.append(
            f"| {r.run} | {r.method} | {_m(o, '.3f')} | {_m(m, '.3f')} | {_m(s, '.3f')} | {_m(rel, '+.1%')} "
            f"| {_m(rpe, '.2f')}x | {ev['resets']} ({ev['resets_per_10min']:.1f}) "
            f"| {ev['gate_enters']} / {ev['gate_leaves']} / {ev['flip_flops']} | {r.cpu_s:.1f} |"
        )
    return "\n".join(out)
