"""Components run the same way live (BusNode over real Zenoh) and offline (LockstepPipeline)."""

from __future__ import annotations

import time
from typing import Any

from onboard.bus import Bus
from onboard.bus import types as t
from onboard.runtime import HEALTH_OK, BusNode, LockstepPipeline


def _pressure(stamp_ns: int, value: float) -> Any:
    return t.FluidPressure(header=t.header(stamp_ns, "body"), fluid_pressure=value, variance=0.0)


class Doubler:
    """Test component: republishes pressure doubled as a fix's z (a message type with a header)."""

    name = "doubler"
    inputs = ("autopilot/pressure",)

    def __init__(self) -> None:
        self.seen: list[float] = []
        self.ticks: list[int] = []

    def handle(self, stream: str, msg: Any) -> list[tuple[str, Any]]:
        if msg.fluid_pressure < 0:
            raise ValueError("negative pressure")
        self.seen.append(msg.fluid_pressure)
        fix = t.PoseWithCovarianceStamped(
            header=msg.header,
            pose=t.PoseWithCovariance(
                pose=t.Pose(position=t.point((0, 0, 2 * msg.fluid_pressure)), orientation=t.quaternion((1, 0, 0, 0))),
                covariance=t.f64([0.0] * 36),
            ),
        )
        return [("nav/fix", fix)]

    def tick(self, now_ns: int) -> list[tuple[str, Any]]:
        self.ticks.append(now_ns)
        return []


class Collector:
    name = "collector"
    inputs = ("nav/fix",)

    def __init__(self) -> None:
        self.z: list[float] = []

    def handle(self, stream: str, msg: Any) -> list[tuple[str, Any]]:
        self.z.append(msg.pose.pose.position.z)
        return []


def test_lockstep_routes_outputs_in_stamp_order_and_drops_nothing() -> None:
    doubler, collector = Doubler(), Collector()
    pipe = LockstepPipeline([doubler, collector], tick_hz=10.0)
    tapped: list[str] = []
    pipe.taps.append(lambda stream, stamp, msg: tapped.append(stream))
    msgs = [("autopilot/pressure", i * 50_000_000, _pressure(i * 50_000_000, float(i))) for i in range(100)]
    msgs.insert(10, ("autopilot/pressure", 10 * 50_000_000, _pressure(10 * 50_000_000, -1.0)))
    pipe.run(msgs)
    assert collector.z == [2.0 * i for i in range(100)]
    assert pipe.health["doubler"].failed == 1 and "negative pressure" in pipe.health["doubler"].last_error
    assert tapped.count("nav/fix") == 100
    # ticks at 10 Hz of recording time over 4.95 s
    assert len(doubler.ticks) == 50 and doubler.ticks[1] - doubler.ticks[0] == 100_000_000


def test_bus_node_runs_a_component_live_and_publishes_health(zenoh_pair: tuple[Bus, Bus]) -> None:
    a, b = zenoh_pair
    node = BusNode(b, Doubler(), health_hz=5.0).start()
    fixes: list[Any] = []
    health: list[Any] = []
    a.subscribe("nav/fix", fixes.append)
    a.subscribe("health/{component}", health.append, component="doubler")
    pub = a.publisher("autopilot/pressure")
    try:
        end = time.monotonic() + 10
        while time.monotonic() < end and not fixes:
            pub.put(_pressure(1, 21.0))
            time.sleep(0.1)
        pub.put(_pressure(2, -1.0))
        end = time.monotonic() + 10
        while time.monotonic() < end and not any(h.failed >= 1 for h in health):
            time.sleep(0.05)
    finally:
        node.stop()
    assert fixes and fixes[0].pose.pose.position.z == 42.0
    last = health[-1]
    assert last.component == "doubler" and last.state == HEALTH_OK and last.failed >= 1
    assert list(last.input_names) == ["autopilot/pressure"] and last.processed >= 1
