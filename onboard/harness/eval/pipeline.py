"""The offline pipeline of an evaluation, in two lockstep stages (onboard.runtime.LockstepPipeline).

Stage 1, the front end (perception, fusion, EKF), does not depend on the data-association method,
so it runs once per run and embedding; every message the back end consumes (its outputs and the
recorded inputs the back end reads) is written, in dispatch order, to a front-end MCAP in the
cache. Stage 2, the back end (the mapper), runs once per method on that file. Nothing is dropped
in either stage. Per-component processing time is measured by :class:`Timed`.
"""

from __future__ import annotations

import hashlib
import importlib
import importlib.util
import json
import os
import secrets
import time
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from onboard.bus.recording import RecordingReader, RecordingWriter
from onboard.bus.streams import STREAMS
from onboard.config import OasisConfig, asdict
from onboard.harness.eval.truth_labels import TRUTH_MASKS, TruthLabeller
from onboard.runtime import LockstepPipeline

FRONTEND = ("perception", "fusion", "ekf")
BACKEND = ("mapper", "correction")  # the map, then the applied map->odom correction (what is sent)


def partial_path(final: Path) -> Path:
    """A temporary name beside ``final`` that belongs to this writer only (process id and a random tag).

    Cache files are written there and renamed onto ``final`` when complete (an atomic replace), so two
    processes that make the same cache entry at once never write into one file: each finishes its own and the
    last rename wins, both complete and equal by the cache key.
    """
    return final.with_name(f"{final.stem}.{os.getpid()}-{secrets.token_hex(4)}.partial{final.suffix}")


def _registered() -> dict[str, tuple[str, str]]:
    """component name -> (module, factory attribute), from the supervisor's unit registry (the one
    list of what ``oasis run`` starts), so the evaluation runs exactly the live components."""
    table = {
        "perception": ("onboard.perception.component", "PerceptionComponent"),
        "fusion": ("onboard.nav.fusion", "FusionComponent"),
        "ekf": ("onboard.nav.ekf", "EkfComponent"),
        "mapper": ("onboard.mapping.component", "MapperComponent"),
        "correction": ("onboard.mapping.correction", "CorrectionComponent"),
    }
    try:
        from onboard.service.registry import COMPONENTS as registry  # the table still works without the service layer
    except ImportError:
        return table
    for name in FRONTEND + BACKEND:
        if name in registry:
            module, _, attr = registry[name][0].partition(":")
            table[name] = (module, attr)
    return table


# component name -> (module, factory attribute). The factory takes the OasisConfig.
COMPONENTS: dict[str, tuple[str, str]] = _registered()
TRUTH_STREAMS = ("sim/truth_pose", "sim/truth_objects")
# Code whose change invalidates a cached front end: the modules of these packages that are loaded
# once the front-end components exist (configuration values are digested separately), and the models.
FRONTEND_MODULES = (
    "onboard.perception",
    "onboard.nav",
    "onboard.bus",
    "onboard.frames",
    "onboard.runtime",
    "onboard.harness.eval.truth_labels",
    "onboard.harness.eval.pipeline",
)
MODEL_DIR = "models/build"


class MissingComponent(RuntimeError):
    """A pipeline component is not in the tree (yet) or fails to import."""


def component_module(name: str) -> Any:
    module_name, _ = COMPONENTS[name]
    try:
        return importlib.import_module(module_name)
    except ImportError as exc:
        raise MissingComponent(
            f"pipeline component '{name}' is not available: cannot import {module_name} "
            f"({exc.__class__.__name__}: {exc})"
        ) from exc


def make_component(name: str, config: OasisConfig) -> Any:
    module_name, attr = COMPONENTS[name]
    module = component_module(name)
    factory = getattr(module, attr, None)
    if factory is None:
        raise MissingComponent(f"pipeline component '{name}': {module_name} has no {attr}")
    comp = factory(config)
    for required in ("name", "inputs", "handle"):
        if not hasattr(comp, required):
            raise MissingComponent(f"pipeline component '{name}' ({module_name}.{attr}) lacks '{required}'")
    return comp


