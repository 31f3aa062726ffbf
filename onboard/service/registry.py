"""Every unit ``oasis run`` can start, and how units are grouped into processes.

A *unit* is either a driver (a module of :data:`DRIVERS` exposing
``run_driver(config, bus, stop, args)``) or a processing component (a factory
``factory(config) -> Component`` named ``"module:attribute"`` in :data:`COMPONENTS`; the units of
:data:`LINK_COMPONENTS` are built ``factory(config, link)`` on the process's MAVLink link). Each unit
publishes ``health/<health_name>`` at 1 Hz: components through their :class:`~onboard.runtime.BusNode`
(``health_name`` is the component's ``name``), drivers themselves (``driver_<name>``).

A *group* is the set of units that share one worker process. Units are alone by default; the
``[run] colocate`` entries (``"ardusub+autopilot_output"``) join units that must share process
state: the ArduSub driver and the MAVLink output share one MAVLink connection (one pymavlink
socket, one system/component id, one heartbeat), and the STATUSTEXT alerts need that connection too.

Availability is checked without importing heavy modules (:func:`importlib.util.find_spec`), so the
supervisor can refuse to start with a clear message when a unit is missing, instead of a worker
crashing later.
"""

from __future__ import annotations

import importlib
import importlib.util
from dataclasses import dataclass, field
from typing import Any

from onboard.config import OasisConfig

DRIVER = "driver"
COMPONENT = "component"
UNKNOWN = "unknown"  # a name in [run] that no registry knows (yet): reported as missing

# name -> driver module (``HELP``, ``run_driver(config, bus, stop, args)``, optional ``add_arguments``).
# ``oasis driver NAME`` (onboard/cli/driver_cmd.py) takes its table from here.
DRIVERS: dict[str, str] = {
    "oculus": "drivers.oculus.driver",
    "dvl": "drivers.dvl.driver",
    "ardusub": "drivers.ardusub.driver",
    "camera": "drivers.camera.driver",
    "ros2": "onboard.service.ros2_bridge",  # not a sensor: the bus on rmw_zenoh keys ([ros2] enabled)
}

# name -> ("module:factory", description). factory(config: OasisConfig) -> Component; those in LINK_COMPONENTS
# factory(config, link) with the process's drivers.ardusub.link.ArduSubLink (onboard/service/worker.py hands it over).
COMPONENTS: dict[str, tuple[str, str]] = {
    "perception": (
        "onboard.perception.component:PerceptionComponent",
        "DINO patch tokens, MaskCut object discovery and embeddings (camera/image -> perception/objects)",
    ),
    "fusion": (
        "onboard.nav.fusion:FusionComponent",
        "opti-acoustic fusion: camera bearing + sonar range -> perception/measurements",
    ),
    "ekf": ("onboard.nav.ekf:EkfComponent", "odometry EKF: IMU + DVL + depth -> nav/odometry"),
    "mapper": (
        "onboard.mapping.mapper:Mapper",
        "iSAM2 semantic mapper and data association -> map/landmarks, nav/map_estimate, nav/map_correction",
    ),
    "correction": (
        "onboard.mapping.correction:CorrectionComponent",
        "applied map->odom correction at the odometry rate (bounded rate, gated, declared resets) "
        "-> nav/corrected, nav/correction_status",
    ),
    "autopilot_output": (
        "onboard.service.factories:autopilot_output",
        "corrected position to ArduSub over MAVLink -> autopilot/output",
    ),
    "health_alerts": (
        "onboard.service.alerts:HealthAlerts",
        "STATUSTEXT to the pilot when a sensor or component degrades or recovers",
    ),
    "web": (
        "onboard.monitor.web:web_component",
        "the vehicle's web page (BlueOS sidebar): health, output, map, camera; started when [web] enabled",
    ),
}

# Units that run next to the MAVLink connection (the alerts go wherever the link is).
MAVLINK_UNITS = ("ardusub", "autopilot_output")
# Components whose factory takes the MAVLink link: factory(config, link).
LINK_COMPONENTS = ("autopilot_output", "health_alerts")


class UnitError(ValueError):
    """A unit name is unknown or a unit cannot be loaded."""


@dataclass(frozen=True)
class UnitSpec:
    """One unit: name (as in the config), kind (driver/component), target, health stream name."""

    name: str
    kind: str
    target: str  # driver: module name; component: "module:attribute"
    health_name: str  # publishes health/<health_name>
    description: str = ""

    @property
    def needs_link(self) -> bool:
        """A component built on the process's MAVLink link (``factory(config, link)``)."""
        return self.kind == COMPONENT and self.name in LINK_COMPONENTS

    @property
    def module(self) -> str:
        return self.target.split(":", 1)[0]

    def availability(self) -> str | None:
        """None when the unit's module can be found, else the reason (no import of the module itself)."""
        if self.kind == UNKNOWN:
            return self.description
        try:
            found = importlib.util.find_spec(self.module)
        except (ImportError, ValueError) as exc:
            return f"cannot import {self.module} ({exc.__class__.__name__}: {exc})"
        if found is None:
            return f"module {self.module} is not installed or not written yet"
        return None

    def load(self) -> Any:
        """Import and return the driver module or the component factory; raises UnitError with the reason."""
        try:
            module = importlib.import_module(self.module)
        except ImportError as exc:
            raise UnitError(
                f"{self.kind} '{self.name}': cannot import {self.module} ({exc.__class__.__name__}: {exc})"
            ) from exc
        if self.kind == DRIVER:
            if not callable(getattr(module, "run_driver", None)):
                raise UnitError(f"driver '{self.name}': {self.module} has no run_driver(config, bus, stop, args)")
            return module
        attr = self.target.split(":", 1)[1] if ":" in self.target else ""
        factory = getattr(module, attr, None) if attr else None
        if not callable(factory):
            raise UnitError(
                f"component '{self.name}': {self.module} has no callable {attr or '<factory>'} "
                f"(registered as {self.target})"
            )
        return factory


