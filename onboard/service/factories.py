"""Factories ``factory(config) -> Component`` for components whose constructor needs more than the config.

The registry (onboard/service/registry.py) names a factory per component; most are the component
class itself. The MAVLink output needs a sender: the process's shared ArduSub link
(``drivers.ardusub.link.acquire``, reference counted, released when the worker closes the component).
"""

from __future__ import annotations

from typing import Any


def autopilot_output(config: Any) -> Any:
    """The ``autopilot_output`` component on the shared ArduSub link of this process."""
    from drivers.ardusub.link import acquire, release
    from onboard.autopilot.output import AutopilotOutput
    from onboard.autopilot.rangefinder import (
        DistanceSensorOutput,
        distance_sensor_wanted,
    )
    from onboard.clock import WallClock

    link = acquire(config.autopilot, WallClock())
    # live: wall clock; against a replay the output runs on message stamps (and the replayed ticks)
    clock = WallClock() if config.run.clock == "wall" else None
    comp = AutopilotOutput(config, link, clock)
    if "dvl/velocity" in comp.inputs and distance_sensor_wanted(config):
        # the DVL altitude as DISTANCE_SENSOR on the same link (onboard/autopilot/rangefinder.py)
        comp.rangefinder = rangefinder = DistanceSensorOutput(config, link)
        inner_handle = comp.handle

        def handle(stream: str, msg: Any) -> Any:
            if stream == "dvl/velocity":
                rangefinder.handle(msg)
            return inner_handle(stream, msg)

        comp.handle = handle
    inner_close = getattr(comp, "close", None)

    def close() -> None:
        try:
            if callable(inner_close):
                inner_close()
        finally:
            release(link)

    comp.close = close
    return comp
