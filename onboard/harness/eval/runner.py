"""``oasis eval``: the paper's evaluation on the built-in simulated dives.

For each run: simulate the dive offline (cached), run the front end once per embedding (cached),
run the back end once per method (the visual baseline ``orb-vo`` instead runs ORB visual odometry on
the recorded frames, onboard/harness/eval/visual_baseline.py), score APE/RPE and map precision/recall
against the simulator's ground truth, and write Markdown + JSON tables and PNG figures. ``--quick`` is the CI subset: a
truncated Run 3 whose gates fail the command when +Semantics stops beating odometry.
"""

from __future__ import annotations

import dataclasses
import hashlib
import math
import json
import shutil
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from onboard import __version__
from onboard import config as cfgmod
from onboard.bus.recording import RecordingReader
from onboard.config import OasisConfig, apply_overrides, asdict, from_dict
from onboard.frames import RigidTransform
from onboard.harness.eval import audit, dataset, jobs, pipeline, report, results_doc, seeds, visual_baseline
from onboard.harness.eval.collect import SCORED_STREAMS, Collector, TruthArrays
from onboard.harness.eval.methods import BY_KEY, Method, select
from onboard.harness.eval.metrics import Trajectory
from onboard.harness.eval.progress import Progress
from onboard.harness.eval.score import MethodScore, correction_events, score_method, trajectory_errors

PROJECT_ROOT = Path(__file__).resolve().parents[3]

# --- the CI subset ------------------------------------------------------------------------------
# Run 3 cut to its first QUICK_DURATION_S seconds: the start dwell, the whole first lap (it ends at
# 100 s, every one of the 12 objects seen once) and the revisit of the first four objects on the
# second lap, where the loop closures happen that must beat the odometry. It is made as cheap as it
# can be without changing what the pipeline computes: the camera at the 2 Hz perception rate of the
# full runs (with the paper's M1200d, whose 12 deg vertical fan holds an object for only 1-2 frames
# of a pass at 1 Hz, a third of the objects never got the 3 ranged observations a landmark needs)
# and the sonar at the camera's rate (the fusion uses only the ping nearest a frame; nothing else
# reads the sonar), and only the two methods the gates compare. Perception is ~85 % of the cost.
QUICK_RUNS = ("run3",)
QUICK_DURATION_S = 130.0
QUICK_SCENARIO_OVERRIDES = ("camera.offline_rate_hz=2", "sonar.rate_hz=2")
QUICK_METHODS = ("odometry", "semantic-pa")
# Gates (each must hold for the command to pass):
# 1. +Semantics (PA) APE < Odometry APE: the whole point of the SLAM back end.
# 2. +Semantics (PA) map precision >= QUICK_PRECISION_FLOOR.
# 3. +Semantics (PA) map recall >= QUICK_RECALL_FLOOR.
QUICK_PRECISION_FLOOR = 0.8
QUICK_RECALL_FLOOR = 0.6
QUICK_FLOOR_REASON = (
    "precision floor 0.8: the paper's own PA precision on real dives is 0.73-0.86 and the full-run target here is "
    "0.95; a truncated run leaves its newest objects with few observations, so the CI floor sits at the paper's level, "
    "below the target. With the 9-12 landmarks of this subset it allows two false ones, while the failures it exists "
    "to catch fail it: a map with a duplicate of every object (association broken) has precision 0.5, and one with a "
    "false landmark for every third object (background or pool walls taken for objects) 0.75"
)
QUICK_RECALL_REASON = (
    "recall floor 0.6: the truncated run has seen every object on the first lap, but the newest "
    "ones only once and briefly, so not all of them have enough observations to be promoted"
)


@dataclass
class EvalOptions:
    runs: list[str] = field(default_factory=lambda: ["run1", "run2", "run3", "run4", "run5"])
    methods: list[str] | None = None
    out: Path = Path("out/eval")
    cache: Path = Path("out/cache")
    quick: bool = False
    duration_s: float | None = None
    seed: int | None = None
    scenario_overrides: list[str] = field(default_factory=list)
    config_file: str | None = None
    config_overrides: list[str] = field(default_factory=list)
    figures: bool = True
    write_docs: bool = False
    progress: bool = True
    command: str = "oasis eval"
    docs_dir: Path = PROJECT_ROOT / "docs"
    seeds: int = 1  # seeds per run (consecutive from --seed or the scenario's own)
    jobs: int | None = None  # worker processes (None = the cores this process may use; 1 = in process)
    executor: str = "process"  # process, dask or ray (onboard/harness/eval/jobs.py)
    address: str | None = None  # the dask scheduler / ray cluster address (None = a local one)


