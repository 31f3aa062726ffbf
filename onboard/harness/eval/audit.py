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

import math
from collections import Counter
from collections.abc import Iterable
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from onboard.frames import rot_from_quat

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


# --- why an object is missing from the map, why a landmark is a false positive ------------------------------------

MISSED_CAUSES = ("never_ranged", "never_associated", "not_confirmed", "merged_into_other", "misplaced")
FALSE_CAUSES = ("split", "misplaced", "wrong_object", "phantom")
OUTCOMES = ("matched", "new", "ambiguous", "uncertain", "dropped")


@dataclass(frozen=True)
class BackendTrace:
    """What the audit needs from the mapper once the back end has run (read by :func:`trace_components`).

    ``landmarks``: id -> (tentative, Counter of the truth ids of its observations); ``outcomes``: (truth id,
    association outcome) -> measurements (:attr:`onboard.mapping.mapper.Mapper.truth_outcomes`); ``discarded``:
    truth id -> tentative landmarks of that majority object discarded unconfirmed."""

    landmarks: dict[int, tuple[bool, Counter]]
    outcomes: Counter
    discarded: Counter


def trace_components(components: Iterable[Any]) -> BackendTrace | None:
    """The :class:`BackendTrace` of the first back-end component with a landmark table (the mapper); None if none."""
    for comp in components:
        table = getattr(comp, "table", None)
        landmarks = getattr(table, "landmarks", None)
        if not isinstance(landmarks, dict):
            continue
        return BackendTrace(
            {int(i): (bool(lm.tentative), Counter(lm.truth_counts)) for i, lm in landmarks.items()},
            Counter(getattr(comp, "truth_outcomes", Counter())),
            Counter(getattr(table, "discarded_truth", Counter())),
        )
    return None


def _majority(counts: Counter) -> int:
    known = [(n, int(t)) for t, n in counts.items() if int(t) >= 0 and n > 0]
    return max(known)[1] if known else -1


def map_causes(
    trace: BackendTrace,
    scored_ids: Iterable[int],
    map_ids: Iterable[int],
    map_labels: Iterable[str],
    matched_objects: Iterable[int],
) -> dict[str, Any]:
    """Counted causes of the map's misses (recall) and false positives (precision).

    ``scored_ids``: the true objects the score counts; ``map_ids`` / ``map_labels``: the scored map's landmark ids and
    their match labels (onboard/harness/eval/metrics.py ``MapMatch.labels``); ``matched_objects``: the truth ids the
    score matched. Each scored object not matched gets the first cause that holds, in the order of the pipeline:

    - ``never_ranged``: no 3-D measurement carries it (the front end never discovered or never ranged it);
    - ``never_associated``: measured, but every measurement was discarded (ambiguous, uncertain, dropped) or went to
      landmarks of other objects by ones (fewer than :data:`MERGE_MIN_OBSERVATIONS`);
    - ``not_confirmed``: it is the majority of a tentative landmark only (still tentative or discarded unconfirmed:
      too few observations for ``association.promote_after``);
    - ``merged_into_other``: no confirmed landmark of its own, and >= :data:`MERGE_MIN_OBSERVATIONS` of its
      observations sit in another object's landmark (a wrong association);
    - ``misplaced``: a confirmed landmark of its own, but beyond the match radius (or matched to another object).

    Each false positive of the map (label not correct, not excluded) gets: ``phantom`` (no labelled observation),
    ``split`` (its majority object has another confirmed landmark: a duplicate), ``wrong_object`` (its majority
    object is its only one, yet the score matched that object to a landmark of another object: associations crossed),
    else ``misplaced`` (the object's only landmark, beyond the radius).
    """
    scored = {int(i) for i in scored_ids}
    matched = {int(i) for i in matched_objects}
    confirmed = {i: c for i, (tent, c) in trace.landmarks.items() if not tent}
    owners: Counter = Counter(_majority(c) for c in confirmed.values())
    tentative_owned = {_majority(c) for tent, c in trace.landmarks.values() if tent}
    measured: Counter = Counter()
    outcomes: dict[str, int] = {k: 0 for k in OUTCOMES}
    background: dict[str, int] = {k: 0 for k in OUTCOMES}
    for (tid, outcome), n in trace.outcomes.items():
        if int(tid) in scored:
            measured[int(tid)] += n
            outcomes[outcome] = outcomes.get(outcome, 0) + n
        elif int(tid) < 0:
            background[outcome] = background.get(outcome, 0) + n
    missed: dict[str, int] = {k: 0 for k in MISSED_CAUSES}
    never_ranged_ids = []
    for o in sorted(scored - matched):
        if measured[o] == 0:
            missed["never_ranged"] += 1
            never_ranged_ids.append(o)
        elif owners[o] > 0:
            missed["misplaced"] += 1
        elif any(c.get(o, 0) >= MERGE_MIN_OBSERVATIONS for c in confirmed.values()):
            missed["merged_into_other"] += 1
        elif o in tentative_owned or trace.discarded.get(o, 0) > 0:
            missed["not_confirmed"] += 1
        else:
            missed["never_associated"] += 1
    false: dict[str, int] = {k: 0 for k in FALSE_CAUSES}
    for lid, label in zip(map_ids, map_labels):
        if label in ("correct", "excluded"):
            continue
        counts = confirmed.get(int(lid))
        majority = _majority(counts) if counts is not None else -1
        if majority < 0:
            false["phantom"] += 1
        elif owners[majority] >= 2:
            false["split"] += 1
        elif majority in matched:
            false["wrong_object"] += 1
        else:
            false["misplaced"] += 1
    return {
        "objects": len(scored),
        "mapped": len(matched & scored),
        # matched by position to a landmark although no measurement of the object reached the back end: the landmark
        # is another object's, lying within the radius (the score counts it, the association did not earn it)
        "mapped_unobserved": sum(1 for o in matched & scored if measured[o] == 0),
        "missed": missed,
        "never_ranged_ids": never_ranged_ids,
        "false_positives": false,
        "measurements": outcomes,  # of the scored objects, by association outcome
        "background_measurements": background,  # on no object (-1)
        "discarded_tentatives": int(sum(trace.discarded.values())),
    }


