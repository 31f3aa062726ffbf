"""``oasis monitor --record OUT.mcap``: what the topside receives, written as an OASIS recording.

The payloads are the bus's CDR bytes, unchanged, through :class:`~onboard.bus.recording.RecordingWriter`,
so the file replays with ``oasis replay`` and opens in Foxglove. ``log_time`` is the message's
header stamp (the measurement time, as everywhere in OASIS recordings); ``publish_time`` is the
topside receive time, so link latency and gaps can be studied afterwards. Writing happens on a
thread behind a bounded queue: a slow disk drops (and counts) samples instead of stalling Zenoh.
"""

from __future__ import annotations

import logging
import os
import queue
import threading
import time

from onboard.bus.recording import RecordingWriter

log = logging.getLogger("oasis.monitor.record")


class TopsideRecorder:
    def __init__(self, path: str | os.PathLike, *, vehicle: str, endpoint: str = "", max_queue: int = 4096) -> None:
        self.path = path
        self.writer = RecordingWriter(
            path,
            vehicle=vehicle,
            metadata={
                "topside": {"endpoint": endpoint, "started_unix_s": f"{time.time():.3f}", "recorder": "oasis monitor"}
            },
        )
        self._queue: queue.Queue[tuple[str, bytes, int, int] | None] = queue.Queue(maxsize=max_queue)
        self.dropped = 0
        self.failed = 0
        self.last_error = ""
        self._thread = threading.Thread(target=self._loop, name="oasis-monitor-record", daemon=True)
        self._thread.start()

    def put(self, stream: str, payload: bytes, stamp_ns: int | None) -> None:
        """Queue one received sample (called from Zenoh's thread)."""
        rx_ns = time.time_ns()
        try:
            self._queue.put_nowait((stream, payload, stamp_ns if stamp_ns else rx_ns, rx_ns))
        except queue.Full:
            self.dropped += 1

    def _loop(self) -> None:
        while True:
            item = self._queue.get()
            if item is None:
                return
            stream, payload, log_ns, rx_ns = item
            try:
                self.writer.write_raw(stream, payload, log_ns, publish_time_ns=rx_ns)
            except Exception as exc:  # an unregistered stream or a full disk: count, keep going
                self.failed += 1
                if str(exc) != self.last_error:
                    log.warning("recording %s failed: %s", stream, exc)
                self.last_error = str(exc)

    @property
    def count(self) -> int:
        return self.writer.count

    @property
    def bytes(self) -> int:
        return self.writer.bytes

    def close(self) -> None:
        self._queue.put(None)
        self._thread.join(10.0)
        self.writer.close()
