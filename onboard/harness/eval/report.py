"""The evaluation's tables in the paper's shape, as Markdown and JSON.

Table II (map accuracy): precision / recall of the final landmark map per run and method.
Table III (trajectory error): APE translation RMSE per run and method, with the change against
odometry. Plus RPE per metre, map details (duplicates, misplaced, matched RMSE) and runtime with
the real-time factor.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

from onboard.harness.eval import ablation, paper, seeds


def _num(v: Any, fmt: str = "{:.2f}") -> str:
    if v is None or (isinstance(v, float) and math.isnan(v)):
        return "–"
    return fmt.format(v)


def _methods(results: dict) -> list[tuple[str, str]]:
    return [(m["key"], m["label"]) for m in results["methods"]]


def _visual_keys(results: dict) -> set[str]:
    """Methods that make no map (the visual-odometry baseline): declared so, or scored with a ``visual`` summary."""
    keys = {m["key"] for m in results["methods"] if m.get("kind") == "visual"}
    for r in results["runs"].values():
        keys |= {k for k, m in r["methods"].items() if (m or {}).get("visual")}
    return keys


def _mapping_methods(results: dict) -> list[tuple[str, str]]:
    visual = _visual_keys(results)
    return [(k, label) for k, label in _methods(results) if k not in visual]


def tracked_share(method: dict | None) -> str:
    """The share of the run a visual baseline tracked, in per cent (``mean (min-max)`` over seeds); "–" if none."""
    v = (method or {}).get("visual") or {}
    if not v:
        return "–"
    sp = (method or {}).get("over_seeds", {}).get("tracked_fraction")
    if sp and sp["n"] > 1:
        return f"{100 * sp['mean']:.0f} ({100 * sp['min']:.0f}-{100 * sp['max']:.0f}) %"
    return f"{100 * v['tracked_fraction']:.0f} %"


def tracked_cell(method: dict | None, value: str) -> str:
    """A visual baseline's number with the share of the run it tracked: ``2.28 (27 % tracked)``."""
    if not (method or {}).get("visual") or value == "–":
        return value
    return f"{value} ({tracked_share(method)} tracked)"


def _run_rows(results: dict) -> list[tuple[str, dict]]:
    return list(results["runs"].items())


