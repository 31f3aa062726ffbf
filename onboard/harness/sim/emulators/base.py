"""Shared pieces of the live emulators: the simulated clock and the start/stop/restart life cycle."""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable


class SimClock:
    """Simulated seconds since the start of the run, advancing at ``rate`` x wall time."""

    def __init__(self, rate: float = 1.0) -> None:
        if rate <= 0:
            raise ValueError("real-time factor must be > 0")
        self.rate = float(rate)
        self._mono0 = time.monotonic()
        self.epoch0 = time.time()  # Unix time of sim t = 0 (device timestamps)

    def now_s(self) -> float:
        return (time.monotonic() - self._mono0) * self.rate

    def wall_delay(self, sim_t: float) -> float:
        """Wall seconds until the sim clock reaches ``sim_t`` (<= 0 when past)."""
        return (sim_t - self.now_s()) / self.rate

    def unix_s(self, sim_t: float) -> float:
        return self.epoch0 + sim_t


class Emulator:
    """A device emulator with threads; ``start``/``stop``/``restart`` (forced disconnects for tests)."""

    name = "emulator"

    def __init__(self) -> None:
        self.log = logging.getLogger(f"oasis.sim.{self.name}")
        self._stop = threading.Event()
        self._threads: list[threading.Thread] = []
        self.running = False
        self.errors = 0
        self.last_error = ""

    def start(self) -> None:
        if self.running:
            return
        self._stop = threading.Event()
        self._threads = []
        self._open()
        self.running = True

    def stop(self) -> None:
        if not self.running:
            return
        self._stop.set()
        self._close()
        for th in self._threads:
            th.join(timeout=3.0)
        self._threads = []
        self.running = False

    def restart(self, down_s: float = 0.0) -> None:
        """Drop every connection (as a power cycle would), optionally stay down, then come back."""
        self.stop()
        if down_s > 0:
            time.sleep(down_s)
        self.start()

    # subclasses
    def _open(self) -> None:  # pragma: no cover - abstract
        raise NotImplementedError

    def _close(self) -> None:  # pragma: no cover - abstract
        raise NotImplementedError

    def _spawn(self, target: Callable[..., None], *args: object, name: str = "") -> threading.Thread:
        th = threading.Thread(target=self._guard, args=(target, *args), name=f"{self.name}-{name}", daemon=True)
        self._threads.append(th)
        th.start()
        return th

    def _guard(self, target: Callable[..., None], *args: object) -> None:
        try:
            target(*args)
        except Exception as exc:  # noqa: BLE001 - an emulator thread never dies silently
            if not self._stop.is_set():
                self.errors += 1
                self.last_error = f"{type(exc).__name__}: {exc}"
                self.log.exception("%s thread failed", self.name)

    def _sleep(self, wall_s: float) -> bool:
        """Sleep unless stopped; True when the emulator is stopping."""
        return self._stop.wait(max(0.0, wall_s))
