"""The systemd notification protocol (sd_notify), without libsystemd.

A service started with ``Type=notify`` tells systemd about itself by sending datagrams of
newline-separated ``KEY=VALUE`` assignments to the ``AF_UNIX``/``SOCK_DGRAM`` socket named by
``$NOTIFY_SOCKET`` (systemd's man/sd_notify.xml, docs/protocols.md 6.1):

- ``READY=1``: start-up finished (systemd then considers the unit started);
- ``STATUS=<text>``: one line shown by ``systemctl status``;
- ``WATCHDOG=1``: keep-alive; with ``WatchdogSec=`` systemd exports ``$WATCHDOG_USEC`` (and
  ``$WATCHDOG_PID``) and kills the service when no keep-alive arrives within that time. Send at
  half of it (:attr:`SystemdNotifier.watchdog_interval_s`);
- ``STOPPING=1``: shutdown began; ``EXTEND_TIMEOUT_USEC=<us>``: start-up/stop needs longer.

A socket name starting with ``@`` is in the Linux abstract namespace (the ``@`` becomes a NUL
byte). Outside systemd (no ``$NOTIFY_SOCKET``) every call is a no-op returning False. Sending never
raises: a vanished socket is logged once and counted.
"""

from __future__ import annotations

import logging
import os
import socket
import threading
import time
from collections.abc import Callable, Mapping, MutableMapping

log = logging.getLogger("oasis.sdnotify")

NOTIFY_ENV = ("NOTIFY_SOCKET", "WATCHDOG_USEC", "WATCHDOG_PID")


def socket_address(name: str) -> str:
    """The address to ``sendto`` for a ``$NOTIFY_SOCKET`` value (``@name`` -> abstract ``\\0name``)."""
    if not name:
        raise ValueError("empty NOTIFY_SOCKET")
    if name[0] == "@":
        return "\0" + name[1:]
    if name[0] != "/":
        raise ValueError(f"NOTIFY_SOCKET {name!r} is neither an absolute path nor an abstract '@' name")
    return name


def _one_line(text: str) -> str:
    """A value that cannot break the KEY=VALUE framing (no newlines)."""
    return " ".join(str(text).splitlines()).strip()


