"""Lockstep replay: slow BusNodes (and a chain of them) get every message, ticks run on replay time."""

from __future__ import annotations

import time

import numpy as np

from onboard.bus.lockstep import LockstepCoordinator
from drivers.record.replayer import Replayer
from onboard.bus import types as msgs
from onboard.bus.recording import RecordingWriter
from onboard.clock import ManualClock
from onboard.runtime import BusNode

T0 = 1_700_000_000 * 1_000_000_000
N_IMU = 120


class SlowEkf:
    """Consumes autopilot/imu slowly (a queue of 2 cannot keep up live) and emits nav/odometry."""

    name = "slow_ekf"
    inputs = ("autopilot/imu",)

    def __init__(self, delay_s: float = 0.004) -> None:
        self.delay_s = delay_s
        self.stamps: list[int] = []
        self.ticks: list[int] = []

    def handle(self, stream: str, msg: object) -> list:
        time.sleep(self.delay_s)
        t = msgs.stamp_ns(msg)
        self.stamps.append(t)
        odo = msgs.Odometry(
            header=msgs.header(t, "world"),
            child_frame_id="body",
            pose=msgs.PoseWithCovariance(
                pose=msgs.Pose(
                    position=msgs.point((len(self.stamps), 0, 0)), orientation=msgs.quaternion((1, 0, 0, 0))
                ),
                covariance=msgs.f64(np.zeros(36)),
            ),
            twist=msgs.TwistWithCovariance(
                twist=msgs.Twist(linear=msgs.vector3((0, 0, 0)), angular=msgs.vector3((0, 0, 0))),
                covariance=msgs.f64(np.zeros(36)),
            ),
        )
        return [("nav/odometry", odo)]

    def tick(self, now_ns: int) -> list:
        self.ticks.append(now_ns)
        return []


class SlowMapper:
    """Downstream of the EKF: must see every odometry the EKF produced, in order."""

    name = "slow_mapper"
    inputs = ("nav/odometry",)

    def __init__(self) -> None:
        self.positions: list[float] = []

    def handle(self, stream: str, msg: object) -> list:
        time.sleep(0.002)
        self.positions.append(msg.pose.pose.position.x)
        return []


def _recording(path) -> None:
    with RecordingWriter(path) as w:
        for i in range(N_IMU):  # 100 Hz for 1.2 s
            t = T0 + i * 10_000_000
            w.write(
                "autopilot/imu",
                msgs.Imu(
                    header=msgs.header(t, "body"),
                    orientation=msgs.quaternion((1, 0, 0, 0)),
                    orientation_covariance=msgs.f64([-1.0] + [0.0] * 8),
                    angular_velocity=msgs.vector3((0, 0, 0)),
                    angular_velocity_covariance=msgs.f64(np.zeros(9)),
                    linear_acceleration=msgs.vector3((0, 0, -9.8)),
                    linear_acceleration_covariance=msgs.f64(np.zeros(9)),
                ),
            )
            if i % 20 == 0:
                w.write(
                    "autopilot/pressure",
                    msgs.FluidPressure(header=msgs.header(t, "body"), fluid_pressure=1e5, variance=0.0),
                )


def test_lockstep_replay_delivers_everything_to_slow_consumers(zenoh_pair, tmp_path) -> None:
    a, b = zenoh_pair
    a.clock = ManualClock()  # the pipeline side runs on replay time
    path = tmp_path / "imu.mcap"
    _recording(path)
    ekf, mapper = SlowEkf(), SlowMapper()
    nodes = [
        BusNode(a, ekf, queue_size=2, tick_hz=10.0, lockstep=True).start(),
        BusNode(a, mapper, queue_size=2, lockstep=True).start(),
    ]
    coord = LockstepCoordinator(b, timeout_s=10.0)
    try:
        assert coord.wait_for_nodes(["slow_ekf", "slow_mapper"], timeout_s=10.0)
        time.sleep(0.3)  # the nodes' data subscriptions reach the replayer's session
        coord.begin()
        rp = Replayer(b, path, rate=0.0, lockstep=coord, warmup_s=0.3)
        stats = rp.run()
        rp.close()
    finally:
        for n in nodes:
            n.stop()
        coord.close()
    assert stats.published["autopilot/imu"] == N_IMU
    assert stats.lockstep_timeouts == 0
    expected = [T0 + i * 10_000_000 for i in range(N_IMU)]
    assert ekf.stamps == expected  # every IMU message, in order
    assert mapper.positions == [float(i + 1) for i in range(N_IMU)]  # and every EKF output downstream
    assert nodes[0].health.dropped == 0 and nodes[1].health.dropped == 0
    # ticks at 10 Hz of replay time over 1.19 s of recording: 12 of them, on the 100 ms grid
    assert len(ekf.ticks) == 12 and ekf.ticks[0] == T0
    assert np.all(np.diff(ekf.ticks) == 100_000_000)
    assert a.clock.now_ns() >= expected[-1] - 10_000_000  # the node's clock followed the replay


def test_without_lockstep_the_same_slow_consumer_drops(zenoh_pair, tmp_path) -> None:
    a, b = zenoh_pair
    path = tmp_path / "imu.mcap"
    _recording(path)
    ekf = SlowEkf(delay_s=0.01)
    node = BusNode(a, ekf, queue_size=2).start()
    try:
        time.sleep(0.5)
        rp = Replayer(b, path, rate=0.0, warmup_s=0.3)
        rp.run()
        rp.close()
        deadline = time.monotonic() + 5.0
        while time.monotonic() < deadline and len(ekf.stamps) + node.health.dropped < N_IMU:
            time.sleep(0.05)
    finally:
        node.stop()
    assert node.health.dropped > 0 and len(ekf.stamps) < N_IMU