@dataclass
class RunEvaluation:
    dive: dataset.Dive
    config: OasisConfig
    truth: Trajectory
    objects: TruthArrays | None
    laps: list[tuple[int, int]]
    camera_frames: int
    frontend: dict[str, pipeline.StageStats]
    scores: dict[str, MethodScore]

    def summary(self, settings: Any) -> dict:
        fe_s = sum(s.wall_s for s in self.frontend.values())
        fe_comp: dict[str, float] = {}
        for s in self.frontend.values():
            for k, v in s.component_s.items():
                fe_comp[k] = fe_comp.get(k, 0.0) + v
        duration = (self.truth.stamps_ns[-1] - self.truth.stamps_ns[0]) * 1e-9 if len(self.truth) > 1 else 0.0
        main = self.scores.get("semantic-pa") or next(iter(self.scores.values()), None)
        pa_frontend = self.frontend.get("pa")
        live_cost = (pa_frontend.wall_s if pa_frontend else fe_s) + (main.wall_s if main else 0.0)
        return {
            "title": self.dive.title,
            "description": self.dive.description,
            "scenario_key": self.dive.key,
            "seed": getattr(self.dive.scenario, "seed", None),
            "duration_s": duration,
            "camera_frames": self.camera_frames,
            "objects": len(self.objects) if self.objects is not None else 0,
            "path_length_m": self.truth.path_length_m(),
            "laps": [[int(self.truth.stamps_ns[i]), int(self.truth.stamps_ns[j])] for i, j in self.laps],
            "sim_s": self.dive.generated_s,
            "sim_made": dict(self.dive.made),
            "frontend_s": fe_s,
            "frontend_component_s": fe_comp,
            "frontend_cpu_s": sum(s.cpu_s for s in self.frontend.values()),
            "frontend_cached": all(s.cached for s in self.frontend.values()) if self.frontend else False,
            "frontend_failures": {k: s.failures for k, s in self.frontend.items() if s.failures},
            "frontend_errors": {k: s.last_errors for k, s in self.frontend.items() if s.last_errors},
            "frontend_counts": {k: s.counts for k, s in self.frontend.items()},
            "frontend_status": {k: s.status for k, s in self.frontend.items()},
            "rtf": duration / live_cost if live_cost > 0 else None,
            "methods": {k: s.as_dict() for k, s in self.scores.items()},
        }


class Logger:
    def __init__(self, stream: Any = None) -> None:
        self.stream = stream or sys.stderr

    def __call__(self, text: str) -> None:
        self.stream.write(text + "\n")
        self.stream.flush()


def base_config(dive: dataset.Dive, opts: EvalOptions) -> OasisConfig:
    """The scenario's matching configuration (on the user's file, if any), then ``--set`` overrides."""
    base = cfgmod.load(opts.config_file) if opts.config_file else OasisConfig()
    cfg = dive.scenario.oasis_config(base)
    if opts.config_overrides:
        cfg = from_dict(apply_overrides(asdict(cfg), opts.config_overrides))
    return cfg


def _truth(recording: Path) -> tuple[Trajectory, TruthArrays | None, int]:
    col = Collector(trajectory_streams=("sim/truth_pose",))
    with RecordingReader(recording) as reader:
        frames = reader.streams().get("camera/image", ("", 0))[1]
        for stream, stamp, msg in reader.decoded(list(pipeline.TRUTH_STREAMS)):
            col.tap(stream, stamp, msg)
    return col.trajectory("sim/truth_pose"), col.truth(), int(frames)


def _laps(dive: dataset.Dive, truth: Trajectory) -> list[tuple[int, int]]:
    return dataset.lap_indices(dive.scenario, truth)


def frontend_cache_path(cache: Path, dive: dataset.Dive, cfg: OasisConfig) -> Path:
    h = hashlib.sha256()
    h.update(dive.key.encode())
    h.update(pipeline.config_digest(cfg).encode())
    h.update(repr(cfg.eval.truth_label_min_iou).encode())
    for name in pipeline.FRONTEND:  # import the front end's code, then digest what got loaded
        pipeline.component_module(name)
    h.update(pipeline.frontend_code_digest(PROJECT_ROOT).encode())
    return cache / f"{dive.name}-frontend-{cfg.perception.embedding}-{h.hexdigest()[:12]}.mcap"


def _progress_factory(label: str, enabled: bool) -> Callable[[float], Progress]:
    return lambda recorded_s: Progress(1000, label, recorded_s=recorded_s, enabled=enabled)


@dataclass
class DiveTruth:
    """What a dive's scoring needs besides the back end: its configuration and ground truth."""

    config: OasisConfig
    truth: Trajectory
    objects: TruthArrays | None  # with ``scored`` from the scenario's excluded_from_score flags
    laps: list[tuple[int, int]]
    camera_frames: int


def scored_object_ids(scenario: Any) -> set[int] | None:
    """Ids (= positions in the scenario's object list) of the objects the map score counts; None = all."""
    objs = getattr(scenario, "objects", None)
    if not objs:
        return None
    return {i for i, o in enumerate(objs) if not getattr(o, "excluded_from_score", False)}


def dive_truth(dive: dataset.Dive, opts: EvalOptions) -> DiveTruth:
    cfg = base_config(dive, opts)
    truth, objects, frames = _truth(dive.recording)
    if len(truth) < 2:
        raise RuntimeError(f"{dive.title}: the recording has no ground-truth pose (sim/truth_pose)")
    if objects is not None:
        objects = objects.with_scored(scored_object_ids(dive.scenario))
    return DiveTruth(cfg, truth, objects, _laps(dive, truth), frames)


