"""Association errors of one back end, counted from the simulator's truth labels (evaluation only).

On a simulated dive every object measurement carries the id of the true object its mask overlaps
best (:mod:`onboard.harness.eval.truth_labels`; -1 for a mask on no object), and every landmark
of the mapper keeps the histogram of the truth ids of the observations associated to it
(:attr:`onboard.mapping.landmarks.Landmark.truth_counts`; the association itself never reads
them). After the back end has run, the confirmed landmarks of the final map are audited:

- *wrong-object merges*: landmarks holding at least :data:`MERGE_MIN_OBSERVATIONS` observations
  of a true object other than their majority one (one wrong association may be a mislabelled
  mask at an object's border; two are an association error), and the number of such observations;
- *duplicates*: true objects that are the majority object of two or more landmarks (the extra
  landmarks are counted): the object was split;
- *phantoms*: landmarks whose observations lie on no true object (background, pool walls);
- *on distractors*: landmarks whose majority object is one the map score excludes.

These are what the map's precision and the APE come from: a merge pulls the trajectory toward a
wrong place (a false loop closure), a duplicate is a false positive and a lost loop closure.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Iterable
from dataclasses import asdict, dataclass
from typing import Any

MERGE_MIN_OBSERVATIONS = 2


@dataclass(frozen=True)
class AssociationAudit:
    """Counts over the confirmed landmarks of one final map."""

    landmarks: int  # confirmed landmarks audited
    observations: int  # their associated observations with a truth label
    merged_landmarks: int  # landmarks with >= MERGE_MIN_OBSERVATIONS observations of another object
    merged_observations: int  # observations of a landmark not of its majority object
    split_objects: int  # true objects that are the majority of >= 2 landmarks
    duplicate_landmarks: int  # landmarks beyond the first per true object
    phantom_landmarks: int  # landmarks with no labelled observation
    distractor_landmarks: int  # landmarks whose majority object the score excludes
    objects_mapped: int  # scored true objects that are some landmark's majority

    def as_dict(self) -> dict[str, int]:
        return asdict(self)


def audit_truth_counts(per_landmark: Iterable[Counter], scored_ids: set[int] | None = None) -> AssociationAudit:
    """Audit landmarks given, per landmark, the Counter of its observations' truth ids (-1 = none).

    ``scored_ids``: the true objects the map score counts (None = every labelled object)."""
    landmarks = observations = merged = merged_obs = phantoms = distractors = 0
    owners: Counter = Counter()
    for counts in per_landmark:
        landmarks += 1
        known = [(n, int(tid)) for tid, n in counts.items() if int(tid) >= 0 and n > 0]
        if not known:
            phantoms += 1
            continue
        known.sort(reverse=True)
        total = sum(n for n, _ in known)
        observations += total
        majority_n, majority = known[0]
        others = total - majority_n
        merged_obs += others
        if any(n >= MERGE_MIN_OBSERVATIONS for n, _ in known[1:]):
            merged += 1
        if scored_ids is not None and majority not in scored_ids:
            distractors += 1
            continue
        owners[majority] += 1
    split = sum(1 for n in owners.values() if n >= 2)
    duplicates = sum(n - 1 for n in owners.values())
    return AssociationAudit(
        landmarks, observations, merged, merged_obs, split, duplicates, phantoms, distractors, len(owners)
    )


def audit_components(
    components: Iterable[Any], scored_ids: set[int] | None = None, include_tentative: bool = False
) -> AssociationAudit | None:
    """Audit the landmark table of the first back-end component that has one (the mapper); None if none has."""
    for comp in components:
        table = getattr(comp, "table", None)
        landmarks = getattr(table, "landmarks", None)
        if not isinstance(landmarks, dict):
            continue
        chosen = [lm for lm in landmarks.values() if include_tentative or not lm.tentative]
        return audit_truth_counts([lm.truth_counts for lm in chosen], scored_ids)
    return None
