"""Figures like the paper's, as PNG (matplotlib, Agg backend; the ``plots`` extra).

Plan views of world NED: east is the horizontal axis, north the vertical one, metres, equal
aspect. Estimates are drawn after their trajectory alignment (in the ground truth's world).
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from onboard.harness.eval.metrics import CORRECT, DUPLICATE, FALSE_POSITIVE, MISPLACED, Trajectory

MATCH_STYLE = {
    CORRECT: dict(color="#2ca02c", ls="-", label="correct"),
    MISPLACED: dict(color="#ff7f0e", ls="-", label="misplaced"),
    DUPLICATE: dict(color="#d62728", ls="--", label="false positive (duplicate)"),
    FALSE_POSITIVE: dict(color="#d62728", ls="none", label="false positive"),
}
METHOD_COLORS = {
    "odometry": "#7f7f7f",
    "geometric": "#9467bd",
    "uncertainty": "#8c564b",
    "semantic-pa": "#1f77b4",
    "semantic-umap": "#17becf",
    "oracle": "#bcbd22",
    "orb-vo": "#e377c2",
}


def available() -> bool:
    try:
        import matplotlib  # noqa: F401
    except ImportError:
        return False
    return True


def _plt() -> Any:
    os.environ.setdefault("MPLBACKEND", "Agg")
    import matplotlib

    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    return plt


def _en(p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(east, north) plot coordinates of NED points."""
    p = np.asarray(p, dtype=float).reshape(-1, 3)
    return p[:, 1], p[:, 0]


def _save(fig: Any, path: Path) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110, bbox_inches="tight", metadata={"Software": None})
    _plt().close(fig)
    return path


def plot_trajectories(
    path: Path,
    truth: Trajectory,
    series: Sequence[tuple[str, str, Trajectory]],
    laps: Sequence[tuple[int, int]],
    title: str,
) -> Path:
    """Ground truth vs aligned estimates, with lap start (triangle) and end (square) markers.

    series: (method key, label, aligned trajectory in the truth world).
    """
    plt = _plt()
    fig, (ax, axz) = plt.subplots(1, 2, figsize=(12, 5.5), gridspec_kw={"width_ratios": [1.6, 1]})
    e, n = _en(truth.positions)
    ax.plot(e, n, color="black", lw=1.6, label="ground truth", zorder=3)
    t0 = truth.times_s[0] if len(truth) else 0.0
    axz.plot(truth.times_s - t0, truth.positions[:, 2], color="black", lw=1.4, label="ground truth")
    for key, label, traj in series:
        if len(traj) == 0:
            continue
        te, tn = _en(traj.positions)
        style = dict(color=METHOD_COLORS.get(key, None), lw=1.1, alpha=0.9)
        if key == "odometry":
            style.update(ls="--")
        ax.plot(te, tn, label=label, **style)
        axz.plot(traj.times_s - t0, traj.positions[:, 2], label=label, **style)
    cmap = plt.get_cmap("viridis")
    for k, (i, j) in enumerate(laps):
        c = cmap(k / max(1, len(laps) - 1))
        ax.plot(
            e[i],
            n[i],
            marker="^",
            ms=9,
            color=c,
            mec="black",
            zorder=5,
            ls="none",
            label="lap start" if k == 0 else None,
        )
        ax.plot(
            e[j], n[j], marker="s", ms=8, color=c, mec="black", zorder=5, ls="none", label="lap end" if k == 0 else None
        )
        ax.annotate(f"L{k + 1}", (e[i], n[i]), textcoords="offset points", xytext=(6, 6 + 9 * k), fontsize=8)
        for idx, ls in ((i, ":"), (j, "--")):
            axz.axvline(truth.times_s[idx] - t0, color=c, ls=ls, lw=0.8)
    ax.set_xlabel("east (m)")
    ax.set_ylabel("north (m)")
    ax.set_aspect("equal", adjustable="datalim")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc="best")
    ax.set_title(title)
    axz.set_xlabel("time (s)")
    axz.set_ylabel("depth (m, down)")
    axz.invert_yaxis()
    axz.grid(alpha=0.3)
    axz.set_title("depth")
    return _save(fig, path)


