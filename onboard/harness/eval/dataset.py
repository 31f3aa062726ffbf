"""Simulated dives for the evaluation: the built-in scenarios, generated offline and cached.

A recording is generated once by ``onboard.harness.sim.offline.write_recording`` and cached as
``<cache>/<scenario>-<key>.mcap`` where the key digests the validated scenario (seed included)
and the simulator's source, so a changed scenario, seed or simulator regenerates it.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from onboard.harness.eval.metrics import lap_boundaries
from onboard.harness.eval.pipeline import MissingComponent, module_digest, partial_path
from onboard.harness.eval.progress import Progress

PROJECT_ROOT = Path(__file__).resolve().parents[3]


def _sim() -> tuple[Any, Any]:
    try:
        from onboard.harness.sim import offline, scenario  # a missing simulator is a MissingComponent, not a crash
    except ImportError as exc:
        raise MissingComponent(
            f"the simulator is not available: cannot import onboard.harness.sim.offline / "
            f"onboard.harness.sim.scenario ({exc.__class__.__name__}: {exc})"
        ) from exc
    if not hasattr(offline, "write_recording"):
        raise MissingComponent("the simulator has no onboard.harness.sim.offline.write_recording(scenario, path)")
    return scenario, offline


def builtin_runs() -> tuple[str, ...]:
    scenario, _ = _sim()
    return tuple(scenario.BUILTIN)


def run_name(text: str) -> str:
    """``3``, ``run3``, ``Run 3`` -> ``run3``; a path stays a path."""
    t = text.strip().lower().replace(" ", "")
    if t.isdigit():
        return f"run{t}"
    return t if t.startswith("run") and t[3:].isdigit() else text.strip()


@dataclass(frozen=True)
class Dive:
    """A scenario and its cached recording."""

    name: str  # run3
    title: str  # Run 3
    scenario: Any  # onboard.harness.sim.scenario.Scenario
    recording: Path
    key: str
    generated_s: float  # wall time spent generating (0 when cached)
    made: dict = dataclasses.field(default_factory=dict)  # wall_s / cpu_s measured when the recording was made

    @property
    def description(self) -> str:
        return str(getattr(self.scenario, "description", ""))


def scenario_key(sc: Any) -> str:
    data = dataclasses.asdict(sc) if dataclasses.is_dataclass(sc) else repr(sc)
    h = hashlib.sha256(json.dumps(data, sort_keys=True, default=str).encode())
    _, offline = _sim()
    package = getattr(offline, "__name__", "").rpartition(".")[0]  # onboard.harness.sim
    h.update(module_digest((package,) if package else ()).encode())
    return h.hexdigest()[:12]


def title_of(name: str) -> str:
    return f"Run {name[3:]}" if name.startswith("run") and name[3:].isdigit() else name


def load_dive(
    name: str, cache_dir: Path, *, overrides: list[str] | None = None, log: Any = None, progress: bool = True
) -> Dive:
    """Load a scenario (built-in name or TOML path) with overrides and make sure its recording exists."""
    scenario_mod, offline = _sim()
    sc = scenario_mod.load_scenario(name, overrides or None)
    key = scenario_key(sc)
    stem = Path(name).stem if ("/" in name or name.endswith(".toml")) else name
    path = cache_dir / f"{stem}-{key}.mcap"
    generated = 0.0
    if not path.is_file():
        cache_dir.mkdir(parents=True, exist_ok=True)
        tmp = partial_path(path)
        if log:
            log(f"[eval] {title_of(stem)}: simulating the dive (seed {getattr(sc, 'seed', '?')}) -> {path}")
        t0, c0 = time.perf_counter(), time.process_time()
        bar = Progress(1000, f"{title_of(stem)} simulate", enabled=progress)
        try:
            offline.write_recording(sc, tmp, progress=lambda t, total: bar.update(int(1000 * t / max(total, 1e-9))))
        except TypeError:  # a simulator without the progress callback
            offline.write_recording(sc, tmp)
        except BaseException:
            tmp.unlink(missing_ok=True)  # an interrupted simulation leaves no partial file behind
            raise
        finally:
            bar.close()
        generated = time.perf_counter() - t0
        made = {"wall_s": generated, "cpu_s": time.process_time() - c0}
        tmp.replace(path)
        path.with_suffix(".json").write_text(json.dumps(made), encoding="utf-8")
    else:
        try:
            made = json.loads(path.with_suffix(".json").read_text(encoding="utf-8"))
        except (OSError, ValueError):
            made = {}
    return Dive(stem, title_of(stem), sc, path, key, generated, made)


def scenario_seed(name: str, overrides: list[str] | None = None) -> int:
    """The random seed of a scenario (built-in name or TOML path) after overrides."""
    scenario_mod, _ = _sim()
    return int(getattr(scenario_mod.load_scenario(name, overrides or None), "seed", 0))


def run_duration_s(name: str, overrides: list[str] | None = None) -> float:
    """Simulated seconds of a scenario (built-in name or TOML path), without simulating it."""
    scenario_mod, _ = _sim()
    return float(scenario_mod.load_scenario(name, overrides or None).run_duration_s())


def lap_times_s(sc: Any) -> list[tuple[float, float]]:
    """(start, end) of every lap, seconds since the run start, from the simulator's path model.

    Empty when the simulator does not model laps this way (then the caller finds laps geometrically).
    """
    try:
        import numpy as np

        from onboard.harness.sim.trajectory import Trajectory

        tr = Trajectory(sc)
        t = np.arange(0.0, tr.duration_s + 0.05, 0.05)
        s = tr._distance(t)
        perimeter = float(tr.perimeter)
        n = int(getattr(sc.trajectory, "laps", 0))
    except Exception:  # noqa: BLE001 - any mismatch just means "not known"
        return []
    if n <= 0 or perimeter <= 0:
        return []
    moving = np.flatnonzero(s > 1e-6)
    start = float(t[moving[0] - 1]) if moving.size and moving[0] > 0 else 0.0
    out = []
    for k in range(1, n + 1):
        idx = np.flatnonzero(s >= k * perimeter - 1e-6)
        end = float(t[idx[0]]) if idx.size else float(t[-1])
        out.append((start, end))
        start = end
    return out


def lap_indices(sc: Any, truth: Any) -> list[tuple[int, int]]:
    """Lap (start, end) indices on a ground-truth trajectory whose first pose is at the run start:
    from the simulator's path model when it has one, else found geometrically."""
    import numpy as np

    laps = lap_times_s(sc)
    if laps and len(truth) > 1:
        t = truth.times_s - truth.times_s[0]
        out = []
        for a, b in laps:
            i, j = int(np.searchsorted(t, a)), int(np.searchsorted(t, b))
            if i < len(t) - 1:
                out.append((i, min(j, len(t) - 1)))
        if out:
            return out
    tr = getattr(sc, "trajectory", None)
    size = min(getattr(tr, "length_m", 10.0), getattr(tr, "width_m", 4.0)) if tr is not None else 4.0
    return lap_boundaries(truth, start_radius_m=max(0.5, 0.3 * size), leave_radius_m=max(1.0, 0.6 * size))
