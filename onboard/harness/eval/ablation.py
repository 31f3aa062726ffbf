"""The ablation explained from its own measurements: why each method lands where it does, per run.

The paper's pattern (Table III, Run 5): +Geometric is the worst method (wrong associations
without appearance), +Uncertainty about odometry, +Semantics the best. :func:`explain` writes,
for every evaluated run, each association method's APE change against odometry next to its
association errors counted from the simulator's truth labels (:mod:`onboard.harness.eval.audit`),
and names where the pattern differs from the paper's and what the counts say about it. Nothing
here is tuned text: every sentence is filled from the numbers of the run.
"""

from __future__ import annotations

from typing import Any

ASSOCIATING = ("geometric", "uncertainty", "semantic-pa", "semantic-umap", "oracle")


def _pct(a: float | None, b: float | None) -> float | None:
    return None if a is None or not b else 100.0 * (a - b) / b


def _errors(m: dict) -> str:
    a = m.get("association") or {}
    if not a:
        return "no association audit"
    return (
        f"{a['merged_landmarks']} wrong-object merges ({a['merged_observations']}/{a['observations']} observations "
        f"of another object), {a['duplicate_landmarks']} duplicates, {a['phantom_landmarks']} phantoms"
    )


def _counted(d: dict) -> str:
    return ", ".join(f"{k.replace('_', ' ')} {v}" for k, v in d.items() if v) or "none"


def _cause_notes(by: dict[str, tuple[dict, float | None]]) -> list[str]:
    """What the cause counts (audit.map_causes) say: the recall the front end leaves to any back end, and what the
    misses and false landmarks of +Semantics and +Uncertainty are made of."""
    notes = []
    for key in ("semantic-pa", "uncertainty"):
        m = (by.get(key) or ({}, None))[0]
        c = m.get("causes") or {}
        if not c or not c.get("objects"):
            continue
        n, never = c["objects"], c["missed"]["never_ranged"]
        if key == "semantic-pa":
            notes.append(
                f"the front end never ranged {never} of {n} objects (no 3-D measurement of them), so no back end "
                f"can reach a recall above {(n - never) / n:.2f} here"
            )
        notes.append(
            f"{m.get('label', key)} misses: {_counted(c['missed'])}; false landmarks: {_counted(c['false_positives'])}"
        )
    return notes


def explain(results: dict[str, Any]) -> str:
    """Markdown: per run, each associating method against odometry, with its association errors."""
    lines: list[str] = []
    for _run, r in results["runs"].items():
        methods = r["methods"]
        odo = (methods.get("odometry") or {}).get("ape_rmse_m")
        rows = []
        for key in ASSOCIATING:
            m = methods.get(key)
            if not m:
                continue
            ch = _pct(m.get("ape_rmse_m"), odo)
            ape = "–" if m.get("ape_rmse_m") is None else f"{m['ape_rmse_m']:.2f} m"
            rows.append(
                (key, m, ch, f"{m['label']} {ape} ({'–' if ch is None else f'{ch:+.0f} %'} vs odometry): {_errors(m)}")
            )
        if not rows:
            continue
        lines.append(
            f"- **{r['title']}**"
            + (f" (odometry {odo:.2f} m)" if odo else "")
            + ": "
            + "; ".join(t for *_, t in rows)
            + "."
        )
        by = {k: (m, ch) for k, m, ch, _ in rows}
        notes = []
        geo, unc, sem = by.get("geometric"), by.get("uncertainty"), by.get("semantic-pa")
        if geo and sem and geo[1] is not None and sem[1] is not None and geo[1] <= sem[1]:
            ga = geo[0].get("association") or {}
            notes.append(
                "+Geometric is not the worst here, unlike the paper: it made "
                f"{ga.get('merged_landmarks', '?')} wrong-object merges on this layout (the paper's +Geometric "
                "loses to odometry through such merges); where objects are farther apart than the drift plus "
                "the 1 m radius, nearest neighbour associates correctly without appearance"
            )
        if unc and unc[1] is not None and unc[1] > 0:
            ua = unc[0].get("association") or {}
            notes.append(
                f"+Uncertainty is {unc[1]:+.0f} % against odometry with {ua.get('merged_landmarks', '?')} "
                f"wrong-object merges and {ua.get('duplicate_landmarks', '?')} duplicates: a merge is a false "
                "loop closure the Mahalanobis gate accepts when two objects lie within the uncertainty of the "
                "pose"
            )
        if sem and unc and sem[1] is not None and unc[1] is not None:
            sa, ua = sem[0].get("association") or {}, unc[0].get("association") or {}
            if sa and ua:
                notes.append(
                    f"appearance removes {ua['merged_landmarks'] - sa['merged_landmarks']:+d} merges "
                    f"(+Uncertainty {ua['merged_landmarks']} -> +Semantics {sa['merged_landmarks']}) and changes "
                    f"the duplicates by {sa['duplicate_landmarks'] - ua['duplicate_landmarks']:+d}"
                )
        notes += _cause_notes(by)
        for n in notes:
            lines.append(f"  - {n}.")
    if not lines:
        return ""
    return "\n".join(
        [
            "**The ablation explained** (APE change against odometry and the association errors behind it, "
            "counted from the simulator's truth labels)",
            "",
        ]
        + lines
    )
