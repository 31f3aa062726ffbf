"""The onboard supervisor: one worker process per group, restarted when it dies or its health stops.

Process model (README "Onboard service and topside monitoring"): the supervisor is the only
process systemd knows (``Type=notify``, ``NotifyAccess=main``). It hosts the Zenoh router on
``[zenoh] listen`` (``[run] bus = "router"``), starts ``oasis run --only GROUP`` for every group of
the :class:`~onboard.service.registry.Plan` as a client of that router, and watches
``health/*`` on the bus:

- a worker that exits is restarted after a backoff that doubles on every consecutive failure
  (``restart_backoff_s`` .. ``restart_backoff_max_s``) and resets once it has been healthy for
  ``stable_after_s``; a worker that exits with EX_CONFIG (78: a unit cannot be loaded) is not;
- a worker whose unit's health stops for ``health_timeout_s`` (or never starts within
  ``startup_timeout_s``) is presumed hung: SIGTERM, SIGKILL after ``stop_timeout_s``, restart;
- restarts are counted per group and published on ``health/supervisor`` at 1 Hz;
- systemd gets ``READY=1`` once every unit has reported health (or the start-up timeout passed),
  ``STATUS=`` with a one-line summary, ``WATCHDOG=1`` only while the supervisor's own loop runs
  and its own health comes back over the bus (so a wedged bus session gets the whole service
  restarted by systemd), and ``STOPPING=1`` on shutdown.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import os
import re
import shutil
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

from onboard.bus import Bus
from onboard.clock import EPOCH_ENV, run_epoch_offset_ns
from onboard.config import OasisConfig, ZenohConfig
from onboard.runtime import HEALTH_DEGRADED, HEALTH_ERROR, HEALTH_OK, HEALTH_STARTING, HEALTH_STOPPED, HealthTracker
from onboard.service.registry import Group, Plan
from onboard.service.sdnotify import SystemdNotifier, WatchdogKeeper, child_environment
from onboard.service.worker import EXIT_CONFIG
from onboard.state import DIVE_ENV, Dive, DiveFile, establish_run, state_dir

log = logging.getLogger("oasis.supervisor")

SUPERVISOR_NAME = "supervisor"
_ENDPOINT = re.compile(r"^(?P<proto>[a-z]+)/(?P<host>\[[^\]]+\]|[^:/]+):(?P<port>\d+)$")

WAITING, RUNNING, STOPPING, FAILED = "waiting", "running", "stopping", "failed"
_SPAWN_GRACE_S = 0.25  # health arriving this soon after a spawn is from the previous instance


def router_endpoint(listen: Sequence[str]) -> str:
    """The endpoint local workers dial to reach a router listening on ``listen``.

    A wildcard host (``0.0.0.0``, ``[::]``) is dialled on loopback; the port must be fixed.
    """
    for ep in listen:
        m = _ENDPOINT.match(ep.strip())
        if not m or m.group("proto") not in ("tcp", "udp", "tls", "quic"):
            continue
        host, port = m.group("host"), int(m.group("port"))
        if port == 0:
            raise ValueError(f"[zenoh] listen {ep!r}: the router needs a fixed port for its workers to dial")
        if host in ("0.0.0.0", "*"):
            host = "127.0.0.1"
        elif host in ("[::]", "::"):
            host = "[::1]"
        return f"{m.group('proto')}/{host}:{port}"
    raise ValueError(f"[zenoh] listen {list(listen)!r} has no tcp/udp endpoint the workers can dial")


def router_zenoh(cfg: ZenohConfig) -> ZenohConfig:
    """The supervisor's own session: a router on the configured endpoints."""
    return dataclasses.replace(cfg, mode="router", listen=list(cfg.listen), connect=list(cfg.connect))


def worker_overrides(config: OasisConfig) -> list[str]:
    """Config overrides that make a worker a client of the supervisor's router."""
    if config.run.bus != "router":
        return []
    ep = router_endpoint(config.zenoh.listen)
    return ["zenoh.mode=client", f'zenoh.connect=["{ep}"]', "zenoh.listen=[]"]


