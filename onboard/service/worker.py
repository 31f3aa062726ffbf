"""Runs a group of units (drivers and components) inside one process, on one bus session.

Components run as :class:`~onboard.runtime.BusNode` (one worker thread each, bounded input
queues, health at 1 Hz); drivers run ``run_driver(config, bus, stop, args)`` on a thread each and
publish their own health. The components that talk to ArduSub (``registry.LINK_COMPONENTS``) get the
process's one MAVLink link from here (``factory(config, link)``): the worker acquires it
(``drivers.ardusub.link.acquire``, the same object the ArduSub driver of this process uses) and
releases it at shutdown. The worker exits when asked to stop, when its parent supervisor
disappears, or -- with a non-zero code so the supervisor restarts it -- when a driver returns or
raises on its own. A unit that cannot be loaded exits with :data:`EXIT_CONFIG`, which the
supervisor does not restart (restarting does not fix a missing module).
"""

from __future__ import annotations

import argparse
import logging
import os
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

from drivers.ardusub.link import ArduSubLink, acquire, release
from onboard.bus import Bus
from onboard.bus.lockstep import follow_replay_clock
from onboard.clock import ManualClock, WallClock
from onboard.config import OasisConfig, ZenohConfig
from onboard.runtime import BusNode
from onboard.service.registry import COMPONENT, DRIVER, UnitError, UnitSpec

log = logging.getLogger("oasis.worker")

EXIT_OK = 0
EXIT_FAILED = 1
EXIT_CONFIG = 78  # sysexits EX_CONFIG: a unit cannot be loaded; do not restart


def driver_arguments(module: Any, base: argparse.Namespace | None = None) -> argparse.Namespace:
    """The driver's ``args``: its own option defaults (from ``add_arguments``) plus the common ones."""
    parser = argparse.ArgumentParser(add_help=False)
    add = getattr(module, "add_arguments", None)
    if callable(add):
        add(parser)
    args = parser.parse_args([])
    for key, value in vars(base or argparse.Namespace()).items():
        if not hasattr(args, key):
            setattr(args, key, value)
    for key, default in (("config", None), ("overrides", []), ("verbose", 0)):
        if not hasattr(args, key):
            setattr(args, key, default)
    return args


def queue_size_for(config: OasisConfig, comp: Any) -> int:
    """Input queue of a component: ``[run] queue_sizes`` entry, else its ``queue_size``, else ``[run] queue_size``."""
    for entry in config.run.queue_sizes:
        name, sep, value = entry.partition("=")
        if sep and name.strip() == comp.name:
            try:
                return max(1, int(value))
            except ValueError:
                raise UnitError(f"run.queue_sizes entry {entry!r}: expected NAME=N") from None
    own = getattr(comp, "queue_size", None)
    return int(own) if isinstance(own, int) and own > 0 else config.run.queue_size


@dataclass
class _DriverThread:
    spec: UnitSpec
    thread: threading.Thread
    result: int | None = None
    error: str = ""


