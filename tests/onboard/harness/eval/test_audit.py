"""Association errors counted from truth labels: merges, duplicates, phantoms, distractors."""

from __future__ import annotations

from collections import Counter
from types import SimpleNamespace

import math

import numpy as np

from onboard.frames import RigidTransform
from onboard.harness.eval.audit import (
    BackendTrace,
    audit_components,
    audit_truth_counts,
    frames_in_fan,
    frontend_causes,
    frontend_summary,
    map_causes,
)


def test_merges_duplicates_phantoms_and_distractors_are_counted():
    per_landmark = [
        Counter({0: 5}),  # object 0, clean
        Counter({0: 2}),  # object 0 again: a duplicate
        Counter({1: 4, 2: 3}),  # objects 1 and 2 merged (3 wrong observations)
        Counter({2: 6, 3: 1}),  # object 2 with one stray observation: not a merge
        Counter({-1: 4}),  # on no object: a phantom
        Counter({9: 3}),  # on a distractor the score excludes
    ]
    a = audit_truth_counts(per_landmark, scored_ids={0, 1, 2, 3})
    assert a.landmarks == 6 and a.phantom_landmarks == 1 and a.distractor_landmarks == 1
    assert a.merged_landmarks == 1 and a.merged_observations == 3 + 1
    assert (a.duplicate_landmarks, a.split_objects) == (1, 1)
    assert a.objects_mapped == 3  # 0, 1, 2 (3 is never a majority)
    assert a.observations == 5 + 2 + 7 + 7 + 3


def test_the_mapper_table_is_audited_without_tentative_landmarks():
    lm = lambda counts, tentative=False: SimpleNamespace(truth_counts=Counter(counts), tentative=tentative)  # noqa: E731
    table = SimpleNamespace(landmarks={0: lm({0: 3}), 1: lm({0: 3}, tentative=True), 2: lm({1: 2, 0: 2})})
    comps = [SimpleNamespace(name="correction"), SimpleNamespace(name="mapper", table=table)]
    a = audit_components(comps)
    assert a.landmarks == 2 and a.duplicate_landmarks == 0 and a.merged_landmarks == 1
    assert audit_components(comps, include_tentative=True).duplicate_landmarks == 1
    assert audit_components([SimpleNamespace(name="x")]) is None


def test_each_missed_object_and_false_landmark_gets_its_cause():
    trace = BackendTrace(
        landmarks={
            10: (False, Counter({0: 6})),  # object 0, matched
            11: (False, Counter({0: 3})),  # object 0 again: a split
            12: (False, Counter({1: 5, 2: 3})),  # object 1, holding 3 of object 2: 2 merged into it
            13: (True, Counter({3: 2})),  # object 3 only tentative
            14: (False, Counter({4: 4})),  # object 4's landmark, beyond the radius
            15: (False, Counter({-1: 3})),  # a phantom
        },
        outcomes=Counter(
            {
                (0, "matched"): 9,
                (1, "matched"): 5,
                (2, "matched"): 3,
                (3, "new"): 1,
                (3, "matched"): 1,
                (4, "matched"): 4,
                (5, "ambiguous"): 2,
                (-1, "new"): 3,
            }
        ),
        discarded=Counter({6: 1}),
    )
    c = map_causes(
        trace,
        scored_ids=[0, 1, 2, 3, 4, 5, 6, 7],
        map_ids=[10, 11, 12, 14, 15],
        map_labels=["correct", "duplicate", "correct", "misplaced", "false_positive"],
        matched_objects=[0, 1],
    )
    assert c["mapped"] == 2 and c["objects"] == 8 and c["mapped_unobserved"] == 0
    lucky = map_causes(trace, [0, 7], [10], ["correct"], matched_objects=[7])  # object 0's landmark matched to 7
    assert lucky["mapped_unobserved"] == 1 and lucky["missed"]["misplaced"] == 1
    assert c["missed"] == {
        "never_ranged": 2,  # 6 and 7: no measurement of them reached the association
        "never_associated": 1,  # 5: every measurement ambiguous
        "not_confirmed": 1,  # 3: only a tentative landmark
        "merged_into_other": 1,  # 2: its observations sit in object 1's landmark
        "misplaced": 1,  # 4: its own landmark, beyond the radius
    }
    assert c["false_positives"] == {"split": 1, "misplaced": 1, "wrong_object": 0, "phantom": 1}
    assert c["measurements"]["ambiguous"] == 2 and c["background_measurements"]["new"] == 3