def group_niceness(entries: Sequence[str], group: Group) -> int:
    """The niceness of a worker: the highest ``NAME=N`` of ``[run] nice`` among its units (0..19)."""
    names = {u.name for u in group.units}
    best = 0
    for entry in entries:
        name, sep, value = entry.partition("=")
        if not sep:
            raise ValueError(f"run.nice entry {entry!r}: expected NAME=N")
        try:
            n = int(value)
        except ValueError:
            raise ValueError(f"run.nice entry {entry!r}: expected NAME=N with N an integer 0..19") from None
        if name.strip() in names:
            best = max(best, min(19, max(0, n)))
    return best


@dataclass
class Child:
    """One worker process and its supervision state."""

    group: Group
    state: str = WAITING
    proc: subprocess.Popen | None = None
    started_at: float = 0.0
    next_start_at: float = 0.0
    term_deadline: float = 0.0
    killed: bool = False
    restarts: int = 0
    consecutive_failures: int = 0
    last_reason: str = ""
    stop_reason: str = ""
    last_health: dict[str, float] = field(default_factory=dict)
    last_state: dict[str, int] = field(default_factory=dict)
    last_latency_s: dict[str, float] = field(default_factory=dict)
    last_status: dict[str, str] = field(default_factory=dict)
    ever_healthy: bool = False

    @property
    def name(self) -> str:
        return self.group.name

    @property
    def pid(self) -> int | None:
        return self.proc.pid if self.proc is not None else None


