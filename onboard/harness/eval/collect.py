"""Bus messages -> arrays for the metrics: trajectories, the final landmark map, ground-truth objects.

:class:`Collector` is a LockstepPipeline tap (``tap(stream, stamp_ns, msg)``) and equally a bus
subscriber callback for the live demo (:meth:`Collector.on`). It keeps every pose of the
trajectory streams it is asked for, the newest landmark map and the newest ground-truth object
list, and counts every stream it sees. Frames: world NED metres, body FRD.
"""

from __future__ import annotations

import dataclasses
import threading
from collections import Counter
from dataclasses import dataclass
from typing import Any

import numpy as np

from onboard.bus import types as msgs
from onboard.harness.eval.metrics import Trajectory

TRAJECTORY_STREAMS = ("nav/odometry", "nav/map_estimate", "nav/corrected", "sim/truth_pose")
# the three estimates scored for every method: the EKF, what the map says, what is sent to the autopilot
SCORED_STREAMS = {"odometry": "nav/odometry", "map": "nav/map_estimate", "sent": "nav/corrected"}


@dataclass(frozen=True)
class LandmarkArrays:
    """A LandmarkMap as arrays (world NED, metres)."""

    stamp_ns: int
    ids: np.ndarray  # (M,) uint32
    positions: np.ndarray  # (M, 3) m
    covariances: np.ndarray  # (M, 3, 3) m^2
    semantic_groups: np.ndarray  # (M,) int32
    class_ids: np.ndarray  # (M,) int32, -1 unknown
    observation_counts: np.ndarray
    tentative: np.ndarray  # (M,) bool
    keyframe_count: int

    def confirmed(self) -> LandmarkArrays:
        """Only promoted landmarks (tentative ones are not part of the map yet)."""
        k = ~self.tentative
        return LandmarkArrays(
            self.stamp_ns,
            self.ids[k],
            self.positions[k],
            self.covariances[k],
            self.semantic_groups[k],
            self.class_ids[k],
            self.observation_counts[k],
            self.tentative[k],
            self.keyframe_count,
        )

    def __len__(self) -> int:
        return int(self.ids.size)

    @staticmethod
    def empty() -> LandmarkArrays:
        return LandmarkArrays(
            0,
            np.zeros(0, np.uint32),
            np.zeros((0, 3)),
            np.zeros((0, 3, 3)),
            np.zeros(0, np.int32),
            np.zeros(0, np.int32),
            np.zeros(0, np.uint32),
            np.zeros(0, bool),
            0,
        )


def landmarks_from_msg(msg: Any) -> LandmarkArrays:
    lms = list(msg.landmarks)
    if not lms:
        out = LandmarkArrays.empty()
        return LandmarkArrays(
            msgs.stamp_ns(msg),
            out.ids,
            out.positions,
            out.covariances,
            out.semantic_groups,
            out.class_ids,
            out.observation_counts,
            out.tentative,
            int(msg.keyframe_count),
        )
    return LandmarkArrays(
        stamp_ns=msgs.stamp_ns(msg),
        ids=np.array([lm.id for lm in lms], dtype=np.uint32),
        positions=np.array([[lm.position.x, lm.position.y, lm.position.z] for lm in lms], dtype=float),
        covariances=np.array([np.asarray(lm.covariance, dtype=float).reshape(3, 3) for lm in lms]),
        semantic_groups=np.array([lm.semantic_group for lm in lms], dtype=np.int32),
        class_ids=np.array([lm.class_id for lm in lms], dtype=np.int32),
        observation_counts=np.array([lm.observation_count for lm in lms], dtype=np.uint32),
        tentative=np.array([bool(lm.tentative) for lm in lms], dtype=bool),
        keyframe_count=int(msg.keyframe_count),
    )


@dataclass(frozen=True)
class TruthArrays:
    """Ground-truth objects (world NED, metres)."""

    ids: np.ndarray
    class_ids: np.ndarray
    class_names: list[str]
    positions: np.ndarray  # (K, 3)
    sizes: np.ndarray  # (K, 3)
    scored: np.ndarray | None = None  # (K,) bool: False for distractors the map score ignores; None = all scored

    def __len__(self) -> int:
        return int(self.ids.size)

    @property
    def scored_mask(self) -> np.ndarray:
        return np.ones(len(self), dtype=bool) if self.scored is None else np.asarray(self.scored, dtype=bool)

    def with_scored(self, scored_ids: set[int] | None) -> TruthArrays:
        """The same objects with ``scored`` set from the ids that count (None: all)."""
        if scored_ids is None:
            return self
        return dataclasses.replace(self, scored=np.array([int(i) in scored_ids for i in self.ids], dtype=bool))