def frontend_for(
    dive: dataset.Dive, mcfg: OasisConfig, opts: EvalOptions, log: Callable[[str], None]
) -> tuple[Path, pipeline.StageStats]:
    """The front-end MCAP of a dive for a method's configuration: from the cache, or run and cached."""
    emb = mcfg.perception.embedding
    path = frontend_cache_path(opts.cache, dive, mcfg)
    meta = path.with_suffix(".json")
    if path.is_file() and meta.is_file():
        stats = pipeline.StageStats.from_dict(json.loads(meta.read_text()))
        stats.cached = True
        log(f"[eval] {dive.title}: front end ({emb}) from cache {path.name} (measured {stats.wall_s:.0f} s when made)")
    else:
        keep = pipeline.backend_inputs(mcfg) | {"nav/odometry"}
        stats = pipeline.run_frontend(
            dive.recording,
            mcfg,
            path,
            keep,
            end_ns=None,
            progress_factory=_progress_factory(f"{dive.title} front end ({emb})", opts.progress),
        )
        meta.write_text(json.dumps(stats.as_dict(), indent=1))
        _warn_failures(log, f"{dive.title} front end", stats)
    return path, stats


def evaluate_dive(
    dive: dataset.Dive, methods: list[Method], opts: EvalOptions, log: Callable[[str], None]
) -> RunEvaluation:
    dt = dive_truth(dive, opts)
    frontends: dict[str, tuple[Path, pipeline.StageStats]] = {}
    scores: dict[str, MethodScore] = {}
    for method in methods:
        if method.visual:
            scores[method.key] = score_visual(dive, method, dt, log)
            continue
        mcfg = method.config(dt.config)
        emb = mcfg.perception.embedding
        if emb not in frontends:
            frontends[emb] = frontend_for(dive, mcfg, opts, log)
        scores[method.key] = score_backend(dive, method, dt, frontends[emb][0], opts, log)
    log_frontend_audit(dive, dt, methods, {k: v[1] for k, v in frontends.items()}, scores, log)
    return RunEvaluation(
        dive,
        dt.config,
        dt.truth,
        dt.objects,
        dt.laps,
        dt.camera_frames,
        {k: v[1] for k, v in frontends.items()},
        scores,
    )


def sonar_apertures_rad(scenario: Any) -> tuple[float, float] | None:
    """(horizontal, vertical) nominal aperture (rad) of a scenario's simulated sonar, or None (not simulated)."""
    try:  # imported here: a missing simulator only leaves the fan counts out (as in dataset._sim)
        from onboard.harness.sim.sonar import MODES
    except ImportError:
        return None
    son = getattr(scenario, "sonar", None)
    mode = MODES.get((str(getattr(son, "model", "")), int(getattr(son, "frequency_mode", 0) or 0)))
    return None if mode is None else (math.radians(mode[0]), math.radians(mode[1]))


def log_frontend_causes(
    dive: dataset.Dive, dt: DiveTruth, cfg: OasisConfig, stats: pipeline.StageStats, log: Callable[[str], None]
) -> dict | None:
    """Where the front end lost each scored object (audit.frontend_causes), logged; None when the front end holds no
    per-object truth counts (a real dive, or a front end cached before they were recorded)."""
    if not stats.truth or dt.objects is None:
        return None
    keep = dt.objects.scored_mask
    ids = [int(i) for i, k in zip(dt.objects.ids, keep) if k]
    window = (cfg.fusion.range_min_m, min(cfg.fusion.range_max_m, cfg.sonar.range_m))
    fan = None
    apertures = sonar_apertures_rad(dive.scenario)
    if apertures is not None:
        b_T_s = RigidTransform.from_config(cfg.frames.body_T_sonar)
        fan = {
            i: tuple(
                None  # a front end cached before discovered stamps were recorded
                if key == "discovered_ns" and key not in stats.truth.get(str(i), {"discovered_ns": []})
                else audit.frames_in_fan(
                    stats.truth.get(str(i), {}).get(key, []),
                    p,
                    dt.truth.stamps_ns,
                    dt.truth.positions,
                    dt.truth.quats_wxyz,
                    b_T_s,
                    apertures,
                    window,
                )
                for key in ("visible_ns", "discovered_ns")
            )
            for i, p in zip(ids, dt.objects.positions[keep])
        }
    fe = audit.frontend_causes(
        stats.truth, ids, dt.objects.positions[keep], dt.truth.stamps_ns, dt.truth.positions, window, fan
    )
    names = {int(i): str(n) for i, n in zip(dt.objects.ids, dt.objects.class_names)}
    log(f"[eval] {dive.title} {cfg.perception.embedding} {audit.frontend_summary(fe, names)}")
    return fe


def log_frontend_audit(
    dive: dataset.Dive,
    dt: DiveTruth,
    methods: list[Method],
    frontends: dict[str, pipeline.StageStats],
    scores: dict[str, MethodScore],
    log: Callable[[str], None],
) -> None:
    """Per front end, where it lost each scored object; per method, the objects the front end ranged that never reached
    its back end (dropped between, stage d)."""
    for emb, stats in frontends.items():
        mcfg = next((m.config(dt.config) for m in methods if not m.visual and m.embedding == emb), dt.config)
        fe = log_frontend_causes(dive, dt, mcfg, stats, log)
        if fe is None:
            continue
        ranged = {r["id"] for r in fe["objects"] if r["stage"] == "ranged"}
        for m in methods:
            sc = scores.get(m.key)
            if m.visual or m.embedding != emb or sc is None or not sc.causes:
                continue
            dropped = [o for o in sc.causes.get("never_ranged_ids", []) if o in ranged]
            log(
                f"[eval] {dive.title} {m.label:<20} ranged by the front end but no measurement at the back end: "
                f"{len(dropped)}" + (f" ({', '.join(f'#{o}' for o in dropped)})" if dropped else "")
            )