class Worker:
    """One process's share of the onboard stack."""

    def __init__(
        self,
        config: OasisConfig,
        units: Sequence[UnitSpec],
        *,
        zenoh_cfg: ZenohConfig | None = None,
        parent_pid: int | None = None,
        base_args: argparse.Namespace | None = None,
    ) -> None:
        self.config = config
        self.units = list(units)
        self.zenoh_cfg = zenoh_cfg
        self.parent_pid = parent_pid
        self.base_args = base_args
        self.bus: Any = None
        self.nodes: list[Any] = []
        self.components: list[Any] = []
        self.drivers: list[_DriverThread] = []
        self.link: ArduSubLink | None = None  # the process's MAVLink link, when a component needs it
        self.exit_reason = ""

    # --- start-up ------------------------------------------------------------------------------
    def load(self) -> list[tuple[UnitSpec, Any]]:
        """Import every unit (raises UnitError naming the first that cannot be loaded)."""
        return [(u, u.load()) for u in self.units]

    def _start_components(self, loaded: list[tuple[UnitSpec, Any]]) -> None:
        run = self.config.run
        for spec, factory in loaded:
            if spec.kind != COMPONENT:
                continue
            comp = factory(self.config, self._link()) if spec.needs_link else factory(self.config)
            for required in ("name", "inputs", "handle"):
                if not hasattr(comp, required):
                    raise UnitError(f"component '{spec.name}' ({spec.target}) lacks '{required}'")
            if comp.name != spec.health_name:
                raise UnitError(
                    f"component '{spec.name}' ({spec.target}) calls itself '{comp.name}'; its health "
                    f"must be health/{spec.health_name} for the supervisor to watch it"
                )
            tick_hz = 0.0
            if callable(getattr(comp, "tick", None)):
                tick_hz = float(getattr(comp, "tick_hz", 0.0) or run.tick_hz)
            queue_size = queue_size_for(self.config, comp)
            self.components.append(comp)
            self.nodes.append(BusNode(self.bus, comp, queue_size=queue_size, tick_hz=tick_hz).start())
            log.info("component %s started (%s, tick %.3g Hz, queue %d)", spec.name, spec.target, tick_hz, queue_size)

    def _link(self) -> ArduSubLink:
        """The process's MAVLink link (acquired on first use, released by :meth:`_shutdown`)."""
        if self.link is None:
            self.link = acquire(self.config.autopilot, WallClock())
        return self.link

    def _start_drivers(self, loaded: list[tuple[UnitSpec, Any]], stop: threading.Event) -> None:
        for spec, module in loaded:
            if spec.kind != DRIVER:
                continue
            args = driver_arguments(module, self.base_args)
            entry = _DriverThread(spec, threading.Thread())

            def body(entry: _DriverThread = entry, module: Any = module, args: argparse.Namespace = args) -> None:
                try:
                    entry.result = int(module.run_driver(self.config, self.bus, stop, args) or 0)
                except Exception as exc:  # reported by the main loop, which exits non-zero
                    entry.error = f"{exc.__class__.__name__}: {exc}"
                    entry.result = EXIT_FAILED
                    log.exception("driver %s raised", entry.spec.name)  # entry is bound: spec moves on

            entry.thread = threading.Thread(target=body, name=f"oasis-driver-{spec.name}", daemon=True)
            self.drivers.append(entry)
            entry.thread.start()
            log.info("driver %s started (%s)", spec.name, spec.target)

    # --- liveness ------------------------------------------------------------------------------
    def alive(self, stall_s: float) -> bool:
        """Every driver thread runs and every component loop turned within ``stall_s``."""
        now = time.monotonic()
        if any(not d.thread.is_alive() for d in self.drivers):
            return False
        return all(now - node.last_beat <= stall_s for node in self.nodes)

    def _parent_gone(self) -> bool:
        return self.parent_pid is not None and os.getppid() != self.parent_pid

    # --- run -----------------------------------------------------------------------------------
    def run(
        self,
        stop: threading.Event,
        on_started: Callable[[Worker], None] | None = None,
        on_poll: Callable[[Worker], None] | None = None,
        poll_s: float = 0.2,
    ) -> int:
        """Start everything, wait for ``stop`` (or a failure), shut down. Returns the exit code."""
        try:
            loaded = self.load()
        except UnitError as exc:
            self.exit_reason = str(exc)
            log.error("%s", exc)
            return EXIT_CONFIG
        code = EXIT_OK
        clock = None
        if self.config.run.clock == "replay":
            clock = ManualClock()
        try:
            self.bus = Bus.open(self.config, clock, zenoh_cfg=self.zenoh_cfg)
        except Exception as exc:  # zenoh.ZError: the supervisor's router is not there (yet)
            self.exit_reason = f"cannot open the bus: {str(exc).split(' at ')[0]}"
            log.error("%s", self.exit_reason)
            return EXIT_FAILED
        if clock is not None:
            follow_replay_clock(self.bus, clock)
        try:
            try:
                self._start_components(loaded)
            except UnitError as exc:
                self.exit_reason = str(exc)
                log.error("%s", exc)
                return EXIT_CONFIG
            self._start_drivers(loaded, stop)
            if on_started is not None:
                on_started(self)
            while not stop.wait(poll_s):
                if self._parent_gone():
                    self.exit_reason = "supervisor gone"
                    log.warning("parent process %s is gone; stopping", self.parent_pid)
                    break
                ended = [d for d in self.drivers if not d.thread.is_alive()]
                if ended:
                    d = ended[0]
                    self.exit_reason = (
                        f"driver {d.spec.name} ended on its own (exit {d.result}"
                        + (f", {d.error}" if d.error else "")
                        + ")"
                    )
                    log.error("%s", self.exit_reason)
                    code = EXIT_FAILED
                    break
                if on_poll is not None:
                    on_poll(self)
        except Exception as exc:
            self.exit_reason = f"{exc.__class__.__name__}: {exc}"
            log.exception("worker failed")
            code = EXIT_FAILED
        finally:
            stop.set()
            self._shutdown()
        return code

    def _shutdown(self) -> None:
        for node in reversed(self.nodes):
            try:
                node.stop()
            except Exception:
                log.exception("stopping %s", node.component.name)
        for comp in reversed(self.components):
            close = getattr(comp, "close", None)
            if callable(close):
                try:
                    close()
                except Exception:
                    log.exception("closing %s", comp.name)
        deadline = time.monotonic() + self.config.run.stop_timeout_s
        for d in self.drivers:
            d.thread.join(max(0.0, deadline - time.monotonic()))
            if d.thread.is_alive():
                log.warning("driver %s did not stop within %.1f s", d.spec.name, self.config.run.stop_timeout_s)
        if self.link is not None:
            release(self.link)
            self.link = None
        if self.bus is not None:
            self.bus.close()
