"""Landmarks: embeddings, fusion, expiry, semantic groups, the map message."""

from __future__ import annotations

import numpy as np

from onboard.bus import types as msgs
from onboard.mapping.landmarks import LandmarkTable, cosine, parse_embedding


def test_parse_embedding_normalises_rows_and_rejects_garbage():
    e = parse_embedding("umap", 2, [3.0, 4.0, 0.0, 2.0])
    assert np.allclose(e, [[0.6, 0.8], [0.0, 1.0]])
    assert parse_embedding("pa", 1, []) is None
    assert parse_embedding("pa", 2, [1.0, 2.0, 3.0]) is None
    assert parse_embedding("pa", 1, [float("nan"), 1.0]) is None
    assert parse_embedding("pa", 1, [0.0, 0.0]) is None


def test_cosine_is_the_mean_row_cosine():
    a = np.array([[1.0, 0.0], [0.0, 1.0]])
    b = np.array([[1.0, 0.0], [1.0, 0.0]])
    assert cosine(a, b) == 0.5
    assert cosine(a, None) is None
    assert cosine(a, np.ones((1, 2))) is None


def test_running_embedding_count_and_class():
    t = LandmarkTable(0.9)
    lm = t.create(0, np.zeros(3), np.eye(3))
    lm.observe(1, 0, np.array([[1.0, 0.0]]), "pa", 3, 7)
    lm.observe(2, 1, np.array([[0.0, 1.0]]), "pa", 3, 7)
    lm.observe(3, 2, np.array([[0.0, 1.0]]), "pa", 4, 7)
    assert lm.count == 3 and lm.class_id == 3 and lm.truth_id == 7
    assert np.allclose(lm.embedding, [[1 / np.sqrt(5), 2 / np.sqrt(5)]])
    assert abs(np.linalg.norm(lm.embedding) - 1) < 1e-12


def test_fusion_is_information_weighted():
    t = LandmarkTable(0.9)
    lm = t.create(0, np.array([0.0, 0.0, 0.0]), np.diag([1.0, 1.0, 1.0]))
    lm.fuse(np.array([2.0, 0.0, 0.0]), np.diag([1.0, 4.0, 1.0]))
    assert np.allclose(lm.position, [1.0, 0.0, 0.0])
    assert np.allclose(np.diag(lm.cov), [0.5, 0.8, 0.5])


def test_tentative_landmarks_expire():
    t = LandmarkTable(0.9)
    old = t.create(0, np.zeros(3), np.eye(3))
    kept = t.create(5_000_000_000, np.ones(3), np.eye(3))
    promoted = t.create(0, np.ones(3), np.eye(3))
    promoted.tentative = False
    assert t.expire(6_000_000_000, 2_000_000_000) == [old.id]
    assert set(t.landmarks) == {kept.id, promoted.id} and t.discarded == 1


def test_semantic_groups_are_components_labelled_by_the_smallest_id():
    rng = np.random.default_rng(0)
    looks = rng.normal(size=(2, 16))
    looks /= np.linalg.norm(looks, axis=1, keepdims=True)
    t = LandmarkTable(0.8)
    kinds = [0, 1, 0, 1, 0]
    for k in kinds:
        lm = t.create(0, np.zeros(3), np.eye(3))
        e = looks[k] + 0.1 * rng.normal(size=16)
        lm.observe(0, 0, (e / np.linalg.norm(e))[None], "pa", k, -1)
    t.create(0, np.zeros(3), np.eye(3))  # no embedding: its own group
    g = t.semantic_groups()
    assert g == {0: 0, 1: 1, 2: 0, 3: 1, 4: 0, 5: 5}
    assert t.semantic_groups(use_class=True)[3] == 1


def test_map_message_round_trips():
    t = LandmarkTable(0.8)
    lm = t.create(0, np.array([1.0, 2.0, 3.0]), np.eye(3) * 0.04)
    lm.observe(0, 0, np.array([[0.6, 0.8]]), "pa", 2, -1)
    lm.tentative = False
    t.create(0, np.zeros(3), np.eye(3))
    m = msgs.decode(msgs.encode(t.to_msg(42, 7)), "oasis_msgs/msg/LandmarkMap")
    assert m.keyframe_count == 7 and msgs.stamp_ns(m) == 42 and m.header.frame_id == "world"
    a, b = m.landmarks
    assert (a.id, a.tentative, a.class_id, a.observation_count, a.embedding_kind, a.embedding_rows) == (
        0,
        False,
        2,
        1,
        "pa",
        1,
    )
    assert np.allclose(a.embedding, [0.6, 0.8]) and np.allclose(
        np.asarray(a.covariance).reshape(3, 3), np.eye(3) * 0.04
    )
    assert b.tentative and b.embedding_rows == 0 and len(b.embedding) == 0


def test_baseline_is_the_diagonal_of_the_view_box():
    import pytest

    lm = LandmarkTable(0.85).create(0, np.zeros(3), np.eye(3))
    assert lm.baseline_m == 0.0
    lm.note_view(np.array([1.0, 2.0, 3.0]))
    assert lm.baseline_m == 0.0
    lm.note_view(np.array([4.0, 2.0, 3.0]))  # 3 m north
    assert lm.baseline_m == pytest.approx(3.0)
    lm.note_view(np.array([2.0, 6.0, 3.0]))  # box 3 x 4 x 0: diagonal 5
    assert lm.baseline_m == pytest.approx(5.0)