def score_visual(dive: dataset.Dive, method: Method, dt: DiveTruth, log: Callable[[str], None]) -> MethodScore:
    """The visual baseline (orb-vo) on the dive's recorded frames: no front end, no map."""
    return visual_baseline.score_visual(method.key, method.label, dive.recording, dt.config, dt.truth, log, dive.title)


def score_backend(
    dive: dataset.Dive, method: Method, dt: DiveTruth, path: Path, opts: EvalOptions, log: Callable[[str], None]
) -> MethodScore:
    """Run one method's back end on a front-end MCAP and score it (APE/RPE, map, association audit)."""
    cfg, truth, objects, settings = dt.config, dt.truth, dt.objects, dt.config.eval
    mcfg = method.config(cfg)
    col = Collector()
    audits: list[audit.AssociationAudit | None] = []
    traces: list[audit.BackendTrace | None] = []
    scored_ids = scored_object_ids(dive.scenario)

    def inspect(comps: list) -> None:
        audits.append(audit.audit_components(comps, scored_ids, settings.include_tentative))
        traces.append(audit.trace_components(comps))

    stats = pipeline.run_backend(
        path,
        mcfg,
        [col.tap],
        progress_factory=_progress_factory(f"{dive.title} {method.label}", opts.progress),
        inspect=inspect,
    )
    _warn_failures(log, f"{dive.title} {method.label}", stats)
    est = col.trajectory(method.trajectory_stream)
    sc = score_method(method.key, method.label, truth, est, col.landmarks(), objects, settings)
    sc.association = audits[0].as_dict() if audits and audits[0] is not None else {}
    if traces and traces[0] is not None and objects is not None:
        ids = [int(i) for i in objects.ids]
        scored = [i for i, keep in zip(ids, objects.scored_mask) if keep]
        sc.causes = audit.map_causes(
            traces[0], scored, sc.landmarks.ids.tolist(), sc.match.labels, [ids[c] for _, c in sc.match.pairs]
        )
    sc.streams = {k: trajectory_errors(truth, col.trajectory(s), settings) for k, s in SCORED_STREAMS.items()}
    dive_s = (truth.stamps_ns[-1] - truth.stamps_ns[0]) * 1e-9
    sc.correction = correction_events(col.correction_statuses, dive_s, settings.gate_flip_flop_s)
    sc.wall_s = stats.wall_s
    sc.cpu_s = stats.cpu_s
    sc.component_s = stats.component_s
    sc.failures = stats.failures
    sc.status = stats.status
    if stats.failures:
        sc.notes.append(
            "component failures: "
            + ", ".join(f"{k} {v}x ({stats.last_errors.get(k, '')})" for k, v in stats.failures.items())
        )
    log(
        f"[eval] {dive.title} {method.label:<20} APE {_f(sc.ape.rmse if sc.ape else None)} m  "
        f"P/R {sc.match.precision:.2f}/{sc.match.recall:.2f}  landmarks {sc.match.n_estimated} "
        f"(objects {sc.match.n_truth}, duplicates {sc.match.duplicates})  {stats.wall_s:.1f} s"
    )
    log(f"[eval] {dive.title} {method.label:<20} {sent_summary(sc.as_dict())}")
    if sc.association:
        log(f"[eval] {dive.title} {method.label:<20} {association_summary(sc.association)}")
    if sc.causes:
        log(f"[eval] {dive.title} {method.label:<20} {audit.causes_summary(sc.causes)}")
    return sc


def association_summary(a: dict) -> str:
    """One line of the association audit (onboard/harness/eval/audit.py)."""
    return (
        f"association: {a['merged_landmarks']} wrong-object merges ({a['merged_observations']} of "
        f"{a['observations']} observations), {a['duplicate_landmarks']} duplicates ({a['split_objects']} objects "
        f"split), {a['phantom_landmarks']} phantoms, {a['distractor_landmarks']} on distractors"
    )


def sent_summary(m: dict) -> str:
    """One line: APE and RPE of the odometry, the map's estimate and the sent stream; resets and gate switches."""
    st, c = m.get("streams") or {}, m.get("correction") or {}

    def pair(key: str) -> str:
        e = st.get(key) or {}
        rpe = e.get("rpe_per_m")
        return f"{key} APE {_f(e.get('ape_rmse_m')).strip()} m RPE {'–' if rpe is None else f'{rpe:.3f}'}"

    rate = c.get("resets_per_10min")
    return (
        ", ".join(pair(k) for k in ("odometry", "map", "sent"))
        + f"; resets {c.get('resets', 0)} ({'–' if rate is None else f'{rate:.1f}'}/10 min), gate in/out "
        f"{c.get('gate_enters', 0)}/{c.get('gate_leaves', 0)}, flip-flops {c.get('flip_flops', 0)}"
    )


def _f(v: float | None) -> str:
    return "  –  " if v is None else f"{v:5.2f}"


def _warn_failures(log: Callable[[str], None], what: str, stats: pipeline.StageStats) -> None:
    for name, n in stats.failures.items():
        log(f"[eval] WARNING {what}: component {name} failed {n} times; last: {stats.last_errors.get(name, '')}")
    if "_frontend" in stats.last_errors:
        log(f"[eval] WARNING {what}: {stats.last_errors['_frontend']}")