def causes_summary(c: dict[str, Any]) -> str:
    """One line of :func:`map_causes`."""
    missed = ", ".join(f"{k.replace('_', ' ')} {v}" for k, v in c["missed"].items() if v) or "none"
    false = ", ".join(f"{k.replace('_', ' ')} {v}" for k, v in c["false_positives"].items() if v) or "none"
    meas = c["measurements"]
    return (
        f"causes: {c['mapped']}/{c['objects']} objects mapped ({c.get('mapped_unobserved', 0)} of them never "
        f"measured: another object's landmark within the radius); missed: {missed}; false positives: {false}; "
        f"measurements of objects: " + ", ".join(f"{k} {meas.get(k, 0)}" for k in OUTCOMES)
    )


# --- where the front end loses an object: view, discovery, fusion ----------------------------------------------------

FRONTEND_STAGES = ("not_in_view", "not_in_fan", "not_discovered", "not_ranged", "ranged")


def frontend_causes(
    truth_stats: dict[str, dict[str, Any]],
    object_ids: Iterable[int],
    object_positions: Any,
    truth_stamps_ns: Any,
    truth_positions: Any,
    range_window_m: tuple[float, float],
    fan_frames: dict[int, tuple[int, int | None]] | None = None,
) -> dict[str, Any]:
    """Per true object, the first front-end stage that loses it, from the front end's ``StageStats.truth``
    (onboard/harness/eval/pipeline.py: the truth labeller's per-object frames and the fusion's outcomes).

    ``object_positions`` (K, 3) world NED m of ``object_ids``; ``truth_stamps_ns`` / ``truth_positions`` the true body
    trajectory; ``range_window_m`` the fusion's (range_min_m, range_max_m). Stages, in pipeline order:

    - ``not_in_view``: in no processed frame is its true mask in the image with the vehicle within the range window of
      the object's centre (the nearest true pose in time);
    - ``not_discovered``: in view, but no found mask labelled it (``overlapped``: frames where a found mask overlapped
      its true mask without reaching ``eval.truth_label_min_iou``, a partial or merged mask);
    - ``not_ranged``: discovered, but the fusion ranged none of its observations (``fusion``: the outcome counts,
      onboard/nav/fusion.py ``OUTCOMES``; ``cause``: its most frequent rejecting check);
    - ``ranged``: at least one measurement left the fusion.

    ``fan_frames`` (optional, :func:`frames_in_fan`): per object, (frames in view, frames discovered) with its centre
    inside the sonar's nominal fan. With it, an object never ranged whose centre was never in the fan while in view
    is ``not_in_fan`` (the mount's geometry: the fusion may still range a part of it, it did not), checked before
    discovery.
    """
    ts = np.asarray(truth_stamps_ns, dtype=np.int64)
    tp = np.asarray(truth_positions, dtype=float)
    lo, hi = range_window_m
    rows = []
    counts: dict[str, int] = {k: 0 for k in FRONTEND_STAGES}
    checks: Counter = Counter()
    for oid, pos in zip(object_ids, np.asarray(object_positions, dtype=float)):
        entry = truth_stats.get(str(int(oid)), {})
        fusion = {k: int(v) for k, v in entry.get("fusion", {}).items()}
        in_view = 0
        stamps = np.asarray(entry.get("visible_ns", []), dtype=np.int64)
        if stamps.size and ts.size:
            idx = np.clip(np.searchsorted(ts, stamps), 0, ts.size - 1)
            prev = np.clip(idx - 1, 0, ts.size - 1)
            idx = np.where(np.abs(ts[prev] - stamps) < np.abs(ts[idx] - stamps), prev, idx)
            dist = np.linalg.norm(tp[idx] - pos[None, :], axis=1)
            in_view = int(np.count_nonzero((dist >= lo) & (dist <= hi)))
        cause = ""
        in_fan, found_in_fan = (None, None) if fan_frames is None else fan_frames.get(int(oid), (0, 0))
        if fusion.get("ranged", 0) > 0:
            stage = "ranged"
        elif in_view == 0:
            stage = "not_in_view"
        elif in_fan == 0:
            stage = "not_in_fan"
        elif int(entry.get("discovered", 0)) == 0 and sum(fusion.values()) == 0:
            stage = "not_discovered"
        else:
            stage = "not_ranged"
            rejected = {k: v for k, v in fusion.items() if k != "ranged" and v > 0}
            cause = max(rejected, key=lambda k: rejected[k]) if rejected else ""
            checks[cause] += 1
        counts[stage] += 1
        rows.append(
            {
                "id": int(oid),
                "stage": stage,
                "cause": cause,
                "frames_in_view": in_view,
                "frames_discovered": int(entry.get("discovered", 0)),
                "frames_overlapped": int(entry.get("overlapped", 0)),
                "frames_in_fan": in_fan,
                "frames_discovered_in_fan": found_in_fan,
                "fusion": fusion,
            }
        )
    return {"stages": counts, "not_ranged_by": dict(checks), "objects": rows}