def check_components(names: Iterable[str] = FRONTEND + BACKEND) -> list[str]:
    """Messages naming every component that cannot be imported (empty when all are there)."""
    problems = []
    for name in names:
        module_name, attr = COMPONENTS[name]
        try:
            module = importlib.import_module(module_name)
        except ImportError as exc:
            problems.append(f"'{name}' ({module_name}.{attr}): {exc.__class__.__name__}: {exc}")
            continue
        if not hasattr(module, attr):
            problems.append(f"'{name}': {module_name} has no {attr}")
    return problems


class Timed:
    """Wraps a component and adds up the wall time of its ``handle`` and ``tick`` calls, and the
    process CPU time (all threads, e.g. onnxruntime's) spent in them: on a shared computer the wall
    time depends on the other load, the CPU time much less."""

    def __init__(self, inner: Any) -> None:
        self.inner = inner
        self.name = inner.name
        self.inputs = tuple(inner.inputs)
        self.seconds = 0.0
        self.cpu_seconds = 0.0
        self.calls = 0
        if callable(getattr(inner, "tick", None)):
            self.tick = self._tick
        if callable(getattr(inner, "health_status", None)):
            self.health_status = inner.health_status

    def handle(self, stream: str, msg: Any) -> list:
        t0, c0 = time.perf_counter(), time.process_time()
        try:
            return self.inner.handle(stream, msg)
        finally:
            self.seconds += time.perf_counter() - t0
            self.cpu_seconds += time.process_time() - c0
            self.calls += 1

    def _tick(self, now_ns: int) -> list:
        t0, c0 = time.perf_counter(), time.process_time()
        try:
            return self.inner.tick(now_ns)
        finally:
            self.seconds += time.perf_counter() - t0
            self.cpu_seconds += time.process_time() - c0


def module_sources(prefixes: Iterable[str], exclude: Iterable[str] = ()) -> list[tuple[str, Path]]:
    """(module name, source file) of every module under ``prefixes`` found on disk (``onboard.nav`` covers every
    ``.py`` file in its folder, imported or not), sorted; modules in ``exclude`` (or under them) are left out."""
    exclude = tuple(exclude)
    found: dict[str, Path] = {}
    for prefix in prefixes:
        try:
            spec = importlib.util.find_spec(prefix)
        except (ImportError, ValueError):
            spec = None
        if spec is None:
            continue
        if spec.submodule_search_locations:  # a package: every source file below it
            for folder in spec.submodule_search_locations:
                root = Path(folder)
                for f in root.rglob("*.py"):
                    rel = f.relative_to(root).with_suffix("")
                    parts = [p for p in rel.parts if p != "__init__"]
                    found[".".join([prefix, *parts])] = f
        elif spec.origin and spec.origin.endswith(".py"):
            found[prefix] = Path(spec.origin)
    return sorted(
        (name, path) for name, path in found.items() if not any(name == e or name.startswith(e + ".") for e in exclude)
    )


def module_digest(prefixes: Iterable[str], exclude: Iterable[str] = ()) -> str:
    """Digest of the source of every module under ``prefixes`` (``onboard.nav`` covers ``onboard.nav.ekf``):
    the files on disk, so the key is the same in every process whatever it happened to import before."""
    h = hashlib.sha256()
    for name, path in module_sources(prefixes, exclude):
        h.update(name.encode())
        h.update(path.read_bytes())
    return h.hexdigest()[:16]


def files_digest(folder: Path, suffixes: tuple[str, ...] = (".onnx", ".json")) -> str:
    """Digest of the model files (large ones by size and modification time)."""
    h = hashlib.sha256()
    if folder.is_dir():
        for f in sorted(folder.rglob("*")):
            if f.is_file() and f.suffix in suffixes:
                st = f.stat()
                h.update(f"{f.relative_to(folder)}:{st.st_size}:{st.st_mtime_ns}".encode())
    return h.hexdigest()[:16]


def frontend_code_digest(root: Path) -> str:
    """What the front end's output depends on besides data and configuration."""
    return module_digest(FRONTEND_MODULES) + files_digest(root / MODEL_DIR)


def config_digest(
    config: OasisConfig, drop: Iterable[str] = ("association", "mapper", "correction", "output", "eval", "zenoh", "vo")
) -> str:
    data = asdict(config)
    for k in drop:
        data.pop(k, None)
    return hashlib.sha256(json.dumps(data, sort_keys=True).encode()).hexdigest()[:16]