def quick_gates(results: dict) -> list[dict]:
    """The CI gates of ``--quick`` on every evaluated run."""
    gates = []
    for r in results["runs"].values():
        m = r["methods"]
        sem, odo = m.get("semantic-pa"), m.get("odometry")
        if sem is None or odo is None:
            gates.append({"ok": False, "text": f"{r['title']}: +Semantics (PA) and Odometry must both be evaluated"})
            continue
        a_s, a_o = sem["ape_rmse_m"], odo["ape_rmse_m"]
        ok = a_s is not None and a_o is not None and a_s < a_o
        gates.append(
            {
                "ok": ok,
                "text": f"{r['title']}: +Semantics (PA) APE {_f(a_s).strip()} m < Odometry APE {_f(a_o).strip()} m",
            }
        )
        p, rec = sem["map"]["precision"], sem["map"]["recall"]
        gates.append(
            {
                "ok": p >= QUICK_PRECISION_FLOOR,
                "text": f"{r['title']}: +Semantics (PA) map precision {p:.2f} >= {QUICK_PRECISION_FLOOR} "
                f"({QUICK_FLOOR_REASON})",
            }
        )
        gates.append(
            {
                "ok": rec >= QUICK_RECALL_FLOOR,
                "text": f"{r['title']}: +Semantics (PA) map recall {rec:.2f} >= {QUICK_RECALL_FLOOR} "
                f"({QUICK_RECALL_REASON})",
            }
        )
        rpe = [g for g in sent_targets(r["title"], sem, QUICK_SENT_RPE_FACTOR) if "sent RPE" in g["text"]]
        gates += rpe or [{"ok": False, "text": f"{r['title']}: the sent stream's RPE could not be computed"}]
    return gates


SENT_RPE_FACTOR = 1.5  # issue 11: RPE of the sent stream at most 1.5x the odometry's
# the --quick CI floor: the 130 s subset is dominated by the first convergence onto the map (on full Run 3 the
# sent RPE is 1.4x), and one fresh clone measured 0.034 vs 0.022 m/m (1.55x) on code that passed 1.5x in another;
# a sent stream that carries the map estimate's jumps (3-4x the odometry's) still fails it
QUICK_SENT_RPE_FACTOR = 2.0
SENT_APE_MARGIN = 0.10  # its APE within 10 % of the map estimate's
RESETS_PER_10MIN_MAX = 1.0


def sent_targets(title: str, m: dict, rpe_factor: float = SENT_RPE_FACTOR) -> list[dict]:
    """Issue 11's targets for the stream sent to the autopilot, on one method's scores."""
    st, c = m.get("streams") or {}, m.get("correction") or {}
    odo, mp, sent = st.get("odometry") or {}, st.get("map") or {}, st.get("sent") or {}
    out = []
    r_s, r_o = sent.get("rpe_per_m"), odo.get("rpe_per_m")
    if r_s is not None and r_o:
        out.append(
            {
                "ok": r_s <= rpe_factor * r_o,
                "text": f"{title}: sent RPE {r_s:.3f} <= {rpe_factor:g} x odometry RPE {r_o:.3f} m/m",
            }
        )
    a_s, a_m = sent.get("ape_rmse_m"), mp.get("ape_rmse_m")
    if a_s is not None and a_m:
        out.append(
            {
                "ok": a_s <= (1 + SENT_APE_MARGIN) * a_m,
                "text": f"{title}: sent APE {a_s:.2f} m within {100 * SENT_APE_MARGIN:.0f} % of the map estimate's "
                f"{a_m:.2f} m ({100 * (a_s - a_m) / a_m:+.0f} %)",
            }
        )
    rate = c.get("resets_per_10min")
    if rate is not None:
        out.append(
            {
                "ok": rate <= RESETS_PER_10MIN_MAX,
                "text": f"{title}: {c.get('resets', 0)} declared resets = {rate:.1f} per 10 min <= {RESETS_PER_10MIN_MAX:g}",
            }
        )
        out.append(
            {
                "ok": c.get("flip_flops", 0) == 0,
                "text": f"{title}: {c.get('flip_flops', 0)} gate flip-flops (gate in/out {c.get('gate_enters', 0)}/"
                f"{c.get('gate_leaves', 0)})",
            }
        )
    return out


def run_cost(r: dict) -> dict:
    """What one evaluated run cost to make from scratch: simulation, front end and every back end, in
    wall and process CPU seconds (from the measurements taken when the cached parts were made)."""
    sim = r.get("sim_made") or {}
    be_wall = sum(m.get("wall_s") or 0.0 for m in r["methods"].values())
    be_cpu = sum(m.get("cpu_s") or 0.0 for m in r["methods"].values())
    parts = (sim.get("cpu_s"), r.get("frontend_cpu_s"), be_cpu)
    # a part cached by an older version has no CPU measurement: then the total is unknown, not smaller
    cpu = sum(parts) if all(parts) else None
    wall = (sim.get("wall_s") or 0.0) + (r.get("frontend_s") or 0.0) + be_wall
    dur = r.get("duration_s") or 0.0
    return {
        "sim_cpu_s": sim.get("cpu_s"),
        "frontend_cpu_s": r.get("frontend_cpu_s"),
        "backend_cpu_s": be_cpu,
        "cpu_s": cpu,
        "wall_s": wall,
        "cpu_per_recorded_s": cpu / dur if cpu and dur > 0 else None,
    }


