"""Landmarks: running normalised embeddings, observation counts, tentative state, semantic groups.

Positions are world NED (metres), covariances 3x3 world (m^2). A landmark starts *tentative*
(not in the factor graph): its position is the information-weighted fusion of its world-frame
observations, and its observations are kept until it is promoted after
``association.promote_after`` consistent observations taken from vehicle positions at least
``association.promote_min_baseline_m`` apart (multi-view consistency: a phantom made by a wrong
range or a background patch moves in the world as the viewpoint changes and stops associating,
a real object stays put), when they all enter the graph at once.
A tentative landmark not confirmed within ``association.tentative_max_age_s`` is discarded, so
one bad sonar range does not leave a phantom object.

Embeddings (``ObjectMeasurement.embedding``) are ``rows x dim`` with each row L2-normalised (1 row
for PA, 3 for UMAP). The similarity of two embeddings is the mean row-wise cosine, which is the
cosine of the flattened vectors. A landmark's embedding is the per-row normalised sum of its
observations' embeddings (a running normalised mean).
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass, field

import numpy as np

from onboard.bus import types as msgs


def parse_embedding(kind: str, rows: int, values) -> np.ndarray | None:
    """(rows, dim) float64 with unit rows, or None when absent or malformed."""
    v = np.asarray(values, dtype=np.float64).reshape(-1)
    rows = int(rows) if rows else 1
    if v.size == 0 or v.size % rows or not np.isfinite(v).all():
        return None
    e = v.reshape(rows, -1)
    n = np.linalg.norm(e, axis=1, keepdims=True)
    if np.any(n < 1e-12):
        return None
    return e / n


def cosine(a: np.ndarray | None, b: np.ndarray | None) -> float | None:
    """Mean row-wise cosine similarity of two embeddings; None when either is missing or shapes differ."""
    if a is None or b is None or a.shape != b.shape:
        return None
    return float(np.einsum("ij,ij->", a, b) / a.shape[0])


@dataclass
class PendingObservation:
    """An observation of a tentative landmark waiting for promotion: body-frame point at a keyframe."""

    keyframe: int
    point: np.ndarray  # (3,) m, body FRD of the keyframe
    cov: np.ndarray  # (3, 3) m^2


@dataclass
class Landmark:
    id: int
    tentative: bool
    position: np.ndarray  # (3,) world NED, m
    cov: np.ndarray  # (3, 3) world, m^2
    first_ns: int
    last_ns: int
    last_keyframe: int = -1
    count: int = 0
    embedding_kind: str = ""
    _emb_sum: np.ndarray | None = None
    class_counts: Counter = field(default_factory=Counter)
    truth_counts: Counter = field(default_factory=Counter)
    pending: list[PendingObservation] = field(default_factory=list)
    view_min: np.ndarray | None = None  # (3,) world NED, m: per-axis extremes of the observing vehicle positions
    view_max: np.ndarray | None = None
    _info: np.ndarray | None = None  # fusion (tentative / odometry-only map): sum of Sigma^-1
    _info_vec: np.ndarray | None = None  # sum of Sigma^-1 p

    @property
    def embedding(self) -> np.ndarray | None:
        if self._emb_sum is None:
            return None
        n = np.linalg.norm(self._emb_sum, axis=1, keepdims=True)
        return self._emb_sum / np.maximum(n, 1e-12)

    @property
    def class_id(self) -> int:
        known = [(n, c) for c, n in self.class_counts.items() if c >= 0]
        return max(known)[1] if known else -1

    @property
    def truth_id(self) -> int:
        """Majority simulator object id of the observations (-1 unknown); for evaluation only."""
        known = [(n, c) for c, n in self.truth_counts.items() if c >= 0]
        return max(known)[1] if known else -1

    def observe(
        self, stamp_ns: int, keyframe: int, embedding: np.ndarray | None, kind: str, class_id: int, truth_id: int
    ) -> None:
        """Count one associated observation and fold its embedding into the running mean."""
        self.count += 1
        self.last_ns = max(self.last_ns, stamp_ns)
        self.last_keyframe = max(self.last_keyframe, keyframe)
        self.class_counts[int(class_id)] += 1
        self.truth_counts[int(truth_id)] += 1
        if embedding is None:
            return
        if self._emb_sum is None:
            self._emb_sum = embedding.copy()
            self.embedding_kind = kind
        elif self._emb_sum.shape == embedding.shape:
            self._emb_sum += embedding

    def absorb(self, other: Landmark) -> None:
        """Fold ``other``'s observation counts, class and truth votes, embedding sum and views into this landmark
        (a tentative found to be this landmark again: :meth:`onboard.mapping.mapper.Mapper._merge_target`); the
        position is not touched (the mapper adds ``other``'s observations as factors)."""
        self.count += other.count
        self.last_ns = max(self.last_ns, other.last_ns)
        self.last_keyframe = max(self.last_keyframe, other.last_keyframe)
        self.class_counts.update(other.class_counts)
        self.truth_counts.update(other.truth_counts)
        if other._emb_sum is not None:
            if self._emb_sum is None:
                self._emb_sum, self.embedding_kind = other._emb_sum.copy(), other.embedding_kind
            elif self._emb_sum.shape == other._emb_sum.shape:
                self._emb_sum = self._emb_sum + other._emb_sum
        if other.view_min is not None and other.view_max is not None:
            self.note_view(other.view_min)
            self.note_view(other.view_max)

    def note_view(self, vehicle_world: np.ndarray) -> None:
        """Record the world position (NED, m) of the vehicle at an observation (for :attr:`baseline_m`)."""
        v = np.asarray(vehicle_world, dtype=float)
        if self.view_min is None:
            self.view_min, self.view_max = v.copy(), v.copy()
        else:
            self.view_min = np.minimum(self.view_min, v)
            self.view_max = np.maximum(self.view_max, v)

    @property
    def baseline_m(self) -> float:
        """Diagonal of the box of the observing vehicle positions, m: how far apart the views were.

        It bounds the largest distance between two views from above and is at least that distance
        divided by sqrt(3); 0 before the first view (or for views from one spot)."""
        if self.view_min is None:
            return 0.0
        return float(np.linalg.norm(self.view_max - self.view_min))

    def fuse(self, p_world: np.ndarray, cov_world: np.ndarray) -> None:
        """Information-weighted fusion of a world-frame point (observations treated as independent)."""
        info = np.linalg.inv(cov_world)
        if self._info is None:
            self._info, self._info_vec = info, info @ p_world
        else:
            self._info = self._info + info
            self._info_vec = self._info_vec + info @ p_world
        self.cov = np.linalg.inv(self._info)
        self.cov = 0.5 * (self.cov + self.cov.T)
        self.position = self.cov @ self._info_vec


class LandmarkTable:
    """All landmarks (tentative and promoted), keyed by id; ids are never reused."""

    def __init__(self, group_cosine_min: float) -> None:
        self.group_cosine_min = group_cosine_min
        self.landmarks: dict[int, Landmark] = {}
        self._next_id = 0
        self.discarded = 0
        self.discarded_truth: Counter = Counter()  # evaluation only: majority truth id of each discarded tentative

    def __len__(self) -> int:
        return len(self.landmarks)

    def create(self, stamp_ns: int, p_world: np.ndarray, cov_world: np.ndarray) -> Landmark:
        lm = Landmark(
            self._next_id, True, np.array(p_world, dtype=float), np.array(cov_world, dtype=float), stamp_ns, stamp_ns
        )
        lm.fuse(lm.position, lm.cov)
        self._next_id += 1
        self.landmarks[lm.id] = lm
        return lm

    def promoted(self) -> list[Landmark]:
        return [lm for lm in self.landmarks.values() if not lm.tentative]

    def tentatives(self) -> list[Landmark]:
        return [lm for lm in self.landmarks.values() if lm.tentative]

    def expire(self, now_ns: int, max_age_ns: int) -> list[int]:
        """Drop tentative landmarks not observed for ``max_age_ns``; returns their ids."""
        gone = [i for i, lm in self.landmarks.items() if lm.tentative and now_ns - lm.last_ns > max_age_ns]
        for i in gone:
            self.discarded_truth[self.landmarks[i].truth_id] += 1
            del self.landmarks[i]
        self.discarded += len(gone)
        return gone

    def semantic_groups(self, use_class: bool = False) -> dict[int, int]:
        """Group id per landmark: connected components of embedding cosine >= group_cosine_min.

        The group id is the smallest landmark id in the component, so it stays stable as the map
        grows. With ``use_class`` (the closed-set oracle) the group is the class id when known.
        Landmarks without an embedding form their own group.
        """
        ids = sorted(self.landmarks)
        groups = {i: i for i in ids}
        if use_class:
            for i in ids:
                c = self.landmarks[i].class_id
                if c >= 0:
                    groups[i] = c
            return groups
        with_emb = [(i, self.landmarks[i].embedding) for i in ids]
        by_shape: dict[tuple, list[tuple[int, np.ndarray]]] = {}
        for i, e in with_emb:
            if e is not None:
                by_shape.setdefault(e.shape, []).append((i, e))
        for members in by_shape.values():
            if len(members) < 2:
                continue
            lid = np.array([m[0] for m in members])
            E = np.stack([m[1].reshape(-1) for m in members]) / np.sqrt(members[0][1].shape[0])
            adj = (E @ E.T) >= self.group_cosine_min
            parent = list(range(len(members)))

            def find(a: int, parent: list[int] = parent) -> int:  # union-find over this group's members
                while parent[a] != a:
                    parent[a] = parent[parent[a]]
                    a = parent[a]
                return a

            for a, b in zip(*np.nonzero(np.triu(adj, 1))):
                ra, rb = find(int(a)), find(int(b))
                if ra != rb:
                    parent[max(ra, rb)] = min(ra, rb)
            for k in range(len(members)):
                groups[int(lid[k])] = int(lid[find(k)])
        return groups

    def to_msg(self, stamp_ns: int, keyframe_count: int, *, use_class_groups: bool = False) -> object:
        """The LandmarkMap message (world NED)."""
        groups = self.semantic_groups(use_class_groups)
        out = []
        for i in sorted(self.landmarks):
            lm = self.landmarks[i]
            e = lm.embedding
            out.append(
                msgs.Landmark(
                    id=int(lm.id),
                    position=msgs.point(lm.position),
                    covariance=msgs.f64(lm.cov, 9),
                    semantic_group=int(groups[i]),
                    class_id=int(lm.class_id),
                    observation_count=int(lm.count),
                    tentative=bool(lm.tentative),
                    embedding_kind=lm.embedding_kind if e is not None else "",
                    embedding_rows=int(e.shape[0]) if e is not None else 0,
                    embedding=msgs.f32(e.reshape(-1) if e is not None else []),
                )
            )
        return msgs.LandmarkMap(
            header=msgs.header(stamp_ns, "world"), keyframe_count=int(keyframe_count), landmarks=out
        )