@dataclass
class StageStats:
    """Wall time and counts of one lockstep stage."""

    wall_s: float = 0.0
    cpu_s: float = 0.0  # process CPU time, all threads
    component_s: dict[str, float] = field(default_factory=dict)
    component_cpu_s: dict[str, float] = field(default_factory=dict)
    failures: dict[str, int] = field(default_factory=dict)
    last_errors: dict[str, str] = field(default_factory=dict)
    counts: dict[str, int] = field(default_factory=dict)
    recorded_s: float = 0.0
    cached: bool = False
    status: dict[str, str] = field(default_factory=dict)  # each component's health_status() at the end
    # simulated dives (front-end audit, onboard/harness/eval/audit.py ``frontend_causes``): per true object id,
    # "visible_ns" / "discovered_ns" (stamps of processed frames with its true mask / where it labelled a found mask),
    # "overlapped" / "discovered" (frames), and the
    # fusion's outcome counts of its labelled observations ("fusion": {outcome: n})
    truth: dict[str, dict[str, Any]] = field(default_factory=dict)

    def as_dict(self) -> dict:
        return dict(self.__dict__)

    @staticmethod
    def from_dict(d: dict) -> StageStats:
        return StageStats(**{k: v for k, v in d.items() if k in StageStats.__dataclass_fields__})


def _recorded(reader: RecordingReader, streams: list[str] | None, end_ns: int | None) -> Iterator[tuple[str, int, Any]]:
    return reader.decoded(streams, end_ns=end_ns)


FLUSH_S = 2.0  # recorded time ticked past the last message, so rate-limited outputs (the map) get out
END_STREAM = "_eval/end"


def run_stage(
    components: list[Any],
    messages: Iterable[tuple[str, int, Any]],
    *,
    taps: list[Callable] = (),
    start_ns: int,
    end_ns: int,
    progress: Any = None,
    tick_hz: float | None = None,
) -> StageStats:
    """Run components in lockstep over messages; returns wall time, per-component time and failures.

    ``tick`` runs at the fastest ``tick_hz`` the components ask for (10 Hz when none does), and
    keeps running for :data:`FLUSH_S` after the last message.
    """
    timed = [Timed(c) for c in components]
    if tick_hz is None:
        tick_hz = max((float(getattr(c, "tick_hz", 0) or 0) for c in components), default=0.0) or 10.0
    pipe = LockstepPipeline(timed, tick_hz=tick_hz)
    counts: dict[str, int] = {}

    def count(stream: str, stamp_ns: int, msg: Any) -> None:
        counts[stream] = counts.get(stream, 0) + 1

    pipe.taps.append(count)
    pipe.taps.extend(taps)
    span = max(1, end_ns - start_ns)
    last = [0]

    def fed() -> Iterator[tuple[str, int, Any]]:
        newest = start_ns
        for item in messages:
            newest = max(newest, item[1])
            if progress is not None and item[1] - last[0] > span // 500:
                last[0] = item[1]
                progress.update(int(1000 * (item[1] - start_ns) / span))
            yield item
        yield END_STREAM, newest + int(FLUSH_S * 1e9), None

    t0, c0 = time.perf_counter(), time.process_time()
    pipe.run(fed())
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    counts.pop(END_STREAM, None)
    if progress is not None:
        progress.update(1000)
    status = {}
    for c in components:
        fn = getattr(c, "health_status", None)
        if callable(fn):
            try:
                status[c.name] = str(fn()[1])
            except Exception as exc:  # noqa: BLE001 - a report, never fatal
                status[c.name] = f"health_status failed: {exc}"
    return StageStats(
        status=status,
        wall_s=wall,
        cpu_s=cpu,
        component_s={t.name: t.seconds for t in timed},
        component_cpu_s={t.name: t.cpu_seconds for t in timed},
        failures={n: h.failed for n, h in pipe.health.items() if h.failed},
        last_errors={n: h.last_error for n, h in pipe.health.items() if h.failed},
        counts=counts,
        recorded_s=span * 1e-9,
    )