def cost_estimate(results: dict, all_runs: dict[str, float]) -> dict | None:
    """CPU seconds for evaluating every built-in run with the evaluated methods, extrapolated from the
    evaluated runs' CPU per recorded second (``all_runs``: run name -> recorded seconds)."""
    rates = [run_cost(r)["cpu_per_recorded_s"] for r in results["runs"].values()]
    rates = [x for x in rates if x]
    if not rates or not all_runs:
        return None
    rate = sum(rates) / len(rates)
    total = sum(all_runs.values())
    return {"cpu_per_recorded_s": rate, "recorded_s": total, "cpu_s": rate * total, "runs": dict(all_runs)}


def targets(results: dict) -> list[dict]:
    """The project's stated targets (issue 14), checked on every evaluated run (means over seeds); reported, not
    gated: +Semantics (PA) map precision and recall >= 0.95; APE at least 40 % below odometry on the DVL runs; on the
    absolute-fix run (Run 5) APE below the fix-only trajectory by more than the paper's margin (0.58 -> 0.56 m)."""
    out = []
    paper_margin = 1.0 - 0.56 / 0.58
    for run, r in results["runs"].items():
        sem, odo = r["methods"].get("semantic-pa"), r["methods"].get("odometry")
        if not sem:
            continue
        p, rec = sem["map"]["precision"], sem["map"]["recall"]
        out.append(
            {
                "ok": p >= 0.95 and rec >= 0.95,
                "text": f"{r['title']}: +Semantics (PA) precision {p:.2f} and recall {rec:.2f} >= 0.95 "
                "(paper PA: 0.41-0.86 / 0.60-1.0)",
            }
        )
        if run in ("run3", "run4"):  # issue 11: what is sent to the autopilot
            out += sent_targets(r["title"], sem)
        a_s, a_o = sem["ape_rmse_m"], (odo or {}).get("ape_rmse_m")
        if a_s is None or not a_o:
            continue
        change = (a_s - a_o) / a_o
        if run == "run5":
            out.append(
                {
                    "ok": -change > paper_margin,
                    "text": f"{r['title']}: +Semantics (PA) APE {a_s:.2f} m below the fix-only {a_o:.2f} m by more "
                    f"than the paper's {100 * paper_margin:.1f} % ({100 * change:+.1f} %; paper 0.58 -> 0.56 m)",
                }
            )
        else:
            out.append(
                {
                    "ok": a_s <= 0.6 * a_o,
                    "text": f"{r['title']}: +Semantics (PA) APE {a_s:.2f} m at least 40 % below Odometry {a_o:.2f} m "
                    f"({100 * change:+.0f} %)",
                }
            )
    return out


def _figures(ev: RunEvaluation, fig_dir: Path) -> list[Path]:
    from onboard.harness.eval import plots  # matplotlib: optional extra (plots)

    out = []
    series = []
    for key in ("odometry", "semantic-pa", "semantic-umap", "orb-vo"):
        s = ev.scores.get(key)
        if s is not None and s.ape is not None:
            series.append((key, s.label, s.ape.aligned_est))
    name = ev.dive.name
    out.append(
        plots.plot_trajectories(
            fig_dir / f"{name}_trajectory.png",
            ev.truth,
            series,
            ev.laps,
            f"{ev.dive.title}: trajectories (aligned, SE(3))",
        )
    )
    objs = ev.objects.positions if ev.objects is not None else []
    names = ev.objects.class_names if ev.objects is not None else []
    mapped = [s for s in ev.scores.values() if not (s.method in BY_KEY and BY_KEY[s.method].visual)]  # no map from a VO
    for s in mapped:
        key = s.method
        out.append(
            plots.plot_map(
                fig_dir / f"{name}_map_{key}.png", objs, names, s, ev.truth, f"{ev.dive.title}: map, {s.label}"
            )
        )
    if mapped:
        out.append(plots.plot_pr_vs_radius(fig_dir / f"{name}_pr_radius.png", mapped, ev.dive.title))
    for s in ev.scores.values():
        if s.visual:
            out.append(
                plots.plot_vo_tracking(
                    fig_dir / f"{name}_tracking_{s.method}.png", s.visual, ev.config.vo.min_inliers, ev.dive.title
                )
            )
    return out


def dive_plan(opts: EvalOptions, overrides: list[str]) -> list[tuple[str, list[str]]]:
    """(run name, scenario overrides) of every dive to evaluate: each run with each of its seeds."""
    plan = []
    for raw in opts.runs:
        name = dataset.run_name(raw)
        own = dataset.scenario_seed(name, overrides) if opts.seeds > 1 and opts.seed is None else 0
        for seed in jobs.seed_values(opts.seeds, opts.seed, own):
            plan.append((name, list(overrides) + ([f"seed={seed}"] if seed is not None else [])))
    return plan


def _worker_log() -> Logger:
    return Logger()


def simulate_job(item: tuple[str, list[str], EvalOptions]) -> str:
    """Worker: make sure a dive's recording is in the cache; returns its path."""
    name, overrides, opts = item
    return str(dataset.load_dive(name, opts.cache, overrides=overrides, log=_worker_log(), progress=False).recording)


def frontend_job(item: tuple[str, list[str], str, EvalOptions]) -> tuple[str, pipeline.StageStats]:
    """Worker: the front end of a dive for a method's embedding (cached)."""
    name, overrides, method_key, opts = item
    dive = dataset.load_dive(name, opts.cache, overrides=overrides, log=_worker_log(), progress=False)
    mcfg = BY_KEY[method_key].config(base_config(dive, opts))
    path, stats = frontend_for(dive, mcfg, opts, _worker_log())
    return str(path), stats