def test_the_front_end_stage_that_loses_each_object():
    """Object 0 ranged; 1 in view only from 30 m (beyond the 20 m window); 2 in view, never labelled (a found mask
    touched it twice); 3 discovered, its observations mostly outside the sonar's fan; 4 never in a frame."""
    stamps = [0, 1_000, 2_000]
    poses = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [2.0, 0.0, 0.0]])
    objects = np.array([[3.0, 0, 0], [31.0, 0, 0], [5.0, 0, 0], [4.0, 0, 0], [6.0, 0, 0]])
    truth = {
        "0": {"visible_ns": [0, 1_000], "discovered": 2, "fusion": {"ranged": 1, "outside_fov": 1}},
        "1": {"visible_ns": [0, 1_100], "discovered": 1, "fusion": {"outside_fov": 1}},
        "2": {"visible_ns": [900, 2_000], "overlapped": 2},
        "3": {"visible_ns": [0, 1_000, 2_000], "discovered": 3, "fusion": {"outside_fov": 2, "too_few_rays": 1}},
    }
    c = frontend_causes(truth, [0, 1, 2, 3, 4], objects, stamps, poses, (0.5, 20.0))
    assert c["stages"] == {"not_in_view": 2, "not_in_fan": 0, "not_discovered": 1, "not_ranged": 1, "ranged": 1}
    assert c["not_ranged_by"] == {"outside_fov": 1}
    rows = {r["id"]: r for r in c["objects"]}
    assert [rows[i]["stage"] for i in range(5)] == [
        "ranged",
        "not_in_view",
        "not_discovered",
        "not_ranged",
        "not_in_view",
    ]
    assert rows[1]["frames_in_view"] == 0 and rows[2]["frames_overlapped"] == 2 and rows[3]["cause"] == "outside_fov"
    line = frontend_summary(c, {3: "paddle"})
    assert "1/5 objects ranged" in line and "#3 paddle not ranged (outside_fov)" in line
    # with the sonar-fan counts (frames in view, frames discovered): 2 never had its centre in the fan, 3 had
    fan = {0: (1, 1), 1: (0, 0), 2: (0, 0), 3: (2, 0), 4: (0, 0)}
    c = frontend_causes(truth, [0, 1, 2, 3, 4], objects, stamps, poses, (0.5, 20.0), fan)
    assert c["stages"] == {"not_in_view": 2, "not_in_fan": 1, "not_discovered": 0, "not_ranged": 1, "ranged": 1}
    assert "(centre in the sonar fan 2), discovered 3 (in the fan 0)" in frontend_summary(c)


def test_frames_with_the_object_centre_in_the_sonar_fan():
    """Sonar at the body origin, level; the vehicle at the origin heading north, then east (yaw 90 deg). A 60 x 12 deg
    fan: an object 3 m north, 0.2 m below (elevation 3.8 deg) is in it heading north, not heading east (bearing -90
    deg); 0.5 m below (9.5 deg) it is out of it; 12 m away it is beyond the 10 m range window."""
    ident = RigidTransform(np.eye(3), np.zeros(3))
    stamps = [0, 10]
    poses = np.zeros((2, 3))
    c, s = math.cos(math.pi / 4), math.sin(math.pi / 4)
    quats = np.array([[1.0, 0, 0, 0], [c, 0, 0, s]])
    fan = (math.radians(60), math.radians(12))

    def n(pos, visible):
        return frames_in_fan(visible, np.array(pos), stamps, poses, quats, ident, fan, (0.5, 10.0))

    assert n([3.0, 0, 0.2], [0, 10]) == 1
    assert n([3.0, 0, 0.5], [0, 10]) == 0
    assert n([12.0, 0, 0.2], [0]) == 0
    assert n([0.0, 3.0, 0.2], [0, 10]) == 1  # east of the vehicle: in the fan once it heads east
