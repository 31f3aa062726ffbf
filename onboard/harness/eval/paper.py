"""The paper's published numbers, to print beside OASIS' own (Tables II and III of the paper).

Only what the paper states is here: its Table III APE on Run 5 (the outdoor tank, the one
trajectory experiment with ground truth), and the ranges of its map precision and recall for
+Semantics (PA) over the runs. Where the paper gives no number for a cell, none is shown.
"""

from __future__ import annotations

from typing import Any

# Table III, Run 5: APE translation RMSE (m) per method; ORB-SLAM3 (the feature-based visual baseline, here the
# orb-vo method) tracked only 27 % of the run.
APE_M: dict[str, dict[str, float]] = {
    "run5": {
        "odometry": 0.58,
        "geometric": 1.40,
        "uncertainty": 0.60,
        "semantic-pa": 0.56,
        "oracle": 0.59,
        "orb-vo": 2.28,
    },
}
TRACKED_FRACTION: dict[str, dict[str, float]] = {"run5": {"orb-vo": 0.27}}
APE_NOTES = {
    "run5": "the paper's visual baseline is ORB-SLAM3 (2.28 m over the 27 % of the run it tracked), OASIS' "
    "is ORB visual odometry; the closed-set oracle is the paper's YOLOv8 one-hot baseline"
}
# Table II, +Semantics (PA) over the runs: precision and recall ranges
PA_PRECISION_RANGE = (0.41, 0.86)
PA_RECALL_RANGE = (0.60, 1.0)


def table_ape_vs_paper(results: dict[str, Any]) -> str:
    """APE of each evaluated method beside the paper's, for the runs the paper gives numbers for ("" if none)."""
    methods = [(m["key"], m["label"]) for m in results["methods"]]
    rows = []
    for run, r in results["runs"].items():
        paper = APE_M.get(run)
        if not paper:
            continue
        cells = []
        for key, _ in methods:
            m = r["methods"].get(key) or {}
            ours, theirs = m.get("ape_rmse_m"), paper.get(key)
            ours_s = "–" if ours is None else f"{ours:.2f}"
            theirs_s = "–" if theirs is None else f"{theirs:.2f}"
            v = m.get("visual") or {}
            if v and ours is not None:
                ours_s += f" ({100 * v['tracked_fraction']:.0f} %)"
            share = TRACKED_FRACTION.get(run, {}).get(key)
            if share is not None and theirs is not None:
                theirs_s += f" ({100 * share:.0f} %)"
            cells.append(f"{ours_s} / {theirs_s}")
        rows.append(f"| {r['title']} | " + " | ".join(cells) + f" | {APE_NOTES.get(run, '')} |")
    if not rows:
        return ""
    head = "| Run | " + " | ".join(label for _, label in methods) + " | paper's note |"
    sep = "|---|" + "---:|" * len(methods) + "---|"
    return "\n".join(
        [
            "**APE beside the paper** (m, OASIS / paper's Table III; a visual baseline with the share of the "
            "run it tracked; the paper's map precision and recall "
            f"for +Semantics (PA) range over {PA_PRECISION_RANGE[0]:g}-{PA_PRECISION_RANGE[1]:g} and "
            f"{PA_RECALL_RANGE[0]:g}-{PA_RECALL_RANGE[1]:g} across its runs)",
            "",
            head,
            sep,
        ]
        + rows
    )