def truth_from_msg(msg: Any) -> TruthArrays:
    objs = list(msg.objects)
    return TruthArrays(
        ids=np.array([o.id for o in objs], dtype=np.int32),
        class_ids=np.array([o.class_id for o in objs], dtype=np.int32),
        class_names=[str(o.class_name) for o in objs],
        positions=np.array([[o.position.x, o.position.y, o.position.z] for o in objs], dtype=float).reshape(-1, 3),
        sizes=np.array([[o.size.x, o.size.y, o.size.z] for o in objs], dtype=float).reshape(-1, 3),
    )


def pose_of_odometry(msg: Any) -> tuple[int, tuple[float, float, float], tuple[float, float, float, float]]:
    """(stamp ns, world position m, world_R_body quaternion w,x,y,z) of a nav_msgs/Odometry."""
    p = msg.pose.pose.position
    q = msg.pose.pose.orientation
    return msgs.stamp_ns(msg), (p.x, p.y, p.z), (q.w, q.x, q.y, q.z)


class _PoseBuffer:
    __slots__ = ("stamps", "pos", "quat")

    def __init__(self) -> None:
        self.stamps: list[int] = []
        self.pos: list[tuple[float, float, float]] = []
        self.quat: list[tuple[float, float, float, float]] = []

    def add(self, msg: Any) -> None:
        t, p, q = pose_of_odometry(msg)
        if not (np.all(np.isfinite(p)) and np.all(np.isfinite(q))) or not any(q):
            return
        self.stamps.append(t)
        self.pos.append(p)
        self.quat.append(q)

    def trajectory(self) -> Trajectory:
        if not self.stamps:
            return Trajectory(np.zeros(0, np.int64), np.zeros((0, 3)), np.zeros((0, 4)))
        return Trajectory.sorted_unique(self.stamps, self.pos, self.quat)


@dataclass(frozen=True)
class CorrectionStatus:
    """One nav/correction_status: state, declared resets and gate switches so far."""

    stamp_ns: int
    state: str
    reset_count: int
    gate_enter_count: int
    gate_leave_count: int


class Collector:
    """Collects what the metrics need from a stream of bus messages (thread-safe)."""

    def __init__(self, trajectory_streams: tuple[str, ...] = TRAJECTORY_STREAMS) -> None:
        self._lock = threading.Lock()
        self._poses = {s: _PoseBuffer() for s in trajectory_streams}
        self.landmark_msg: Any = None
        self.truth_msg: Any = None
        self.counts: Counter[str] = Counter()
        self.first_stamp_ns: int | None = None
        self.last_stamp_ns: int | None = None
        self.health: dict[str, Any] = {}
        self.correction_statuses: list[CorrectionStatus] = []

    def tap(self, stream: str, stamp_ns: int, msg: Any) -> None:
        """LockstepPipeline tap."""
        with self._lock:
            self.counts[stream] += 1
            if self.first_stamp_ns is None or stamp_ns < self.first_stamp_ns:
                self.first_stamp_ns = stamp_ns
            if self.last_stamp_ns is None or stamp_ns > self.last_stamp_ns:
                self.last_stamp_ns = stamp_ns
            buf = self._poses.get(stream)
            if buf is not None:
                buf.add(msg)
            elif stream == "map/landmarks":
                self.landmark_msg = msg
            elif stream == "sim/truth_objects":
                self.truth_msg = msg
            elif stream == "nav/correction_status":
                self.correction_statuses.append(
                    CorrectionStatus(
                        stamp_ns,
                        str(msg.state),
                        int(msg.reset_count),
                        int(msg.gate_enter_count),
                        int(msg.gate_leave_count),
                    )
                )
            elif stream.startswith("health/"):
                self.health[stream[len("health/") :]] = msg

    def on(self, stream: str, msg: Any) -> None:
        """Live bus callback form: the stamp is the message's own header stamp."""
        stamp = msgs.stamp_ns(msg) if hasattr(msg, "header") else 0
        self.tap(stream, stamp, msg)

    def trajectory(self, stream: str) -> Trajectory:
        with self._lock:
            return self._poses[stream].trajectory()

    def landmarks(self) -> LandmarkArrays:
        with self._lock:
            msg = self.landmark_msg
        return landmarks_from_msg(msg) if msg is not None else LandmarkArrays.empty()

    def truth(self) -> TruthArrays | None:
        with self._lock:
            msg = self.truth_msg
        return truth_from_msg(msg) if msg is not None else None
