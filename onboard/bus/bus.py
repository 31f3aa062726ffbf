"""The typed publish/subscribe API over Zenoh.

    bus = Bus.open(config)                       # one session per process
    pub = bus.publisher("sonar/ping")
    pub.put(SonarPing(header=header(bus.clock.now_ns(), "sonar"), ...))
    bus.subscribe("sonar/ping", on_ping)        # on_ping(msg) gets a decoded SonarPing
    sub = bus.subscribe("perception/objects")   # no callback: a bounded queue, sub.recv(timeout)
    bus.close()

Payloads are ROS 2 CDR (``onboard.bus.types``); the Zenoh encoding is
``application/cdr;<ros type>``; an 8-byte little-endian per-publisher sequence number rides as
the attachment so receivers can count gaps. A payload that fails to decode is counted and
logged with its stream name; it never raises into Zenoh's thread, and neither does a failing
user callback.
"""

from __future__ import annotations

import logging
import queue
import struct
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import zenoh

from onboard.bus import types as msgs
from onboard.bus.session import open_session
from onboard.bus.streams import KEY_ROOT, PRIORITIES, Stream, stream, stream_of_key
from onboard.clock import Clock, WallClock
from onboard.config import OasisConfig, ZenohConfig

log = logging.getLogger("oasis.bus")
_SEQ = struct.Struct("<Q")
_LOG_EVERY_S = 5.0


_CONGESTION = {"drop": zenoh.CongestionControl.DROP, "block": zenoh.CongestionControl.BLOCK}
_PRIORITY = {name: getattr(zenoh.Priority, name.upper()) for name in PRIORITIES}


@dataclass
class StreamCounters:
    """Per-subscription counters (thread-safe enough for monitoring: ints under the GIL)."""

    received: int = 0
    decode_failures: int = 0
    callback_failures: int = 0
    dropped: int = 0  # queue full (queue mode) -- newest kept, oldest dropped
    gaps: int = 0  # sequence numbers that never arrived
    last_error: str = ""
    _last_seq: dict[bytes, int] = field(default_factory=dict)
    _last_log: float = 0.0


class Publisher:
    """Publishes typed messages of one stream."""

    def __init__(self, bus: Bus, spec: Stream, key: str, *, lossless: bool = False) -> None:
        self.stream = spec
        self.key = key
        self._encoding = zenoh.Encoding.APPLICATION_CDR.with_schema(spec.msgtype)
        congestion = "block" if lossless else spec.congestion
        self._pub = bus.session.declare_publisher(
            key,
            encoding=self._encoding,
            congestion_control=_CONGESTION[congestion],
            priority=_PRIORITY[spec.priority],
            express=spec.express,
        )
        self._seq = 0
        self._lock = threading.Lock()
        self.published = 0

    def put(self, msg: Any) -> None:
        """Encode and publish. The message must be of the stream's type."""
        mtype = getattr(msg, "__msgtype__", None)
        if mtype != self.stream.msgtype:
            raise TypeError(f"stream {self.stream.name} carries {self.stream.msgtype}, got {mtype}")
        self.put_raw(msgs.encode(msg, mtype))

    def put_raw(self, payload: bytes) -> None:
        """Publish an already CDR-encoded payload (replay, bridges)."""
        with self._lock:
            self._seq += 1
            seq = self._seq
        self._pub.put(payload, attachment=_SEQ.pack(seq))
        self.published += 1

    def close(self) -> None:
        try:
            self._pub.undeclare()
        except zenoh.ZError:  # session already closed
            pass


