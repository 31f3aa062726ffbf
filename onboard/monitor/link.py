"""The topside's Zenoh session to the vehicle, kept up whatever the vehicle does.

Zenoh clients and peers re-dial their ``connect`` endpoints on their own when a link drops and
keep their subscriptions (checked on loopback: a router that closed and came back on the same
port delivered again within ~1 s). What they do not do is *open* in client mode while nothing
listens there (``zenoh.open`` raises). So this module opens the session in a background thread
with retries, watches connectivity (routers in client mode, peers or routers in peer mode),
counts losses and returns, and -- belt and braces -- reopens a session that has had no route
for ``reopen_after_s``.
"""

from __future__ import annotations

import dataclasses
import logging
import threading
import time
from collections.abc import Callable
from typing import Any

from onboard.config import OasisConfig, ZenohConfig

log = logging.getLogger("oasis.monitor.link")

CONNECTING, CONNECTED, NO_ROUTE, CLOSED = "connecting", "connected", "no route to vehicle", "closed"


def topside_zenoh(config: OasisConfig, *, connect: list[str] | None = None, mode: str | None = None) -> ZenohConfig:
    """The monitor's session from ``[monitor]`` (and command-line overrides)."""
    m = config.monitor
    mode = mode or m.mode
    # The TLS identity (tls, ca_certificate, certificate, private_key) comes from the topside's [zenoh].
    return dataclasses.replace(
        config.zenoh,
        mode=mode,
        listen=[] if mode == "client" else list(m.listen),
        connect=list(connect if connect else m.connect),
        multicast_scouting=False,
        gossip_scouting=False,
        shared_memory=False,
    )


class VehicleLink:
    """Opens the session, subscribes to every stream of the vehicle, and reports connectivity.

    on_sample(stream spec, concrete stream name, payload bytes) runs on Zenoh's threads.
    """

    def __init__(
        self,
        config: OasisConfig,
        zenoh_cfg: ZenohConfig,
        on_sample: Callable[[Any, str, bytes], None],
        *,
        retry_s: float = 1.0,
        reopen_after_s: float = 30.0,
    ) -> None:
        self.config = config
        self.zenoh_cfg = zenoh_cfg
        self.on_sample = on_sample
        self.retry_s = retry_s
        self.reopen_after_s = reopen_after_s
        self.state = CONNECTING
        self.detail = ""
        self.bus: Any = None
        self.subscription: Any = None
        self.opened = 0
        self.losses = 0
        self.returns = 0
        self.connected_since = 0.0
        self._no_route_since = 0.0
        self._was_connected = False
        self._stop = threading.Event()
        self._lock = threading.Lock()
        self._thread = threading.Thread(target=self._loop, name="oasis-monitor-link", daemon=True)

    @property
    def endpoint(self) -> str:
        return ", ".join(self.zenoh_cfg.connect) or ", ".join(self.zenoh_cfg.listen)

    def start(self) -> VehicleLink:
        self._thread.start()
        return self

    def _open(self) -> bool:
        import zenoh

        from onboard.bus import Bus  # zenoh loads here, in the link thread: the screen is up before
        from onboard.bus.session import open_session

        try:
            session = open_session(self.zenoh_cfg)
        except zenoh.ZError as exc:
            self.state, self.detail = CONNECTING, str(exc).split(" at ")[0]
            return False
        bus = Bus(session, self.config.vehicle.id)
        sub = bus.subscribe_all(self.on_sample, decode=False)
        with self._lock:
            self.bus, self.subscription = bus, sub
        self.opened += 1
        self.detail = ""
        log.info("session open to %s (%s mode)", self.endpoint, self.zenoh_cfg.mode)
        return True

    def _close(self) -> None:
        with self._lock:
            bus, self.bus, self.subscription = self.bus, None, None
        if bus is not None:
            try:
                bus.close()
            except Exception as exc:  # closing a broken session must not stop the monitor
                log.warning("closing the session: %s", exc)

    def _route(self) -> bool:
        session = self.bus.session
        routers = list(session.info.routers_zid())
        if self.zenoh_cfg.mode == "client":
            return bool(routers)
        return bool(routers or list(session.info.peers_zid()))

    def _loop(self) -> None:
        while not self._stop.is_set():
            if self.bus is None:
                if not self._open():
                    self._stop.wait(self.retry_s)
                    continue
            now = time.monotonic()
            try:
                up = self._route()
            except Exception as exc:
                up, self.detail = False, str(exc)
            if up:
                if not self._was_connected:
                    self.connected_since = now
                    if self.opened > 1 or self.losses:
                        self.returns += 1
                self._was_connected = True
                self.state = CONNECTED
                self._no_route_since = 0.0
            else:
                if self._was_connected:
                    self.losses += 1
                    log.warning("lost the vehicle at %s", self.endpoint)
                self._was_connected = False
                self.state = NO_ROUTE
                self._no_route_since = self._no_route_since or now
                if now - self._no_route_since > self.reopen_after_s:
                    log.warning("no route for %.0f s: reopening the session", now - self._no_route_since)
                    self._close()
                    self._no_route_since = 0.0
                    continue
            self._stop.wait(0.5)

    def counters(self) -> Any:
        with self._lock:
            return self.subscription.counters if self.subscription is not None else None

    def stop(self) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(3.0)
        self._close()
        self.state = CLOSED