def run_frontend(
    recording: Path,
    config: OasisConfig,
    out_path: Path,
    backend_inputs: set[str],
    *,
    end_ns: int | None,
    progress_factory: Callable[[float], Any] | None = None,
) -> StageStats:
    """Stage 1 to ``out_path`` (an MCAP of every message the back end reads, in dispatch order)."""
    components = [make_component(n, config) for n in FRONTEND]
    with RecordingReader(recording) as reader:
        simulated = TRUTH_MASKS in reader.streams()
    if simulated:  # closed-set labels for the oracle, from the simulator's true masks
        components = [
            TruthLabeller(c, config.eval.truth_label_min_iou) if c.name == "perception" else c for c in components
        ]
    produced = set()
    consumed = set(backend_inputs)
    for c in components:
        consumed.update(c.inputs)
    with RecordingReader(recording) as reader:
        t_start, t_end = reader.time_range_ns()
        if end_ns is not None:
            t_end = min(t_end, end_ns)
        available = set(reader.streams())
        wanted = sorted(s for s in available if s in consumed)
        progress = progress_factory((t_end - t_start) * 1e-9) if progress_factory else None
        tmp = partial_path(out_path)
        writer = RecordingWriter(tmp, metadata={"oasis_eval": {"stage": "frontend", "source": recording.name}})

        measured = [0]

        def keep(stream: str, stamp_ns: int, msg: Any) -> None:
            if stream == "perception/measurements":
                measured[0] += len(getattr(msg, "measurements", ()))
            if stream in backend_inputs:
                produced.add(stream)
                writer.write(stream, msg, log_time_ns=stamp_ns)

        try:
            stats = run_stage(
                components,
                _recorded(reader, wanted, end_ns),
                taps=[keep],
                start_ns=t_start,
                end_ns=t_end,
                progress=progress,
            )
        except BaseException:
            writer.close()
            tmp.unlink(missing_ok=True)  # an interrupted stage leaves no partial file behind
            raise
        finally:
            writer.close()
            if progress is not None:
                progress.close()
    tmp.replace(out_path)
    missing = sorted(s for s in backend_inputs if s not in produced)
    stats.counts["_missing_backend_inputs"] = len(missing)
    stats.counts["_measured_objects"] = measured[0]
    for c in components:
        if isinstance(c, TruthLabeller):
            stats.counts["_truth_labelled"] = c.labelled
            stats.counts["_observations"] = c.observations
            for key, stamps_of in (("visible_ns", c.visible_ns), ("discovered_ns", c.discovered_ns)):
                for tid, stamps in stamps_of.items():
                    stats.truth.setdefault(str(tid), {})[key] = [int(t) for t in stamps]
            for key, counter in (("overlapped", c.overlapped), ("discovered", c.discovered)):
                for tid, n in counter.items():
                    stats.truth.setdefault(str(tid), {})[key] = int(n)
        for (tid, outcome), n in getattr(c, "truth_outcomes", {}).items():
            entry = stats.truth.setdefault(str(tid), {}).setdefault("fusion", {})
            entry[outcome] = entry.get(outcome, 0) + int(n)
    if missing:
        stats.last_errors["_frontend"] = "back-end inputs never produced: " + ", ".join(missing)
    return stats


def run_backend(
    frontend: Path,
    config: OasisConfig,
    taps: list[Callable],
    *,
    progress_factory: Callable[[float], Any] | None = None,
    inspect: Callable[[list[Any]], None] | None = None,
) -> StageStats:
    """Stage 2: the back end over a front-end MCAP; ``taps`` see every message and output.

    ``inspect`` is called with the back-end components once the stage has run (the evaluation's
    association audit reads the mapper's landmark table there)."""
    components = [make_component(n, config) for n in BACKEND]
    with RecordingReader(frontend) as reader:
        t_start, t_end = reader.time_range_ns()
        progress = progress_factory((t_end - t_start) * 1e-9) if progress_factory else None
        try:
            stats = run_stage(
                components, reader.decoded(), taps=taps, start_ns=t_start, end_ns=t_end, progress=progress
            )
        finally:
            if progress is not None:
                progress.close()
    if inspect is not None:
        inspect(components)
    return stats


def backend_inputs(config: OasisConfig) -> set[str]:
    """What the back end reads from the front end (not what one back-end component feeds another: the stream
    registry's producer names it)."""
    inner = {s.name for s in STREAMS.values() if s.producer in BACKEND}
    return {s for n in BACKEND for s in make_component(n, config).inputs if s not in inner}
