"""A small dependency-free progress bar on stderr.

On a terminal it redraws one line (``\\r``) at most 5 times a second; elsewhere (CI logs, pipes)
it prints a line every 25 %. It also shows the real-time factor when told how much recorded time
the work covers.
"""

from __future__ import annotations

import sys
import time
from typing import TextIO


def _fmt_s(s: float) -> str:
    if s != s or s == float("inf"):
        return "--:--"
    s = int(round(s))
    return f"{s // 60:02d}:{s % 60:02d}" if s < 3600 else f"{s // 3600}:{s % 3600 // 60:02d}:{s % 60:02d}"


class Progress:
    """``Progress(total, "run3 frontend")``; call ``update(done)`` (absolute count), then ``close()``."""

    def __init__(
        self,
        total: int,
        label: str,
        *,
        stream: TextIO | None = None,
        width: int = 28,
        recorded_s: float | None = None,
        enabled: bool = True,
    ) -> None:
        self.total = max(1, int(total))
        self.label = label
        self.stream = stream if stream is not None else sys.stderr
        self.width = width
        self.recorded_s = recorded_s
        self.enabled = enabled
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)())
        self.t0 = time.monotonic()
        self._last_draw = 0.0
        self._last_decile = -1
        self.done = 0
        self.note = ""

    def update(self, done: int, note: str = "") -> None:
        self.done = min(int(done), self.total)
        if note:
            self.note = note
        if not self.enabled:
            return
        now = time.monotonic()
        if self.tty:
            if now - self._last_draw >= 0.2 or self.done >= self.total:
                self._last_draw = now
                self.stream.write("\r" + self.line(now) + "\x1b[K")
                self.stream.flush()
        else:
            decile = int(4 * self.done / self.total)
            if decile > self._last_decile:
                self._last_decile = decile
                self.stream.write(self.line(now) + "\n")
                self.stream.flush()

    def line(self, now: float | None = None) -> str:
        now = time.monotonic() if now is None else now
        frac = self.done / self.total
        elapsed = now - self.t0
        eta = elapsed * (1 - frac) / frac if frac > 0 else float("inf")
        filled = int(round(self.width * frac))
        bar = "#" * filled + "." * (self.width - filled)
        rtf = ""
        if self.recorded_s and elapsed > 0 and frac > 0:
            rtf = f" {self.recorded_s * frac / elapsed:5.1f}x real time"
        note = f" {self.note}" if self.note else ""
        return f"{self.label:<24} [{bar}] {100 * frac:5.1f}% {_fmt_s(elapsed)}<{_fmt_s(eta)}{rtf}{note}"

    def close(self) -> float:
        """Finish the line; returns the elapsed seconds."""
        elapsed = time.monotonic() - self.t0
        if self.enabled:
            if self.done < self.total and not self.tty:
                self.stream.write(self.line() + "\n")
            elif self.tty:
                self.stream.write("\r" + self.line() + "\x1b[K\n")
            self.stream.flush()
        return elapsed
