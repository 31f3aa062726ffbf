"""Association errors counted from truth labels: merges, duplicates, phantoms, distractors."""

from __future__ import annotations

from collections import Counter
from types import SimpleNamespace

from onboard.harness.eval.audit import audit_components, audit_truth_counts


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