class Subscription:
    """A subscription to one stream, either with a callback or as a bounded queue."""

    def __init__(
        self,
        bus: Bus,
        spec: Stream | None,
        key: str,
        callback: Callable[..., None] | None,
        *,
        decode: bool,
        queue_size: int,
        with_stream: bool,
    ) -> None:
        self.stream = spec
        self.key = key
        self.counters = StreamCounters()
        self._callback = callback
        self._decode = decode
        self._with_stream = with_stream
        self._queue: queue.Queue | None = None if callback else queue.Queue(maxsize=queue_size)
        self._sub = bus.session.declare_subscriber(key, self._on_sample)

    # Zenoh thread ---------------------------------------------------------------------------
    def _on_sample(self, sample: zenoh.Sample) -> None:
        c = self.counters
        key = str(sample.key_expr)
        spec = self.stream
        name = spec.name if spec is not None else key
        if spec is None or self._with_stream:
            found = stream_of_key(key)
            if found is None:
                self._fail(key, "key is not a registered stream")
                return
            spec, _vehicle, name = found
        c.received += 1
        self._track_sequence(sample)
        payload = sample.payload.to_bytes()
        item: Any = payload
        if self._decode:
            try:
                item = msgs.decode(payload, spec.msgtype)
            except Exception as exc:  # malformed payload: count, log, skip
                c.decode_failures += 1
                self._fail(name, f"decode failed ({len(payload)} bytes): {exc.__class__.__name__}: {exc}")
                return
        args = (spec, name, item) if self._with_stream else (item,)
        if self._queue is not None:
            while True:
                try:
                    self._queue.put_nowait(args if self._with_stream else item)
                    break
                except queue.Full:
                    try:
                        self._queue.get_nowait()
                        c.dropped += 1
                    except queue.Empty:
                        pass
            return
        try:
            self._callback(*args)  # type: ignore[misc]
        except Exception as exc:
            c.callback_failures += 1
            self._fail(name, f"callback raised {exc.__class__.__name__}: {exc}")

    def _track_sequence(self, sample: zenoh.Sample) -> None:
        att = sample.attachment
        if att is None:
            return
        raw = att.to_bytes()
        if len(raw) != _SEQ.size:
            return
        (seq,) = _SEQ.unpack(raw)
        src = str(sample.key_expr).encode()
        last = self.counters._last_seq.get(src)
        if last is not None and seq > last + 1:
            self.counters.gaps += seq - last - 1
        self.counters._last_seq[src] = seq

    def _fail(self, name: str, message: str) -> None:
        c = self.counters
        c.last_error = message
        now = time.monotonic()
        if now - c._last_log >= _LOG_EVERY_S:
            c._last_log = now
            log.warning(
                "stream %s: %s (decode failures %d, callback failures %d)",
                name,
                message,
                c.decode_failures,
                c.callback_failures,
            )

    # consumer side --------------------------------------------------------------------------
    def recv(self, timeout: float | None = None) -> Any:
        """Next message (queue mode). Raises queue.Empty on timeout."""
        if self._queue is None:
            raise RuntimeError("this subscription has a callback; it has no queue")
        return self._queue.get(timeout=timeout)

    def drain(self) -> list[Any]:
        """Everything queued right now (queue mode)."""
        out = []
        if self._queue is not None:
            while True:
                try:
                    out.append(self._queue.get_nowait())
                except queue.Empty:
                    break
        return out

    def close(self) -> None:
        try:
            self._sub.undeclare()
        except zenoh.ZError:
            pass


class Bus:
    """One Zenoh session plus the stream registry, the vehicle id and the run clock."""

    def __init__(self, session: zenoh.Session, vehicle: str, clock: Clock | None = None) -> None:
        self.session = session
        self.vehicle = vehicle
        self.clock: Clock = clock or WallClock()
        self._entities: list[Publisher | Subscription] = []
        self._lock = threading.Lock()

    @classmethod
    def open(cls, config: OasisConfig, clock: Clock | None = None, *, zenoh_cfg: ZenohConfig | None = None) -> Bus:
        """Open a session from the config (or an explicit ``[zenoh]`` section)."""
        return cls(open_session(zenoh_cfg or config.zenoh), config.vehicle.id, clock)

    def key(self, name: str, **params: str) -> str:
        return stream(name).key(self.vehicle, **params)

    def publisher(self, name: str, *, lossless: bool = False, **params: str) -> Publisher:
        """A publisher with the stream's congestion control, priority and express flag (streams.py).

        ``lossless`` makes it BLOCK instead: for a consumer that must see every message and
        no topside on the path (a max-speed replay into a recorder, a benchmark).
        """
        spec = stream(name)
        pub = Publisher(self, spec, spec.key(self.vehicle, **params), lossless=lossless)
        with self._lock:
            self._entities.append(pub)
        return pub

    def subscribe(
        self,
        name: str,
        callback: Callable[[Any], None] | None = None,
        *,
        decode: bool = True,
        queue_size: int = 64,
        **params: str,
    ) -> Subscription:
        """Subscribe to one stream. ``callback(msg)`` runs on Zenoh's thread: keep it short.

        Without a callback the subscription is a bounded queue (oldest dropped, counted).
        For parameterised streams pass the parameter (``component="*"`` for all).
        """
        spec = stream(name)
        sub = Subscription(
            self,
            spec,
            spec.key(self.vehicle, **params),
            callback,
            decode=decode,
            queue_size=queue_size,
            with_stream=False,
        )
        with self._lock:
            self._entities.append(sub)
        return sub

    def subscribe_all(
        self, callback: Callable[[Stream, str, Any], None] | None = None, *, decode: bool = True, queue_size: int = 1024
    ) -> Subscription:
        """Every registered stream of this vehicle: ``callback(stream, concrete_name, msg_or_bytes)``."""
        sub = Subscription(
            self,
            None,
            f"{KEY_ROOT}/{self.vehicle}/**",
            callback,
            decode=decode,
            queue_size=queue_size,
            with_stream=True,
        )
        with self._lock:
            self._entities.append(sub)
        return sub

    def close(self) -> None:
        """Undeclare everything and close the session (required for a clean interpreter exit)."""
        with self._lock:
            entities, self._entities = self._entities, []
        for e in entities:
            e.close()
        if not self.session.is_closed():
            self.session.close()

    def __enter__(self) -> Bus:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
