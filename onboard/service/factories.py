"""Factories of the components built on the process's MAVLink link: ``factory(config, link) -> Component``.

The registry (onboard/service/registry.py) names a factory per component; most are ``factory(config)``, the
component class itself. The units of :data:`~onboard.service.registry.LINK_COMPONENTS` talk to ArduSub: the
worker acquires the process's one :class:`~drivers.ardusub.link.ArduSubLink` (``drivers.ardusub.link.acquire``,
shared with the ArduSub driver in the same process), hands it to their factories and releases it at shutdown.
"""

from __future__ import annotations

from drivers.ardusub.link import ArduSubLink
from onboard.autopilot.output import AutopilotOutput
from onboard.autopilot.rangefinder import DistanceSensorOutput, distance_sensor_wanted
from onboard.clock import WallClock
from onboard.config import OasisConfig


def autopilot_output(config: OasisConfig, link: ArduSubLink) -> AutopilotOutput:
    """The ``autopilot_output`` component on ``link``, with the DVL altitude as DISTANCE_SENSOR when wanted."""
    # live: wall clock; against a replay the output runs on message stamps (and the replayed ticks)
    clock = WallClock() if config.run.clock == "wall" else None
    rangefinder = DistanceSensorOutput(config, link) if distance_sensor_wanted(config) else None
    return AutopilotOutput(config, link, clock, rangefinder=rangefinder)
