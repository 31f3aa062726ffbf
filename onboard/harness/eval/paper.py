"""The paper's published numbers, to print beside OASIS' own (Tables II and III of the paper).

Only what the paper states is here: its Table III APE on Run 5 (the outdoor tank, the one
trajectory experiment with ground truth), and the ranges of its map precision and recall for
+Semantics (PA) over the runs. Where the paper gives no number for a cell, none is shown.
"""

from __future__ import annotations

from typing import Any

# Table III, Run 5: APE translation RMSE (m) per method; ORB-SLAM3 tracked only 27 % of the run.
APE_M: dict[str, dict[str, float]] = {
    "run5": {"odometry": 0.58, "geometric": 1.40, "uncertainty": 0.60, "semantic-pa": 0.56, "oracle": 0.59},
}
APE_NOTES = {"run5": "ORB-SLAM3 2.28 m over the 27 % of the run it tracked; the closed-set oracle is the paper's "
                     "YOLOv8 one-hot baseline"}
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
            ours = (r["methods"].get(key) or {}).get("ape_rmse_m")
            theirs = paper.get(key)
            cells.append(f"{'–' if ours is None else f'{ours:.2f}'} / {'–' if theirs is None else f'{theirs:.2f}'}")
        rows.append(f"| {r['title']} | " + " | ".join(cells) + f" | {APE_NOTES.get(run, '')} |")
    if not rows:
        return ""
    head = "| Run | " + " | ".join(label for _, label in methods) + " | paper's note |"
    sep = "|---|" + "---:|" * len(methods) + "---|"
    return "\n".join(["**APE beside the paper** (m, OASIS / paper's Table III; the paper's map precision and recall "
                      f"for +Semantics (PA) range over {PA_PRECISION_RANGE[0]:g}-{PA_PRECISION_RANGE[1]:g} and "
                      f"{PA_RECALL_RANGE[0]:g}-{PA_RECALL_RANGE[1]:g} across its runs)", "", head, sep] + rows)