def backend_job(item: tuple[str, list[str], str, str, EvalOptions]) -> MethodScore:
    """Worker: one method's back end on a dive's cached front end, scored."""
    name, overrides, method_key, frontend, opts = item
    dive = dataset.load_dive(name, opts.cache, overrides=overrides, log=_worker_log(), progress=False)
    if BY_KEY[method_key].visual:
        return score_visual(dive, BY_KEY[method_key], dive_truth(dive, opts), _worker_log())
    return score_backend(dive, BY_KEY[method_key], dive_truth(dive, opts), Path(frontend), opts, _worker_log())


def evaluate_parallel(
    plan: list[tuple[str, list[str]]],
    methods: list[Method],
    opts: EvalOptions,
    n_jobs: int,
    log: Callable[[str], None] | None = None,
) -> list[RunEvaluation]:
    """Every dive x method of ``plan`` as jobs on ``opts.executor``: the simulations, then the front ends
    (one per dive and embedding), then the back ends; the same functions as the serial path, so the
    same results."""
    wopts = dataclasses.replace(opts, progress=False)
    firsts = {}
    for m in methods:
        if not m.visual:  # the visual baseline reads the recording, not a front end
            firsts.setdefault(m.embedding, m.key)
    with jobs.executor(opts.executor, n_jobs, opts.address) as pmap:
        pmap(simulate_job, [(n, ov, wopts) for n, ov in plan])
        fe_items = [(n, ov, key, wopts) for n, ov in plan for key in firsts.values()]
        fes = pmap(frontend_job, fe_items)
        fe_of = {(i // len(firsts), BY_KEY[item[2]].embedding): fe for i, (item, fe) in enumerate(zip(fe_items, fes))}
        be_items = [
            (n, ov, m.key, "" if m.visual else fe_of[(i, m.embedding)][0], wopts)
            for i, (n, ov) in enumerate(plan)
            for m in methods
        ]
        scores = pmap(backend_job, be_items)
    out = []
    for i, (name, ov) in enumerate(plan):
        dive = dataset.load_dive(name, opts.cache, overrides=ov, log=None, progress=False)
        dt = dive_truth(dive, opts)
        frontends = {emb: fe_of[(i, emb)][1] for emb in firsts}
        per = {m.key: scores[i * len(methods) + k] for k, m in enumerate(methods)}
        log_frontend_audit(dive, dt, methods, frontends, per, log or Logger())
        out.append(RunEvaluation(dive, dt.config, dt.truth, dt.objects, dt.laps, dt.camera_frames, frontends, per))
    return out


def evaluate(opts: EvalOptions, log: Callable[[str], None] | None = None) -> tuple[int, dict]:
    """Run the evaluation; returns (exit code, results dict). Writes into ``opts.out``."""
    log = log or Logger()
    if opts.quick:
        opts.runs = list(QUICK_RUNS) if opts.runs == EvalOptions().runs else opts.runs
        opts.methods = opts.methods or list(QUICK_METHODS)
        opts.duration_s = opts.duration_s or QUICK_DURATION_S
        opts.scenario_overrides = list(QUICK_SCENARIO_OVERRIDES) + list(opts.scenario_overrides)
    methods, notes = select(opts.methods)
    for n in notes:
        log(f"[eval] {n}")
    problems = pipeline.check_components()
    try:
        dataset.builtin_runs()
    except pipeline.MissingComponent as exc:
        problems.insert(0, str(exc))
    if problems:
        log("[eval] cannot run the evaluation, pipeline pieces are missing:")
        for p in problems:
            log(f"[eval]   - {p}")
        return 2, {"error": "missing components", "problems": problems}
    overrides = list(opts.scenario_overrides)
    if opts.duration_s:
        overrides.append(f"duration_s={opts.duration_s}")
    plan = dive_plan(opts, overrides)
    if opts.seed is not None:
        overrides.append(f"seed={opts.seed}")
    opts.out.mkdir(parents=True, exist_ok=True)
    fig_dir = opts.out / "figures"
    evaluations: list[RunEvaluation] = []
    results: dict = {
        "oasis_version": __version__,
        "quick": opts.quick,
        "seed": opts.seed,
        "duration_limit_s": opts.duration_s,
        "settings": {},
        "notes": notes + ([QUICK_FLOOR_REASON, QUICK_RECALL_REASON] if opts.quick else []),
        "methods": [
            {
                "key": m.key,
                "label": m.label,
                "association": m.association,
                "embedding": m.embedding,
                "trajectory": m.trajectory_stream,
                "kind": m.kind,
            }
            for m in methods
        ],
        "runs": {},
    }
    figures: dict[str, list[str]] = {}
    t0 = time.perf_counter()
    n_jobs = opts.jobs or jobs.default_jobs()
    results["execution"] = {
        "executor": opts.executor if n_jobs > 1 or opts.executor != "process" else "serial",
        "jobs": n_jobs,
        "seeds": opts.seeds,
    }
    if n_jobs <= 1 and opts.executor == "process":
        all_evs = []
        for name, dive_overrides in plan:
            dive = dataset.load_dive(name, opts.cache, overrides=dive_overrides, log=log, progress=opts.progress)
            all_evs.append(evaluate_dive(dive, methods, opts, log))
    else:
        log(f"[eval] {len(plan)} dives x {len(methods)} methods on {n_jobs} {opts.executor} workers")
        all_evs = evaluate_parallel(plan, methods, opts, n_jobs, log)
    by_run: dict[str, list[RunEvaluation]] = {}
    for ev in all_evs:
        by_run.setdefault(ev.dive.name, []).append(ev)
    for _name, evs in by_run.items():
        ev = evs[0]
        evaluations.append(ev)
        results["settings"] = asdict(ev.config.eval)
        if any(m.visual for m in methods):
            results["vo_settings"] = asdict(ev.config.vo)
        summaries = [e.summary(e.config.eval) for e in evs]
        results["runs"][ev.dive.name] = seeds.combine(summaries) if len(summaries) > 1 else summaries[0]
        dive = ev.dive
        if opts.figures:
            try:
                from onboard.harness.eval import plots  # matplotlib: optional extra (plots)

                if plots.available():
                    figures[dive.name] = [str(p.relative_to(opts.out)) for p in _figures(ev, fig_dir)]
                else:
                    log("[eval] matplotlib is not installed (pip install 'oasis-slam[plots]'): no figures")
            except Exception as exc:  # noqa: BLE001 - a plotting problem must not lose the tables
                log(f"[eval] WARNING figures for {dive.title} failed: {exc.__class__.__name__}: {exc}")
    if opts.figures and evaluations:
        from onboard.harness.eval import plots  # matplotlib: optional extra (plots)

        if plots.available():
            table = {
                r["title"]: {k: v["ape_rmse_m"] for k, v in r["methods"].items()} for r in results["runs"].values()
            }
            p = plots.plot_ape_summary(fig_dir / "ape_summary.png", table, {m.key: m.label for m in methods})
            figures["summary"] = [str(p.relative_to(opts.out))]
    results["wall_s"] = time.perf_counter() - t0
    for r in results["runs"].values():
        r["cost"] = run_cost(r)
    if not opts.quick:
        try:
            all_runs = {n: dataset.run_duration_s(n, overrides) for n in dataset.builtin_runs()}
        except Exception:  # noqa: BLE001 - an estimate only
            all_runs = {}
        results["cost_estimate"] = cost_estimate(results, all_runs)
    code = 0
    results["targets"] = targets(results)
    if opts.quick:
        results["gates"] = quick_gates(results)
        code = 0 if all(g["ok"] for g in results["gates"]) else 1
    md = report.render_markdown(results, figures, command=_command_line(opts))
    report.write_json(opts.out / "results.json", results)
    (opts.out / "results.md").write_text(md, encoding="utf-8")
    if opts.write_docs:
        write_docs(results, figures, opts)
    print(md)
    log(
        f"[eval] wrote {opts.out / 'results.md'}, {opts.out / 'results.json'} and {sum(map(len, figures.values()))} "
        f"figures in {results['wall_s']:.0f} s"
    )
    for g in results.get("gates", []):
        log(f"[eval] gate {'PASS' if g['ok'] else 'FAIL'}: {g['text']}")
    return code, results


def _command_line(opts: EvalOptions) -> str:
    """The command that regenerates these results."""
    parts = [opts.command]
    if opts.quick:
        parts.append("--quick")
    else:
        if opts.runs != EvalOptions().runs:
            parts.append("--runs " + ",".join(opts.runs))
        if opts.methods:
            parts.append("--methods " + ",".join(opts.methods))
        if opts.duration_s:
            parts.append(f"--duration {opts.duration_s:g}")
    if opts.seed is not None:
        parts.append(f"--seed {opts.seed}")
    if opts.seeds > 1:
        parts.append(f"--seeds {opts.seeds}")
    quick_defaults = list(QUICK_SCENARIO_OVERRIDES) if opts.quick else []
    parts += [f"--scenario-set {o}" for o in opts.scenario_overrides if o not in quick_defaults]
    parts += [f"--set {o}" for o in opts.config_overrides]
    return " ".join(parts)


def write_docs(results: dict, figures: dict[str, list[str]], opts: EvalOptions) -> Path:
    """docs/RESULTS.md with the tables, and the figures copied to docs/eval/ (figures of earlier
    evaluations that this one did not make are removed there, so the page and the folder agree)."""
    docs = opts.docs_dir
    dst_dir = docs / "eval"
    dst_dir.mkdir(parents=True, exist_ok=True)
    rel: dict[str, list[str]] = {}
    made = set()
    for run, paths in figures.items():
        for p in paths:
            src = opts.out / p
            shutil.copyfile(src, dst_dir / src.name)
            made.add(src.name)
            rel.setdefault(run, []).append(f"eval/{src.name}")
    for old in dst_dir.glob("*.png"):
        if old.name not in made:
            old.unlink()
    intro = (
        "Written by `oasis eval --write-docs` (the exact command is the first line below the metrics): the simulated "
        "replicas of the paper's dives (onboard/harness/sim/scenarios), full pipeline in lockstep replay, one back "
        "end per data-association method, scored against the simulator's ground truth. APE: translation RMSE after "
        "SE(3) Umeyama alignment; RPE: translation error per metre travelled; precision and recall: one-to-one "
        "matching of landmarks to objects (onboard/harness/eval/metrics.py).\n"
    )
    md = report.render_markdown(results, rel, command=_command_line(opts) + " --write-docs")
    md = md.replace("# OASIS evaluation results\n", "## Simulated dives (`oasis eval`)\n\n" + intro, 1)
    return results_doc.write_section(docs / "RESULTS.md", "eval", md)