@dataclass(frozen=True)
class Group:
    """Units that run in one worker process."""

    units: tuple[UnitSpec, ...]

    @property
    def name(self) -> str:
        return "+".join(u.name for u in self.units)

    @property
    def health_names(self) -> tuple[str, ...]:
        return tuple(u.health_name for u in self.units)


@dataclass
class Plan:
    """What ``oasis run`` starts: the units and their process groups."""

    units: list[UnitSpec]
    groups: list[Group]
    notes: list[str] = field(default_factory=list)

    def missing(self) -> dict[str, str]:
        """{unit name: reason} for every unit whose module cannot be found."""
        out = {}
        for u in self.units:
            reason = u.availability()
            if reason:
                out[u.name] = reason
        return out

    def without(self, names: set[str]) -> Plan:
        names = set(names)
        if not any(u.name in MAVLINK_UNITS and u.name not in names for u in self.units):
            names.add("health_alerts")  # the alerts speak through the link of those units
        keep = [u for u in self.units if u.name not in names]
        groups = [Group(tuple(u for u in g.units if u.name not in names)) for g in self.groups]
        return Plan(keep, [g for g in groups if g.units], list(self.notes))


def _drivers() -> dict[str, str]:
    return dict(DRIVERS)


def component_table(config: OasisConfig) -> dict[str, tuple[str, str]]:
    """The built-in components plus ``[run] extra_components`` (``NAME=module:factory``)."""
    table = dict(COMPONENTS)
    for entry in config.run.extra_components:
        name, sep, target = entry.partition("=")
        name, target = name.strip(), target.strip()
        if not sep or not name or ":" not in target:
            raise UnitError(f"run.extra_components entry {entry!r}: expected NAME=module:factory")
        table[name] = (target, "extra component")
    return table


def unit(name: str, config: OasisConfig, *, lenient: bool = False) -> UnitSpec:
    """The spec of one unit by name (drivers and components share one namespace).

    An unknown name raises UnitError, or with ``lenient`` gives an ``unknown`` unit that
    :meth:`Plan.missing` reports (so ``--skip-missing`` can start without it).
    """
    drivers = _drivers()
    components = component_table(config)
    if name in components and name in drivers:
        raise UnitError(f"'{name}' is both a driver and a component")
    if name in drivers:
        return UnitSpec(name, DRIVER, drivers[name], f"driver_{name}", f"driver {name}")
    if name in components:
        target, description = components[name]
        return UnitSpec(name, COMPONENT, target, name, description)
    reason = (
        f"unknown unit '{name}'; drivers: {', '.join(drivers) or '(none registered)'}; "
        f"components: {', '.join(components)}"
    )
    if lenient:
        return UnitSpec(name, UNKNOWN, "", name, reason)
    raise UnitError(reason)


def plan(config: OasisConfig, *, drivers: list[str] | None = None, components: list[str] | None = None) -> Plan:
    """The units and groups of a run from ``[run]`` (or explicit driver/component lists)."""
    names = list(config.run.drivers if drivers is None else drivers)
    names += list(config.run.components if components is None else components)
    notes: list[str] = []
    if config.web.enabled and "web" not in names:
        names.append("web")
    if config.ros2.enabled and "ros2" not in names:
        names.append("ros2")
    if config.run.statustext and "health_alerts" not in names:
        if any(n in names for n in MAVLINK_UNITS):
            names.append("health_alerts")
        else:
            notes.append("no STATUSTEXT alerts: neither the ardusub driver nor autopilot_output runs")
    seen: set[str] = set()
    units: list[UnitSpec] = []
    for n in names:
        if n in seen:
            continue
        seen.add(n)
        units.append(unit(n, config, lenient=True))
    by_name = {u.name: u for u in units}

    placed: dict[str, int] = {}
    grouped: list[list[str]] = []
    for entry in config.run.colocate:
        members = [m.strip() for m in entry.split("+") if m.strip()]
        for m in members:
            if m not in by_name and m not in _drivers() and m not in component_table(config):
                notes.append(f"run.colocate entry {entry!r}: '{m}' is not a registered unit")
        present = [m for m in members if m in by_name]
        if not present:
            continue
        target_index = next((placed[m] for m in present if m in placed), None)
        if target_index is None:
            grouped.append([])
            target_index = len(grouped) - 1
        for m in present:
            if m in placed and placed[m] != target_index:
                raise UnitError(f"run.colocate: unit '{m}' is in two groups")
            if m not in placed:
                placed[m] = target_index
                grouped[target_index].append(m)
    if "health_alerts" in by_name and "health_alerts" not in placed:
        home = next((placed[m] for m in MAVLINK_UNITS if m in placed), None)
        if home is None:
            link_unit = next((m for m in MAVLINK_UNITS if m in by_name), None)
            if link_unit is not None:
                grouped.append([link_unit])
                home = placed[link_unit] = len(grouped) - 1
        if home is not None:
            grouped[home].append("health_alerts")
            placed["health_alerts"] = home
    groups = [Group(tuple(by_name[m] for m in members)) for members in grouped]
    for u in units:
        if u.name not in placed:
            groups.append(Group((u,)))
    return Plan(units, groups, notes)