def plot_map(
    path: Path, objects_ned: np.ndarray, object_names: Sequence[str], score: Any, truth: Trajectory | None, title: str
) -> Path:
    """The map: ground-truth objects, landmarks coloured by semantic group, and match lines.

    score: a :class:`onboard.harness.eval.score.MethodScore` (its match holds the aligned landmarks, labels,
    pairs and nearest objects).
    """
    plt = _plt()
    m = score.match
    fig, ax = plt.subplots(figsize=(8.5, 7.5))
    if truth is not None and len(truth):
        te, tn = _en(truth.positions)
        ax.plot(te, tn, color="0.75", lw=0.8, zorder=1, label="ground-truth path")
    if score.ape is not None:
        ae, an = _en(score.ape.aligned_est.positions)
        ax.plot(
            ae,
            an,
            color=METHOD_COLORS.get(score.method, "C0"),
            lw=0.8,
            alpha=0.6,
            zorder=1,
            label=f"{score.label} path",
        )
    oe, on = _en(objects_ned)
    ax.scatter(
        oe,
        on,
        marker="s",
        s=60,
        facecolors="none",
        edgecolors="black",
        lw=1.4,
        zorder=4,
        label=f"ground-truth object ({len(oe)})",
    )
    for k in range(len(oe)):
        ax.add_patch(plt.Circle((oe[k], on[k]), m.radius_m, fill=False, ls=":", lw=0.6, color="0.4", zorder=2))
        if k < len(object_names) and object_names[k]:
            ax.annotate(
                object_names[k], (oe[k], on[k]), textcoords="offset points", xytext=(5, -10), fontsize=7, color="0.3"
            )
    est = m.aligned_estimated
    le, ln = _en(est)
    matched_truth = {i: j for i, j in m.pairs}
    drawn: set[str] = set()
    for i in range(len(le)):
        label = m.labels[i]
        style = MATCH_STYLE[label]
        if label == CORRECT:
            j = matched_truth[i]
        elif label in (DUPLICATE, MISPLACED):
            j = int(m.nearest[i])
        else:
            j = -1
        if j >= 0:
            name = f"{style['label']} ({m.labels.count(label)})" if label not in drawn else None
            ax.plot([le[i], oe[j]], [ln[i], on[j]], color=style["color"], ls=style["ls"], lw=1.3, zorder=3, label=name)
            drawn.add(label)
        elif label == FALSE_POSITIVE:
            name = f"{style['label']} ({m.labels.count(label)})" if label not in drawn else None
            ax.scatter([le[i]], [ln[i]], marker="x", s=80, color=style["color"], zorder=6, label=name)
            drawn.add(label)
    groups = np.asarray(score.landmarks.semantic_groups)
    if len(le):
        cmap = plt.get_cmap("tab20")
        colors = [cmap(int(g) % 20) if g >= 0 else (0.5, 0.5, 0.5, 1.0) for g in groups]
        ax.scatter(
            le,
            ln,
            c=colors,
            s=36,
            edgecolors="black",
            lw=0.5,
            zorder=5,
            label=f"landmark, coloured by semantic group ({len(set(groups.tolist()))} groups)",
        )
    ax.set_xlabel("east (m)")
    ax.set_ylabel("north (m)")
    ax.set_aspect("equal", adjustable="datalim")
    ax.grid(alpha=0.3)
    ax.set_title(
        f"{title}\nP={m.precision:.2f} R={m.recall:.2f} at {m.radius_m:g} m, "
        f"{m.n_estimated} landmarks / {m.n_truth} objects, {m.duplicates} duplicates"
    )
    ax.legend(fontsize=7, loc="best")
    return _save(fig, path)