class SystemdNotifier:
    """Sends sd_notify messages to one socket.

    socket_name: the ``$NOTIFY_SOCKET`` value, or None (outside systemd: everything is a no-op).
    watchdog_usec: ``$WATCHDOG_USEC`` in microseconds (0/None: no watchdog).
    """

    def __init__(self, socket_name: str | None, watchdog_usec: int | None = None) -> None:
        self.socket_name = socket_name or None
        self._address = socket_address(self.socket_name) if self.socket_name else None
        self.watchdog_usec = int(watchdog_usec) if watchdog_usec and int(watchdog_usec) > 0 else 0
        self._sock: socket.socket | None = None
        self._lock = threading.Lock()
        self.sent = 0
        self.failed = 0
        self.last_error = ""

    @classmethod
    def from_env(cls, environ: MutableMapping[str, str] | None = None, *, unset: bool = False) -> SystemdNotifier:
        """Read ``$NOTIFY_SOCKET``/``$WATCHDOG_USEC``/``$WATCHDOG_PID``.

        The watchdog applies only when ``$WATCHDOG_PID`` is absent or names this process (systemd
        sets it so that children do not think the watchdog is theirs). ``unset=True`` removes the
        variables from ``environ`` so child processes never notify in our name.
        """
        env = os.environ if environ is None else environ
        name = env.get("NOTIFY_SOCKET") or None
        usec = 0
        raw_usec = env.get("WATCHDOG_USEC", "")
        raw_pid = env.get("WATCHDOG_PID", "")
        try:
            usec = int(raw_usec) if raw_usec else 0
        except ValueError:
            log.warning("ignoring malformed WATCHDOG_USEC=%r", raw_usec)
        if raw_pid:
            try:
                if int(raw_pid) != os.getpid():
                    usec = 0
            except ValueError:
                log.warning("ignoring malformed WATCHDOG_PID=%r", raw_pid)
                usec = 0
        if unset:
            for key in NOTIFY_ENV:
                env.pop(key, None)
        try:
            return cls(name, usec)
        except ValueError as exc:
            log.warning("not notifying systemd: %s", exc)
            return cls(None, 0)

    @property
    def enabled(self) -> bool:
        return self._address is not None

    @property
    def watchdog_interval_s(self) -> float | None:
        """Seconds between keep-alives (half of ``WATCHDOG_USEC``), or None without a watchdog."""
        if not self.enabled or not self.watchdog_usec:
            return None
        return self.watchdog_usec / 2e6

    # --- sending -------------------------------------------------------------------------------
    def notify(self, *assignments: str, **fields: object) -> bool:
        """Send one datagram: positional ``"KEY=VALUE"`` strings and/or ``KEY=value`` keywords."""
        if self._address is None:
            return False
        lines = [_one_line(a) for a in assignments]
        lines += [f"{key}={_one_line(str(value))}" for key, value in fields.items()]
        payload = "\n".join(lines).encode("utf-8")
        with self._lock:
            try:
                if self._sock is None:
                    self._sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM | socket.SOCK_CLOEXEC)
                self._sock.sendto(payload, self._address)
            except OSError as exc:
                self.failed += 1
                if str(exc) != self.last_error:
                    log.warning("sd_notify to %s failed: %s", self.socket_name, exc)
                self.last_error = str(exc)
                self._close_locked()
                return False
        self.sent += 1
        return True

    def ready(self, status: str | None = None) -> bool:
        return self.notify("READY=1", **({"STATUS": status} if status else {}))

    def status(self, text: str) -> bool:
        return self.notify(STATUS=text)

    def watchdog(self) -> bool:
        return self.notify("WATCHDOG=1")

    def stopping(self, status: str | None = None) -> bool:
        return self.notify("STOPPING=1", **({"STATUS": status} if status else {}))

    def extend_timeout(self, seconds: float) -> bool:
        """Ask for more start-up (or stop) time: ``EXTEND_TIMEOUT_USEC``."""
        return self.notify(EXTEND_TIMEOUT_USEC=int(seconds * 1e6))

    def _close_locked(self) -> None:
        if self._sock is not None:
            try:
                self._sock.close()
            finally:
                self._sock = None

    def close(self) -> None:
        with self._lock:
            self._close_locked()


class WatchdogKeeper:
    """Sends ``WATCHDOG=1`` every half watchdog period, but only while ``healthy()`` says so.

    Good practice from systemd: ping from the main loop and only after checking that the work is
    really progressing, so a stalled service is restarted instead of kept alive by a timer thread.
    Call :meth:`poll` from the main loop, as often as you like.
    """

    def __init__(
        self,
        notifier: SystemdNotifier,
        healthy: Callable[[], bool] | None = None,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.notifier = notifier
        self.healthy = healthy or (lambda: True)
        self.clock = clock
        self.interval_s = notifier.watchdog_interval_s
        self._next = clock()
        self.pings = 0
        self.withheld = 0

    def poll(self) -> bool:
        """Ping if it is time and the service is healthy; returns whether a ping was sent."""
        if self.interval_s is None:
            return False
        now = self.clock()
        if now < self._next:
            return False
        if not self.healthy():
            self.withheld += 1
            return False
        self._next = now + self.interval_s
        if self.notifier.watchdog():
            self.pings += 1
            return True
        return False


def child_environment(environ: Mapping[str, str] | None = None) -> dict[str, str]:
    """A copy of the environment without the notification variables (for child processes)."""
    env = dict(os.environ if environ is None else environ)
    for key in NOTIFY_ENV:
        env.pop(key, None)
    return env