class Supervisor:
    """Starts and watches the worker processes of a :class:`Plan`."""

    def __init__(
        self,
        config: OasisConfig,
        plan: Plan,
        *,
        config_path: str | None = None,
        overrides: Sequence[str] = (),
        verbosity: int = 0,
        python: str = sys.executable,
        notifier: SystemdNotifier | None = None,
        clock: Callable[[], float] = time.monotonic,
        cwd: str | None = None,
    ) -> None:
        self.config = config
        self.plan = plan
        self.settings = config.run
        self.config_path = config_path
        self.overrides = list(overrides)
        self.verbosity = verbosity
        self.python = python
        self.cwd = cwd
        self.notifier = notifier or SystemdNotifier(None)
        self.clock = clock
        self.children = [Child(g) for g in plan.groups]
        self._by_health = {name: c for c in self.children for name in c.group.health_names}
        self._lock = threading.Lock()
        self.tracker = HealthTracker(SUPERVISOR_NAME, tuple(self._by_health))
        self.others: dict[str, tuple[float, int, str]] = {}  # health from units we do not run
        self.bus: Any = None
        self._self_seen = 0.0
        self._started = 0.0
        self.ready_sent = False
        self._last_status = ""
        self._last_status_at = 0.0
        self.total_restarts = 0
        self.last_restart_reason = ""
        self.watchdog = WatchdogKeeper(self.notifier, self._service_ok, clock)
        self.dive: Dive | None = None
        self._dive_file: DiveFile | None = None

    # --- bus -------------------------------------------------------------------------------------
    def _zenoh(self) -> ZenohConfig:
        return router_zenoh(self.config.zenoh) if self.settings.bus == "router" else self.config.zenoh

    def _on_health(self, msg: Any) -> None:
        now = self.clock()
        name = str(msg.component)
        with self._lock:
            if name == SUPERVISOR_NAME:
                self._self_seen = now
                return
            self.tracker.arrived(name, now)
            self.tracker.processed += 1
            child = self._by_health.get(name)
            if child is None:
                self.others[name] = (now, int(msg.state), str(msg.status))
                return
            if child.state not in (RUNNING, STOPPING) or now - child.started_at < _SPAWN_GRACE_S:
                return  # a late report of the previous instance (the new one needs far longer to start)
            child.last_health[name] = now
            child.last_latency_s[name] = float(msg.latency_ms) * 1e-3
            child.last_state[name] = int(msg.state)
            child.last_status[name] = str(msg.status)

    def bus_ok(self, now: float | None = None) -> bool:
        """Our own health came back over the bus recently (or we are still starting)."""
        now = self.clock() if now is None else now
        grace = max(self.settings.health_timeout_s, 3.0)
        if self._self_seen == 0.0:
            return now - self._started < grace
        return now - self._self_seen <= self.settings.health_timeout_s

    def _service_ok(self) -> bool:
        return self.bus is not None and self.bus_ok()

    # --- processes -------------------------------------------------------------------------------
    def command(self, group: Group) -> list[str]:
        """The command line of a group's worker (under ``nice -n N`` when ``[run] nice`` names one of its units)."""
        argv = [
            self.python,
            "-m",
            "onboard.cli.main",
            "run",
            "--only",
            ",".join(u.name for u in group.units),
            "--parent-pid",
            str(os.getpid()),
        ]
        niceness = group_niceness(self.config.run.nice, group)
        nice_exe = shutil.which("nice")
        if niceness > 0 and nice_exe:
            argv = [nice_exe, "-n", str(niceness), *argv]  # before exec: every thread of the worker inherits it
        if self.config_path:
            argv += ["--config", str(self.config_path)]
        for o in self.overrides + worker_overrides(self.config):
            argv += ["--set", o]
        argv += ["-v"] * self.verbosity
        return argv

    def _spawn(self, child: Child, now: float) -> None:
        argv = self.command(child.group)
        env = child_environment()
        env.setdefault("PYTHONUNBUFFERED", "1")
        # one time base and one dive for every worker, whenever it (re)starts (onboard/clock.py, onboard/state.py)
        env[EPOCH_ENV] = str(run_epoch_offset_ns())
        if self.dive is not None:
            env[DIVE_ENV] = self.dive.id
        try:
            child.proc = subprocess.Popen(argv, env=env, cwd=self.cwd, stdin=subprocess.DEVNULL, start_new_session=True)
        except OSError as exc:
            child.last_reason = f"cannot start: {exc}"
            log.error("group %s: %s", child.name, child.last_reason)
            self._schedule_restart(child, now, child.last_reason)
            return
        with self._lock:
            child.state = RUNNING
            child.started_at = now
            child.killed = False
            child.stop_reason = ""
            child.last_health.clear()
            child.last_state.clear()
            child.last_status.clear()
            child.last_latency_s.clear()
            child.ever_healthy = False
        log.info("started %s (pid %d)", child.name, child.proc.pid)

    def _backoff(self, child: Child) -> float:
        s = self.settings
        n = max(1, child.consecutive_failures)
        return min(s.restart_backoff_max_s, s.restart_backoff_s * (2 ** (n - 1)))

    def _schedule_restart(self, child: Child, now: float, reason: str) -> None:
        child.restarts += 1
        self.total_restarts += 1
        child.consecutive_failures += 1
        delay = self._backoff(child)
        child.state = WAITING
        child.next_start_at = now + delay
        child.last_reason = reason
        self.last_restart_reason = f"{child.name}: {reason}"
        log.warning("%s: %s; restart #%d in %.1f s", child.name, reason, child.restarts, delay)

    def _exited(self, child: Child, rc: int, now: float) -> None:
        reason = child.stop_reason or f"exited with code {rc}"
        if child.stop_reason:
            reason += f" (killed, exit {rc})"
        child.proc = None
        if rc == EXIT_CONFIG and not child.stop_reason:
            child.state = FAILED
            child.last_reason = f"configuration error (exit {rc}): a unit cannot be loaded; not restarting"
            self.last_restart_reason = f"{child.name}: {child.last_reason}"
            log.error("%s: %s", child.name, child.last_reason)
            return
        self._schedule_restart(child, now, reason)

    def _terminate(self, child: Child, reason: str, now: float) -> None:
        if child.proc is None:
            return
        child.state = STOPPING
        child.stop_reason = reason
        child.term_deadline = now + self.settings.stop_timeout_s
        log.warning("%s (pid %d): %s; terminating", child.name, child.proc.pid, reason)
        try:
            child.proc.send_signal(signal.SIGTERM)
        except ProcessLookupError:
            pass

    def stale_reason(self, child: Child, now: float) -> str | None:
        """Why a running child looks hung, or None."""
        s = self.settings
        with self._lock:
            for name in child.group.health_names:
                last = child.last_health.get(name)
                if last is None:
                    if now - child.started_at > s.startup_timeout_s:
                        return f"no health from {name} within {s.startup_timeout_s:g} s of start"
                elif now - last > self.health_allowance(child, name):
                    return f"health of {name} stopped {now - last:.1f} s ago"
        return None

    def health_allowance(self, child: Child, name: str) -> float:
        """Silence tolerated from a running unit: ``health_timeout_s``, or three of its own latencies.

        A component reports health between messages; one that needs 3 s per message (perception on a
        small computer) must not be taken for hung. Capped by the start-up timeout.
        """
        s = self.settings
        latency = child.last_latency_s.get(name, 0.0)
        if not math.isfinite(latency) or latency <= 0:
            return s.health_timeout_s
        return min(max(s.health_timeout_s, 3.0 * latency + 1.0), max(s.health_timeout_s, s.startup_timeout_s))

    def _supervise(self, child: Child, now: float) -> None:
        if child.state == WAITING:
            if now >= child.next_start_at:
                self._spawn(child, now)
            return
        if child.state == FAILED or child.proc is None:
            return
        rc = child.proc.poll()
        if rc is not None:
            self._exited(child, rc, now)
            return
        if child.state == STOPPING:
            if now >= child.term_deadline and not child.killed:
                log.warning(
                    "%s (pid %d) ignored SIGTERM for %.1f s; SIGKILL",
                    child.name,
                    child.proc.pid,
                    self.settings.stop_timeout_s,
                )
                child.killed = True
                try:
                    child.proc.kill()
                except ProcessLookupError:
                    pass
            return
        if self.bus_ok(now):  # judge silence only while our own bus session works
            reason = self.stale_reason(child, now)
            if reason:
                self._terminate(child, reason, now)
                return
        with self._lock:
            all_seen = all(n in child.last_health for n in child.group.health_names)
        if all_seen:
            child.ever_healthy = True
            if now - child.started_at >= self.settings.stable_after_s:
                child.consecutive_failures = 0

    # --- reporting -------------------------------------------------------------------------------
    def summary(self) -> tuple[int, str]:
        """(health state, one line) of the whole stack."""
        running = [c for c in self.children if c.state == RUNNING and c.ever_healthy]
        failed = [c for c in self.children if c.state == FAILED]
        restarts = {c.name: c.restarts for c in self.children if c.restarts}
        starting = [c for c in self.children if c.state == RUNNING and not c.ever_healthy]
        degraded = []
        with self._lock:
            for c in self.children:
                for n, st in c.last_state.items():
                    if st in (HEALTH_DEGRADED, HEALTH_ERROR):
                        degraded.append(n)
        parts = [f"{len(running)}/{len(self.children)} processes up"]
        if starting:
            parts.append("starting " + ", ".join(c.name for c in starting))
        if degraded:
            parts.append("degraded " + ", ".join(sorted(degraded)))
        if failed:
            parts.append("FAILED " + ", ".join(c.name for c in failed))
        if restarts:
            parts.append("restarts " + ", ".join(f"{k}={v}" for k, v in restarts.items()))
        if failed:
            state = HEALTH_ERROR
        elif len(running) < len(self.children) or degraded:
            state = HEALTH_DEGRADED if self.ready_sent else HEALTH_STARTING
        else:
            state = HEALTH_OK
        return state, "; ".join(parts)

    def _publish_health(self, pub: Any, now: float, state: int | None = None, status: str | None = None) -> None:
        st, text = self.summary()
        self.tracker.state = st if state is None else state
        self.tracker.status = text if status is None else status
        self.tracker.failed = self.total_restarts
        self.tracker.last_error = self.last_restart_reason
        try:
            pub.put(self.tracker.message(self.bus.clock.now_ns(), now))
        except Exception as exc:
            log.warning("supervisor health publish failed: %s", exc)

    def _notify(self, now: float) -> None:
        state, text = self.summary()
        if not self.ready_sent:
            everyone = all(c.ever_healthy or c.state == FAILED for c in self.children)
            if everyone or now - self._started >= self.settings.startup_timeout_s:
                self.ready_sent = True
                self.notifier.ready(text)
                self._last_status, self._last_status_at = text, now
                log.info("ready: %s", text)
                return
        if text != self._last_status and now - self._last_status_at >= 1.0:
            self.notifier.status(text)
            self._last_status, self._last_status_at = text, now
        self.watchdog.poll()

    # --- main loop -------------------------------------------------------------------------------
    def run(self, stop: threading.Event, poll_s: float = 0.1) -> int:
        self._started = self.clock()
        self.dive = establish_run(self.config)
        self._dive_file = DiveFile(state_dir(self.config)) if self.config.run.persist else None
        next_dive_touch = self._started
        zcfg = self._zenoh()
        try:
            self.bus = Bus.open(self.config, zenoh_cfg=zcfg)
        except Exception as exc:  # zenoh.ZError: typically the port is taken
            log.error(
                "cannot host the bus (%s on %s): %s -- is another `oasis run`, or a tool with the same "
                "[zenoh] listen, running?",
                zcfg.mode,
                ", ".join(zcfg.listen),
                str(exc).split(" at ")[0],
            )
            self.notifier.status(f"cannot open the bus on {', '.join(zcfg.listen)}")
            return 1
        health_pub = self.bus.publisher("health/{component}", component=SUPERVISOR_NAME)
        self.bus.subscribe("health/{component}", self._on_health, component="*")
        self.notifier.status(f"starting {len(self.children)} processes")
        next_health = self._started
        try:
            while not stop.is_set():
                now = self.clock()
                for child in self.children:
                    try:
                        self._supervise(child, now)
                    except Exception:
                        log.exception("supervising %s", child.name)
                if now >= next_health:
                    next_health = now + 1.0
                    self._publish_health(health_pub, now)
                if self._dive_file is not None and now >= next_dive_touch:
                    next_dive_touch = now + self.settings.checkpoint_interval_s
                    self._touch_dive()
                self._notify(now)
                stop.wait(poll_s)
            log.info("stopping %d processes", sum(c.proc is not None for c in self.children))
            self.notifier.stopping("stopping")
            self._stop_all()
            log.info("stopped")
            self._publish_health(health_pub, self.clock(), HEALTH_STOPPED, "stopped")
        finally:
            self._stop_all()
            self.bus.close()
        return 0

    def _touch_dive(self) -> None:
        """dive.json says the stack is alive (a restarted stack continues this dive within run.resume_max_age_s)."""
        try:
            self._dive_file.write(self.dive.id, run_epoch_offset_ns())
        except OSError as exc:
            log.warning("cannot write %s: %s", self._dive_file.path, exc)

    def _stop_all(self) -> None:
        """SIGTERM every worker, SIGKILL what is left after ``stop_timeout_s``."""
        live = [c for c in self.children if c.proc is not None and c.proc.poll() is None]
        for c in live:
            try:
                c.proc.send_signal(signal.SIGTERM)
            except ProcessLookupError:
                pass
        deadline = self.clock() + self.settings.stop_timeout_s
        for c in live:
            try:
                c.proc.wait(max(0.05, deadline - self.clock()))
            except subprocess.TimeoutExpired:
                log.warning("%s (pid %d) did not stop; SIGKILL", c.name, c.proc.pid)
                c.proc.kill()
                c.proc.wait(5.0)
        for c in self.children:
            if c.proc is not None and c.proc.poll() is not None:
                c.proc = None
                c.state = WAITING