def table_map(results: dict) -> str:
    methods = _mapping_methods(results)
    if not methods:  # only a visual baseline evaluated: no map
        return ""
    radius = results["settings"]["match_radius_m"]
    head = "| Run | objects | " + " | ".join(label for _, label in methods) + " |"
    sep = "|---|---:|" + "---:|" * len(methods)
    lines = [
        f"**Table II: map accuracy**, precision / recall of the final map at {radius:g} m "
        "(one-to-one Hungarian matching after the trajectory alignment)",
        "",
        head,
        sep,
    ]
    for _run, r in _run_rows(results):
        cells = []
        for key, _ in methods:
            s = r["methods"].get(key)
            cells.append(
                "–"
                if s is None
                else f"{seeds.cell(s, 'precision', s['map']['precision'])} / "
                f"{seeds.cell(s, 'recall', s['map']['recall'])}"
            )
        lines.append(f"| {r['title']} | {r['objects']} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def table_ape(results: dict) -> str:
    methods = _methods(results)
    head = "| Run | path (m) | " + " | ".join(label for _, label in methods) + " | best vs odometry |"
    sep = "|---|---:|" + "---:|" * len(methods) + "---:|"
    visual = _visual_keys(results)
    lines = [
        "**Table III: trajectory error**, APE translation RMSE in metres (SE(3) Umeyama alignment, no scale)"
        + ("; a visual baseline over the part of the run it tracked, with that share" if visual else ""),
        "",
        head,
        sep,
    ]
    for _run, r in _run_rows(results):
        cells = []
        vals = {}
        for key, _ in methods:
            s = r["methods"].get(key)
            v = None if s is None else s["ape_rmse_m"]
            vals[key] = v
            cells.append(tracked_cell(s, seeds.cell(s, "ape_rmse_m", v)))
        odo = vals.get("odometry")
        others = [
            (v, k) for k, v in vals.items() if k not in ("odometry", "oracle") and k not in visual and v is not None
        ]
        change = "–"
        if odo and others:
            best, _ = min(others)
            change = f"{100 * (best - odo) / odo:+.0f} %"
        lines.append(
            f"| {r['title']} | {_num(r.get('path_length_m'), '{:.0f}')} | " + " | ".join(cells) + f" | {change} |"
        )
    return "\n".join(lines)


def table_rpe(results: dict) -> str:
    methods = _methods(results)
    delta = results["settings"]["rpe_delta_m"]
    head = "| Run | " + " | ".join(label for _, label in methods) + " |"
    sep = "|---|" + "---:|" * len(methods)
    lines = [
        f"**RPE**, translation drift per metre travelled (m/m, segments of {delta:g} m along the ground truth)",
        "",
        head,
        sep,
    ]
    for _run, r in _run_rows(results):
        cells = [
            tracked_cell(
                r["methods"].get(k),
                seeds.cell(
                    r["methods"].get(k),
                    "rpe_per_m",
                    None if r["methods"].get(k) is None else r["methods"][k]["rpe_per_m"],
                    "{:.3f}",
                ),
            )
            for k, _ in methods
        ]
        lines.append(f"| {r['title']} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def table_sent(results: dict) -> str:
    """Issue 11: the odometry, the map's estimate and what is sent to the autopilot, and the correction's events."""
    lines = [
        "**What the autopilot gets**: APE (m) / RPE (m/m) of the odometry, the map's estimate (nav/map_estimate) "
        "and the sent stream (nav/corrected: the applied correction on the odometry), declared resets (per 10 "
        "minutes) and the consistency gate's enters / leaves / flip-flops (a leave then an enter within "
        f"{results['settings'].get('gate_flip_flop_s', 60):g} s)",
        "",
        "| Run | method | odometry | map estimate | sent | resets (/10 min) | gate in / out / flip-flops |",
        "|---|---|---:|---:|---:|---:|---:|",
    ]

    def cell(e: dict | None) -> str:
        e = e or {}
        return f"{_num(e.get('ape_rmse_m'))} / {_num(e.get('rpe_per_m'), '{:.3f}')}"

    for _, r in _run_rows(results):
        for key, label in _methods(results):
            m = r["methods"].get(key)
            if m is None or not m.get("streams"):
                continue
            st, c = m["streams"], m.get("correction") or {}
            lines.append(
                f"| {r['title']} | {label} | {cell(st.get('odometry'))} | {cell(st.get('map'))} | "
                f"{cell(st.get('sent'))} | {c.get('resets', 0)} ({_num(c.get('resets_per_10min'), '{:.1f}')}) | "
                f"{c.get('gate_enters', 0)} / {c.get('gate_leaves', 0)} / {c.get('flip_flops', 0)} |"
            )
    return "\n".join(lines) if len(lines) > 4 else ""


def table_association(results: dict) -> str:
    """Association errors per method from the simulator's truth labels (onboard/harness/eval/audit.py)."""
    lines = [
        "**Association errors** (from the simulator's truth labels; confirmed landmarks of the final map): "
        "wrong-object merges = landmarks holding >= 2 observations of another true object (observations of "
        "other objects / all labelled ones), duplicates = landmarks beyond the first of a true object (objects "
        "split), phantoms = landmarks on no object, on distractors = landmarks on objects the score excludes",
        "",
        "| Run | method | landmarks | wrong-object merges | merged observations | duplicates (objects split) | "
        "phantoms | on distractors |",
        "|---|---|---:|---:|---:|---:|---:|---:|",
    ]
    for _, r in _run_rows(results):
        for key, label in _methods(results):
            m = r["methods"].get(key)
            a = (m or {}).get("association")
            if not a:
                continue
            lines.append(
                f"| {r['title']} | {label} | {a['landmarks']} | "
                f"{seeds.cell(m, 'merged_landmarks', a['merged_landmarks'], '{:.0f}')} | "
                f"{a['merged_observations']} / {a['observations']} | "
                f"{seeds.cell(m, 'duplicate_landmarks', a['duplicate_landmarks'], '{:.0f}')} "
                f"({a['split_objects']}) | {a['phantom_landmarks']} | {a['distractor_landmarks']} |"
            )
    return "\n".join(lines) if len(lines) > 4 else ""


def table_causes(results: dict) -> str:
    """Why objects are missing from each map and why landmarks are false, counted (audit.map_causes)."""
    lines = [
        "**Why the map misses objects and holds false landmarks** (from the simulator's truth labels, summed over the "
        "seeds): mapped = matched by the score (in brackets: objects never measured, matched by another object's "
        "landmark lying within the radius); each object not matched, by the first cause that holds along the "
        "pipeline: never ranged (no 3-D "
        "measurement of it: the front end), never associated (every measurement discarded as ambiguous or "
        "uncertain), not confirmed (only tentative landmarks: too few observations), merged into another object's "
        "landmark, misplaced (its own landmark is beyond the radius); each false positive: split (a second landmark "
        "of an object), misplaced, wrong object (associations crossed), phantom (on no object); the association "
        "outcome of the objects' measurements",
        "",
        "| Run | method | mapped | never ranged | never associated | not confirmed | merged into other | misplaced | "
        "FP split | FP misplaced | FP wrong object | FP phantom | measurements matched / new / ambiguous / uncertain |",
        "|---|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for _, r in _run_rows(results):
        for key, label in _methods(results):
            c = ((r["methods"].get(key) or {}).get("causes")) or {}
            if not c:
                continue
            mi, fp, me = c["missed"], c["false_positives"], c["measurements"]
            lines.append(
                f"| {r['title']} | {label} | {c['mapped']}/{c['objects']} ({c.get('mapped_unobserved', 0)}) | "
                f"{mi['never_ranged']} | "
                f"{mi['never_associated']} | {mi['not_confirmed']} | {mi['merged_into_other']} | {mi['misplaced']} | "
                f"{fp['split']} | {fp['misplaced']} | {fp['wrong_object']} | {fp['phantom']} | "
                f"{me['matched']} / {me['new']} / {me['ambiguous']} / {me['uncertain']} |"
            )
    return "\n".join(lines) if len(lines) > 4 else ""


def table_visual(results: dict) -> str:
    """The visual-odometry baseline per run: how much it tracked, why it lost track, and its inlier counts."""
    visual = _visual_keys(results)
    rows = []
    for _, r in _run_rows(results):
        for key, label in _methods(results):
            m = r["methods"].get(key)
            v = (m or {}).get("visual")
            if key not in visual or not v:
                continue

            def q(d: dict, fmt: str = "{:.0f}") -> str:
                return f"{_num(d.get('median'), fmt)} ({_num(d.get('p10'), fmt)}-{_num(d.get('p90'), fmt)})"

            seg = v.get("longest_segment") or {}
            lost = ", ".join(
                f"{k} {n}" for k, n in sorted((v.get("lost_reasons") or {}).items(), key=lambda kv: -kv[1])
            )
            rows.append(
                f"| {r['title']} | {label} | {tracked_share(m)} ({v['tracked_pairs']}/{v['pairs']}) | {v['segments']} | {v['scale_source']} | "
                f"{q(v.get('keypoints') or {})} | {q(v.get('matches') or {})} | {q(v.get('inliers') or {})} | "
                f"{lost or '–'} | {_num(seg.get('ape_rmse_m'))} over {_num(seg.get('duration_s'), '{:.0f}')} s "
                f"({_num(100 * (v.get('longest_segment_share') or 0.0), '{:.0f}')} %) |"
            )
    if not rows:
        return ""
    min_inl = (results.get("vo_settings") or {}).get("min_inliers")
    return "\n".join(
        [
            "**Feature-based visual baseline** (ORB visual odometry, onboard/nav/visual_odometry.py): share of frame pairs "
            "tracked, tracked segments (stretches between re-initialisations), the scale source, per-frame keypoints and per-pair "
            "matches (ratio test + cross-check) and essential-matrix inliers (median (p10-p90), pairs with motion), why "
            "tracking was lost"
            + (f" (inliers: fewer than {min_inl})" if min_inl else "")
            + ", and the APE of the longest "
            "tracked segment aligned on itself (its duration and share of the run)",
            "",
            "| Run | method | tracked | segments | scale | keypoints | matches | inliers | lost because | longest segment APE (m) |",
            "|---|---|---:|---:|---|---:|---:|---:|---|---:|",
        ]
        + rows
    )


def table_map_details(results: dict) -> str:
    lines = [
        "**Map details** at the match radius: landmarks, matched, duplicates, misplaced, other false positives, "
        "RMSE of matched landmarks (m), F1",
        "",
        "| Run | method | landmarks | matched | duplicates | misplaced | other FP | matched RMSE (m) | F1 |",
        "|---|---|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for _run, r in _run_rows(results):
        for key, label in _mapping_methods(results):
            s = r["methods"].get(key)
            if s is None:
                continue
            m = s["map"]
            other = m["false_positives"] - m["duplicates"] - m["misplaced"]
            lines.append(
                f"| {r['title']} | {label} | {m['estimated']} | {m['tp']} | {m['duplicates']} | "
                f"{m['misplaced']} | {other} | {_num(m['rmse_m'])} | {_num(m['f1'])} |"
            )
    return "\n".join(lines) if len(lines) > 4 else ""


def table_runtime(results: dict) -> str:
    methods = _methods(results)
    lines = [
        "**Runtime** (wall seconds on this machine, and in brackets the process CPU seconds, all threads, "
        "which depend less on other load; real-time factor = recorded duration / (front end + +Semantics back "
        "end) wall time, > 1 is faster than real time)",
        "",
        "| Run | recorded (s) | camera frames | frames perceived | front end (s) | "
        + " | ".join(f"{label} (s)" for _, label in methods)
        + " | real-time factor |",
        "|---|---:|---:|---:|---:|" + "---:|" * len(methods) + "---:|",
    ]

    def wall_cpu(wall: Any, cpu: Any) -> str:
        return _num(wall, "{:.1f}") + (f" ({cpu:.0f})" if cpu else "")

    for _run, r in _run_rows(results):
        cells = [
            ("–" if r["methods"].get(k) is None else wall_cpu(r["methods"][k]["wall_s"], r["methods"][k].get("cpu_s")))
            for k, _ in methods
        ]
        counts = next(iter(r.get("frontend_counts", {}).values()), {})
        cached = " (cached)" if r.get("frontend_cached") else ""
        lines.append(
            f"| {r['title']} | {_num(r['duration_s'], '{:.0f}')} | {r.get('camera_frames', '–')} | "
            f"{counts.get('perception/objects', '–')} | {wall_cpu(r['frontend_s'], r.get('frontend_cpu_s'))}"
            f"{cached} | " + " | ".join(cells) + f" | {_num(r.get('rtf'), '{:.2f}')} |"
        )
    sim = [(r["title"], r["sim_s"]) for _, r in _run_rows(results) if r.get("sim_s")]
    if sim:
        lines += [
            "",
            "Simulated (offline recording generated) this time: "
            + ", ".join(f"{t} {v:.0f} s" for t, v in sim)
            + "; later evaluations reuse the cached recordings.",
        ]
    costs = [(r["title"], r["cost"]) for _, r in _run_rows(results) if r.get("cost") and r["cost"].get("cpu_s")]
    if costs:
        lines += [
            "",
            "From scratch (simulation + front end + every back end, CPU seconds): "
            + ", ".join(
                f"{t} {c['cpu_s']:.0f} s ({_num(c['cpu_per_recorded_s'])} per recorded second)" for t, c in costs
            )
            + ".",
        ]
    est = results.get("cost_estimate")
    if est:
        lines += [
            "",
            f"All {len(est['runs'])} built-in runs ({est['recorded_s']:.0f} s of dive) with these methods would "
            f"take about {est['cpu_s'] / 60:.0f} CPU minutes: at least {est['cpu_s'] / 120:.0f} minutes of wall "
            "time on 2 cores (perception uses both, the simulator and mapper one).",
        ]
    comp = {}
    for _, r in _run_rows(results):
        for name, sec in r.get("frontend_component_s", {}).items():
            comp[name] = comp.get(name, 0.0) + sec
    if comp:
        lines += [
            "",
            "Front-end time by component over all runs: "
            + ", ".join(f"{k} {v:.1f} s" for k, v in sorted(comp.items(), key=lambda kv: -kv[1])),
        ]
    return "\n".join(lines)


def table_frontend(results: dict) -> str:
    """What the front end fed the mapper: discovered objects, how many lie on a true object, how many got a range."""
    iou = results["settings"].get("truth_label_min_iou", 0.3)
    lines = [
        f"**Front end**: frames perceived, objects discovered, share on a true object (mask IoU >= {iou:g} with "
        "the simulator's instance masks), objects ranged by the sonar (3-D measurements)",
        "",
        "| Run | embedding | frames perceived | objects | on a true object | ranged |",
        "|---|---|---:|---:|---:|---:|",
    ]
    for _, r in _run_rows(results):
        for emb, c in r.get("frontend_counts", {}).items():
            obs, lab = c.get("_observations"), c.get("_truth_labelled")
            share = f"{100 * lab / obs:.0f} %" if obs else "–"
            lines.append(
                f"| {r['title']} | {emb} | {c.get('perception/objects', '–')} | {obs if obs is not None else '–'} "
                f"| {share} | {c.get('_measured_objects', '–')} |"
            )
    return "\n".join(lines) if len(lines) > 4 else ""


def render_markdown(
    results: dict, figures: dict[str, list[str]] | None = None, *, heading: str = "#", command: str = "oasis eval"
) -> str:
    """The whole report; ``figures`` maps a run id to relative PNG paths."""
    parts = [f"{heading} OASIS evaluation results", ""]
    s = results["settings"]
    seed_text = (
        ", ".join(
            f"{r['title']} {'/'.join(str(x) for x in r['seeds'])}" for r in results["runs"].values() if r.get("seeds")
        )
        or f"seed {results.get('seed', 'scenario default')}"
    )
    if any(r.get("seeds") for r in results["runs"].values()):
        seed_text = f"seeds {seed_text} (cells: mean (min-max) over the seeds)"
    parts.append(
        f"Regenerate with `{command}`. Runs: {', '.join(r['title'] for r in results['runs'].values())}; "
        f"{'quick subset' if results.get('quick') else 'full runs'}; {seed_text}; "
        f"lockstep replay (no frame dropped); OASIS {results.get('oasis_version', '?')}."
    )
    parts.append(
        f"Matching radius {s['match_radius_m']:g} m, alignment {s['align']}, association {s['sync']} "
        f"(max {s['max_time_diff_s']:g} s), tentative landmarks {'included' if s['include_tentative'] else 'excluded'}."
    )
    for note in results.get("notes", []):
        parts.append(f"- {note}")
    parts += [
        "",
        table_map(results),
        "",
        table_ape(results),
        "",
        paper.table_ape_vs_paper(results),
        "",
        table_rpe(results),
        "",
        table_visual(results),
        "",
        table_sent(results),
        "",
        table_map_details(results),
        "",
        table_association(results),
        "",
        table_causes(results),
        "",
        ablation.explain(results),
        "",
        table_frontend(results),
        "",
        table_runtime(results),
        "",
    ]
    for key, name, yes, no in (("targets", "Targets", "reached", "missed"), ("gates", "CI gates", "PASS", "FAIL")):
        items = results.get(key)
        if items:
            parts += [f"{heading}# {name}", ""]
            for g in items:
                parts.append(f"- {yes if g['ok'] else no}: {g['text']}")
            parts.append("")
    if figures:
        parts += [f"{heading}# Figures", ""]
        for run, paths in figures.items():
            title = results["runs"].get(run, {}).get("title", run)
            parts.append(f"{heading}## {title}")
            parts.append("")
            for p in paths:
                parts.append(f"![{Path(p).stem}]({p})")
            parts.append("")
    return "\n".join(parts).rstrip() + "\n"


def write_json(path: Path, results: dict) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(clean(results), indent=1, allow_nan=False) + "\n", encoding="utf-8")
    return path


def clean(o: Any) -> Any:
    """JSON-ready copy: numpy scalars/arrays to Python, NaN and infinities to None."""
    if isinstance(o, dict):
        return {str(k): clean(v) for k, v in o.items()}
    if isinstance(o, (list, tuple)):
        return [clean(v) for v in o]
    if isinstance(o, float):
        return None if not math.isfinite(o) else o
    if isinstance(o, (str, int, bool)) or o is None:
        return o
    return clean(_default(o))


def _default(o: Any) -> Any:
    import numpy as np

    if isinstance(o, np.integer):
        return int(o)
    if isinstance(o, np.bool_):
        return bool(o)
    if isinstance(o, np.floating):
        return float(o)
    if isinstance(o, np.ndarray):
        return o.tolist()
    raise TypeError(f"not JSON serialisable: {type(o)}")
