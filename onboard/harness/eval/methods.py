"""The ablation of the paper's Table III: which configuration each evaluated method runs.

Each method is a data-association setting of the mapper (``association.method``) plus the
per-object embedding the perception computes (``perception.embedding``). ``Odometry`` is the EKF
dead reckoning itself: its trajectory is ``nav/odometry``; its map is the one the mapper builds
without association (every measurement a new landmark, per the mapper's ``odometry`` mode).

``orb-vo`` is of another kind (``kind="visual"``): the feature-based visual baseline of the paper's
ORB-SLAM3 column, ORB visual odometry over the dive's camera frames scaled by the DVL or the fixes
(onboard/harness/eval/visual_baseline.py). It needs no front end and makes no map; it is scored on
the tracked part of the run, with the tracked fraction beside its APE.
"""

from __future__ import annotations

import importlib.util
from dataclasses import dataclass

from onboard.config import OasisConfig, apply_overrides, asdict, from_dict


@dataclass(frozen=True)
class Method:
    key: str  # CLI and JSON name
    label: str  # table column, as in the paper
    association: str  # association.method
    embedding: str  # perception.embedding
    trajectory_stream: str  # the stream whose poses are scored for APE
    requires: str = ""  # an optional Python module the method needs ("" = none)
    kind: str = "backend"  # backend: a mapper configuration on the front end; visual: the VO baseline (no map)

    @property
    def visual(self) -> bool:
        return self.kind == "visual"

    def available(self) -> bool:
        return not self.requires or importlib.util.find_spec(self.requires) is not None

    def config(self, base: OasisConfig) -> OasisConfig:
        """``base`` with this method's association and embedding."""
        data = apply_overrides(
            asdict(base), [f'association.method="{self.association}"', f'perception.embedding="{self.embedding}"']
        )
        return from_dict(data)


METHODS: tuple[Method, ...] = (
    Method("odometry", "Odometry", "odometry", "pa", "nav/odometry"),
    Method("geometric", "+Geometric", "geometric", "pa", "nav/corrected"),
    Method("uncertainty", "+Uncertainty", "uncertainty", "pa", "nav/corrected"),
    Method("semantic-pa", "+Semantics (PA)", "semantic", "pa", "nav/corrected"),
    Method("semantic-umap", "+Semantics (UMAP)", "semantic", "umap", "nav/corrected", requires="umap"),
    Method("oracle", "Closed-set oracle", "oracle", "pa", "nav/corrected"),
    Method("orb-vo", "ORB VO", "odometry", "pa", "", kind="visual"),
)

BY_KEY: dict[str, Method] = {m.key: m for m in METHODS}
ALIASES = {
    "odom": "odometry",
    "semantic": "semantic-pa",
    "semantics": "semantic-pa",
    "pa": "semantic-pa",
    "umap": "semantic-umap",
    "closed-set": "oracle",
    "orb": "orb-vo",
    "vo": "orb-vo",
    "orb-slam": "orb-vo",
}


def select(keys: list[str] | None) -> tuple[list[Method], list[str]]:
    """The methods to run (in table order) and notes on those skipped (unknown or unavailable)."""
    notes: list[str] = []
    if not keys:
        chosen = list(METHODS)
    else:
        wanted = set()
        for k in keys:
            k = ALIASES.get(k.strip().lower(), k.strip().lower())
            if k not in BY_KEY:
                raise ValueError(f"unknown method {k!r}; known: {', '.join(BY_KEY)}")
            wanted.add(k)
        chosen = [m for m in METHODS if m.key in wanted]
    out = []
    for m in chosen:
        if m.available():
            out.append(m)
        else:
            notes.append(
                f"{m.label} skipped: needs the Python module '{m.requires}' (pip install 'oasis-slam[{m.requires}]')"
            )
    return out, notes
