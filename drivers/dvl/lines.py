"""A bounded line splitter for newline-delimited text streams (A50 JSON, PD6 ASCII).

Lines end at ``\\n``, ``\\r\\n`` or a lone ``\\r``; empty lines are dropped. A line longer than
``max_line`` bytes is discarded whole (up to its terminator) and counted, so a device that
never sends a newline cannot grow memory past ``max_line`` plus one input chunk.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

_TERMINATOR = re.compile(rb"[\r\n]")


@dataclass
class LineCounters:
    bytes_in: int = 0
    lines: int = 0
    overlong: int = 0  # lines discarded for exceeding max_line
    bytes_discarded: int = 0


class LineFramer:
    """Split a byte stream into complete lines (without terminators); never raises."""

    def __init__(self, max_line: int = 65536) -> None:
        if max_line < 1:
            raise ValueError("max_line must be positive")
        self.max_line = int(max_line)
        self.counters = LineCounters()
        self._buf = bytearray()
        self._discarding = False  # inside an over-long line: drop until its terminator

    @property
    def pending_bytes(self) -> int:
        return len(self._buf)

    def reset(self) -> None:
        self._buf.clear()
        self._discarding = False

    def feed(self, data: bytes | bytearray | memoryview) -> list[bytes]:
        c = self.counters
        c.bytes_in += len(data)
        out: list[bytes] = []
        start = 0
        view = bytes(data)
        for m in _TERMINATOR.finditer(view):
            piece = view[start : m.start()]
            start = m.end()
            if self._discarding:
                c.bytes_discarded += len(piece)
                self._discarding = False
                self._buf.clear()
                continue
            if self._buf:
                piece = bytes(self._buf) + piece
                self._buf.clear()
            if not piece:
                continue
            if len(piece) > self.max_line:
                c.overlong += 1
                c.bytes_discarded += len(piece)
                continue
            c.lines += 1
            out.append(piece)
        rest = view[start:]
        if self._discarding:
            c.bytes_discarded += len(rest)
        else:
            self._buf += rest
            if len(self._buf) > self.max_line:
                c.overlong += 1
                c.bytes_discarded += len(self._buf)
                self._buf.clear()
                self._discarding = True
        return out
