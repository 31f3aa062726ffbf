"""One run evaluated with several seeds: the mean and the spread of every headline number.

:func:`combine` merges the per-seed summaries of a run (``RunEvaluation.summary``) into one: the
first seed's summary (its figures, landmarks and details) with the headline numbers of every
method replaced by their mean over the seeds, and ``over_seeds`` holding mean, min, max and the
per-seed values, which the tables show as ``mean (min-max)``. A number missing for some seed (an
APE that could not be computed) is averaged over the seeds that have it, and ``n`` says how many.
"""

from __future__ import annotations

import copy
import math
from typing import Any

# (path in a method's summary, name in over_seeds)
HEADLINE: tuple[tuple[tuple[str, ...], str], ...] = (
    (("ape_rmse_m",), "ape_rmse_m"),
    (("rpe_per_m",), "rpe_per_m"),
    (("map", "precision"), "precision"),
    (("map", "recall"), "recall"),
    (("map", "f1"), "f1"),
    (("map", "duplicates"), "duplicates"),
    (("association", "merged_landmarks"), "merged_landmarks"),
    (("association", "duplicate_landmarks"), "duplicate_landmarks"),
    (("visual", "tracked_fraction"), "tracked_fraction"),
)


def _get(d: dict, path: tuple[str, ...]) -> Any:
    for k in path:
        if not isinstance(d, dict) or k not in d:
            return None
        d = d[k]
    return d


def _set(d: dict, path: tuple[str, ...], value: Any) -> None:
    for k in path[:-1]:
        d = d.setdefault(k, {})
    d[path[-1]] = value


def spread(values: list[float | None]) -> dict | None:
    """mean, min, max, n and the values (None where a seed has no number); None when no seed has one."""
    have = [float(v) for v in values if v is not None and not (isinstance(v, float) and math.isnan(v))]
    if not have:
        return None
    return {"mean": sum(have) / len(have), "min": min(have), "max": max(have), "n": len(have), "values": list(values)}


def combine(summaries: list[dict]) -> dict:
    """The summaries of one run over several seeds as one summary (see the module docstring)."""
    out = copy.deepcopy(summaries[0])
    out["seeds"] = [s.get("seed") for s in summaries]
    for key, method in out.get("methods", {}).items():
        over: dict[str, dict] = {}
        for path, name in HEADLINE:
            sp = spread([_get(s.get("methods", {}).get(key, {}), path) for s in summaries])
            if sp is None:
                continue
            over[name] = sp
            if _get(method, path) is not None:
                _set(method, path, sp["mean"])
        method["over_seeds"] = over
        causes = [s.get("methods", {}).get(key, {}).get("causes") for s in summaries]
        if len(summaries) > 1 and all(isinstance(c, dict) and c for c in causes):
            method["causes"] = _summed(causes)
            method["causes"]["seeds"] = len(causes)
    for k in ("frontend_s", "frontend_cpu_s", "sim_s"):
        if all(isinstance(s.get(k), (int, float)) for s in summaries):
            out[k] = sum(s[k] for s in summaries)
    return out


def _summed(dicts: list[dict]) -> dict:
    """Nested dicts of counts added key by key (the cause counts of the seeds: onboard/harness/eval/audit.py)."""
    out: dict = {}
    for d in dicts:
        for k, v in d.items():
            if isinstance(v, dict):
                out[k] = _summed([out.get(k, {}), v])
            elif isinstance(v, (int, float)):
                out[k] = out.get(k, 0) + v
    return out


def cell(method: dict | None, name: str, value: float | None, fmt: str = "{:.2f}") -> str:
    """``mean (min-max)`` of a headline number when it was measured over seeds, else the number."""
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return "–"
    sp = (method or {}).get("over_seeds", {}).get(name)
    if sp and sp["n"] > 1:
        return f"{fmt.format(sp['mean'])} ({fmt.format(sp['min'])}-{fmt.format(sp['max'])})"
    return fmt.format(value)