def frontend_summary(c: dict[str, Any], names: dict[int, str] | None = None) -> str:
    """One line of :func:`frontend_causes`, then the objects it lost (id, class, stage, counts)."""
    st = c["stages"]
    by = ", ".join(f"{k.replace('_', ' ')} {v}" for k, v in sorted(c["not_ranged_by"].items())) or "-"
    lost = []
    for r in c["objects"]:
        if r["stage"] == "ranged":
            continue
        name = (names or {}).get(r["id"], "")
        fusion = " ".join(f"{k}={v}" for k, v in sorted(r["fusion"].items())) or "-"
        lost.append(
            f"#{r['id']} {name} {r['stage'].replace('_', ' ')}{' (' + r['cause'] + ')' if r['cause'] else ''}: "
            f"frames in view {r['frames_in_view']}"
            + ("" if r.get("frames_in_fan") is None else f" (centre in the sonar fan {r['frames_in_fan']})")
            + f", discovered {r['frames_discovered']}"
            + ("" if r.get("frames_discovered_in_fan") is None else f" (in the fan {r['frames_discovered_in_fan']})")
            + ", overlapped unlabelled "
            f"{r['frames_overlapped']}, fusion {fusion}"
        )
    head = (
        f"front end: {st['ranged']}/{sum(st.values())} objects ranged; lost: not in view {st['not_in_view']}, "
        f"not in the sonar fan {st['not_in_fan']}, not discovered {st['not_discovered']}, not ranged {st['not_ranged']} (by {by})"
    )
    return "; ".join([head, *lost])


def frames_in_fan(
    visible_ns: Any,
    position: Any,
    truth_stamps_ns: Any,
    truth_positions: Any,
    truth_quats_wxyz: Any,
    body_T_sonar: Any,
    apertures_rad: tuple[float, float],
    range_window_m: tuple[float, float],
) -> int:
    """How many of the frames ``visible_ns`` have the object's centre ``position`` (world NED m) inside the sonar's
    nominal fan: |bearing| <= half the horizontal aperture, |elevation| <= half the vertical one (``apertures_rad``,
    sonar frame x forward, z down) and range within ``range_window_m``, at the nearest true pose in time;
    ``body_T_sonar`` an :class:`onboard.frames.RigidTransform`."""
    stamps = np.asarray(visible_ns, dtype=np.int64)
    ts = np.asarray(truth_stamps_ns, dtype=np.int64)
    if not stamps.size or not ts.size or truth_quats_wxyz is None:
        return 0
    idx = np.clip(np.searchsorted(ts, stamps), 0, ts.size - 1)
    sonar_T_body = body_T_sonar.inverse()
    n = 0
    for i in idx:
        world_R_body = rot_from_quat(np.asarray(truth_quats_wxyz[i], dtype=float))
        p_s = sonar_T_body.apply(world_R_body.T @ (np.asarray(position, dtype=float) - truth_positions[i]))
        r = float(np.linalg.norm(p_s))
        bearing = math.atan2(p_s[1], p_s[0])
        elevation = math.atan2(p_s[2], math.hypot(p_s[0], p_s[1]))
        if (
            range_window_m[0] <= r <= range_window_m[1]
            and abs(bearing) <= 0.5 * apertures_rad[0]
            and abs(elevation) <= 0.5 * apertures_rad[1]
        ):
            n += 1
    return n
