"""Stand-ins for the simulator and the pipeline components, to test the evaluation harness alone.

The fake dive: the vehicle circles twice (radius 5 m, 10 Hz ground truth) over four objects. The
fake EKF drifts east by 1 mm per pose; the fake mapper corrects half of that drift for any method
but ``odometry``, and publishes a map of the objects as seen through its own drift (the odometry
method adds a duplicate of every object, as weak association does).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from types import SimpleNamespace

import numpy as np

from onboard.bus import types as msgs
from onboard.bus.recording import RecordingWriter
from onboard.config import OasisConfig

OBJECTS = np.array([[5.0, 0.0, 3.0], [0.0, 5.0, 3.0], [-5.0, 0.0, 3.0], [0.0, -5.0, 3.0]])
T0 = 1_700_000_000 * 10**9


@dataclass
class FakeScenario:
    name: str = "run3"
    description: str = "fake circle"
    seed: int = 1
    duration_s: float = 0.0
    trajectory: SimpleNamespace = field(default_factory=lambda: SimpleNamespace(length_m=10.0, width_m=10.0))

    def oasis_config(self, base: OasisConfig | None = None) -> OasisConfig:
        return base or OasisConfig()


def load_scenario(name: str, overrides: list[str] | None = None) -> FakeScenario:
    sc = FakeScenario(name=name)
    for o in overrides or []:
        k, v = o.split("=", 1)
        if "." not in k:  # camera.rate_hz etc. do not apply to the fake
            setattr(sc, k, type(getattr(sc, k))(v))
    return sc


def _odometry(stamp: int, p: np.ndarray, yaw: float, frame: str = "world") -> object:
    pose = msgs.Pose(position=msgs.point(p), orientation=msgs.quaternion([math.cos(yaw / 2), 0, 0, math.sin(yaw / 2)]))
    return msgs.Odometry(
        header=msgs.header(stamp, frame),
        child_frame_id="body",
        pose=msgs.PoseWithCovariance(pose=pose, covariance=np.zeros(36)),
        twist=msgs.TwistWithCovariance(
            twist=msgs.Twist(linear=msgs.vector3([0, 0, 0]), angular=msgs.vector3([0, 0, 0])), covariance=np.zeros(36)
        ),
    )


def write_recording(sc: FakeScenario, path, progress=None) -> None:
    n = 1200 if not sc.duration_s else int(sc.duration_s * 10)
    rng = np.random.default_rng(sc.seed)
    with RecordingWriter(path) as w:
        objs = [
            msgs.TruthObject(
                id=i,
                class_id=i % 2,
                class_name=["tire", "crate"][i % 2],
                position=msgs.point(o),
                size=msgs.vector3([1, 1, 0.5]),
                yaw_rad=0.0,
            )
            for i, o in enumerate(OBJECTS)
        ]
        w.write("sim/truth_objects", msgs.TruthObjects(header=msgs.header(T0), objects=objs))
        for k in range(n):
            s = 2 * math.pi * k / 600
            p = np.array([5 * math.cos(s), 5 * math.sin(s), 2.0 + 0.01 * rng.normal()])
            w.write("sim/truth_pose", _odometry(T0 + k * 100_000_000, p, s + math.pi / 2))


SIM = (
    SimpleNamespace(BUILTIN=("run1", "run2", "run3", "run4", "run5"), load_scenario=load_scenario),
    SimpleNamespace(write_recording=write_recording),
)


class FakeFrontendPart:
    def __init__(self, config: OasisConfig, name: str) -> None:
        self.name = name
        self.inputs = ()

    def handle(self, stream, msg):
        return []


def FakePerception(config):  # noqa: N802 - a factory, like a class
    return FakeFrontendPart(config, "perception")


def FakeFusion(config):  # noqa: N802
    return FakeFrontendPart(config, "fusion")


class FakeEkf:
    name = "ekf"
    inputs = ("sim/truth_pose",)
    runs = 0

    def __init__(self, config: OasisConfig) -> None:
        FakeEkf.runs += 1
        self.k = 0

    def handle(self, stream, msg):
        self.k += 1
        p = msg.pose.pose.position
        q = msg.pose.pose.orientation
        yaw = 2 * math.atan2(q.z, q.w)
        drifted = np.array([p.x, p.y + 0.001 * self.k, p.z])
        return [("nav/odometry", _odometry(msgs.stamp_ns(msg), drifted, yaw))]


class FakeMapper:
    name = "mapper"
    inputs = ("nav/odometry",)

    def __init__(self, config: OasisConfig) -> None:
        self.method = config.association.method
        self.last = None
        self.drift = 0.0
        self.n = 0

    def handle(self, stream, msg):
        self.n += 1
        p = msg.pose.pose.position
        self.drift = 0.001 * self.n
        keep = 1.0 if self.method == "odometry" else 0.5
        out = np.array([p.x, p.y - (1 - keep) * self.drift, p.z])
        q = msg.pose.pose.orientation
        yaw = 2 * math.atan2(q.z, q.w)
        pose = _odometry(msgs.stamp_ns(msg), out, yaw)
        outputs = [
            ("nav/map_estimate", pose),
            ("nav/corrected", pose),
        ]  # sent = the map's (FakeCorrection adds nothing)
        if self.n % 100 == 0:
            lms = []
            for i, o in enumerate(OBJECTS):
                pos = o + [0.0, 0.5 * keep * self.drift, 0.0]  # seen through the mean drift
                lms.append(self._lm(i, pos, group=i % 2))
                if self.method == "odometry":
                    lms.append(self._lm(100 + i, pos + [0.4, 0.0, 0.0], group=i % 2))
            lms.append(self._lm(999, np.array([20.0, 20.0, 3.0]), group=5, tentative=True))
            outputs.append(
                (
                    "map/landmarks",
                    msgs.LandmarkMap(
                        header=msgs.header(msgs.stamp_ns(msg), "world"), keyframe_count=self.n, landmarks=lms
                    ),
                )
            )
        return outputs

    @staticmethod
    def _lm(i, pos, group, tentative=False):
        return msgs.Landmark(
            id=i,
            position=msgs.point(pos),
            covariance=np.eye(3).reshape(-1) * 0.01,
            semantic_group=group,
            class_id=-1,
            observation_count=5,
            tentative=tentative,
            embedding_kind="pa",
            embedding_rows=0,
            embedding=np.zeros(0, np.float32),
        )


class FakeCorrection:
    """The correction stage: the fake mapper already publishes what is sent."""

    name = "correction"
    inputs = ("nav/map_correction",)

    def __init__(self, config: OasisConfig) -> None:
        pass

    def handle(self, stream, msg):
        return []


COMPONENTS = {
    "perception": (__name__, "FakePerception"),
    "fusion": (__name__, "FakeFusion"),
    "ekf": (__name__, "FakeEkf"),
    "mapper": (__name__, "FakeMapper"),
    "correction": (__name__, "FakeCorrection"),
}