def plot_pr_vs_radius(path: Path, scores: Sequence[Any], title: str) -> Path:
    """Precision and recall against the match radius, one line per method."""
    plt = _plt()
    fig, (ap, ar) = plt.subplots(1, 2, figsize=(11, 4.2), sharex=True)
    for s in scores:
        r = [c["radius_m"] for c in s.curve]
        style = dict(color=METHOD_COLORS.get(s.method), marker="o", ms=3, lw=1.3, label=s.label)
        ap.plot(r, [c["precision"] for c in s.curve], **style)
        ar.plot(r, [c["recall"] for c in s.curve], **style)
    for ax, name in ((ap, "precision"), (ar, "recall")):
        ax.set_xlabel("match radius (m)")
        ax.set_ylabel(name)
        ax.set_ylim(-0.02, 1.02)
        ax.grid(alpha=0.3)
    ap.set_title(f"{title}: precision")
    ar.set_title(f"{title}: recall")
    ar.legend(fontsize=8, loc="lower right")
    return _save(fig, path)


def plot_ape_summary(path: Path, table: dict[str, dict[str, float | None]], labels: dict[str, str]) -> Path:
    """Grouped bars of APE RMSE: runs on the axis, one bar per method. table[run][method] = metres."""
    plt = _plt()
    runs = list(table)
    methods = [m for m in labels if any(table[r].get(m) is not None for r in runs)]
    fig, ax = plt.subplots(figsize=(max(6, 1.6 * len(runs) + 2), 4.2))
    w = 0.8 / max(1, len(methods))
    for k, m in enumerate(methods):
        vals = [table[r].get(m) for r in runs]
        x = np.arange(len(runs)) + (k - (len(methods) - 1) / 2) * w
        ax.bar(x, [v if v is not None else 0 for v in vals], w, color=METHOD_COLORS.get(m), label=labels[m])
    ax.set_xticks(np.arange(len(runs)), runs)
    ax.set_ylabel("APE RMSE (m)")
    ax.grid(axis="y", alpha=0.3)
    ax.legend(fontsize=8)
    ax.set_title("trajectory error by method (lower is better)")
    return _save(fig, path)


def plot_vo_tracking(path: Path, visual: dict[str, Any], min_inliers: int, title: str) -> Path:
    """A visual baseline's matches and essential-matrix inliers per frame pair over the run, the lost-tracking
    threshold, and the pairs where tracking was lost (``visual``: the method's ``visual`` summary)."""
    plt = _plt()
    t = np.asarray(visual.get("pair_t_s", []), dtype=float)
    inl = np.asarray(visual.get("pair_inliers", []), dtype=float)
    mat = np.asarray(visual.get("pair_matches", []), dtype=float)
    tracked = np.asarray(visual.get("pair_tracked", []), dtype=bool)
    fig, ax = plt.subplots(figsize=(11, 3.6))
    ax.plot(t, mat, color="#bbbbbb", lw=1.0, label="matches (ratio test + cross-check)")
    ax.plot(t, inl, color=METHOD_COLORS["orb-vo"], lw=1.2, label="essential-matrix inliers")
    ax.axhline(min_inliers, color="k", ls="--", lw=0.8, label=f"min_inliers {min_inliers}")
    if t.size:
        ax.scatter(t[~tracked], np.zeros(int((~tracked).sum())), marker="|", color="#d62728", s=60, label="lost")
    ax.set_xlabel("time since the first frame (s)")
    ax.set_ylabel("count per frame pair")
    ax.set_yscale("symlog", linthresh=10)
    ax.grid(alpha=0.3)
    ax.set_title(
        f"{title}: ORB VO tracking ({100 * float(visual.get('tracked_fraction', 0.0)):.0f} % of pairs tracked)"
    )
    ax.legend(fontsize=8, loc="upper right")
    return _save(fig, path)
