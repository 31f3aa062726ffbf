"""Lockstep replay over the bus: publish the next message only when every consumer is done.

Live, a slow consumer drops (BusNode queues keep the newest). For an offline evaluation over the
real bus, ``oasis replay --lockstep`` instead waits, before each message, until every BusNode
running with ``lockstep=True`` has handled everything published so far, including what other
nodes published in response (a camera frame -> perception/objects -> fusion -> ...). The
protocol uses admin keys (onboard.bus.streams.ADMIN_KEYS; ``@`` chunks, never matched by
``**`` so recorders do not see them):

``oasis/<v>/@lockstep/node/<node>``  liveliness token: this node takes part.
``oasis/<v>/@lockstep/ack/<node>``   JSON ``{"node", "seq", "inputs": [...], "handled": {stream: n},
                                      "published": {stream: n}}`` -- monotonic counters since the
                                      node started; ``seq`` orders snapshots. Sent when the node's
                                      queue runs empty and whenever probed.
``oasis/<v>/@lockstep/probe``        the replayer asks for an ack now (empty payload).
``oasis/<v>/@lockstep/clock``        replay time, int64 LE ns. Lockstep nodes treat it as an input
                                      (``@clock`` in ``handled``): they set their bus clock when it
                                      is a ManualClock and run ``tick``/health on replay time.

Quiescence, checked by the replayer before each message: for every node n, every input s of n,
``handled_n[s] - base_n[s] >= sent[s] + sum_m (published_m[s] - base_m[s])`` where ``sent`` counts
the replayer's own messages since the start and ``base`` is the snapshot taken when the replay
began (or when the node joined); and ``handled_n[@clock]`` has caught up with the clock
messages. A node bumps ``handled`` only after it published the outputs of that message, so by
causality the check cannot pass while any message is still in flight or being processed.
A node that stays behind for ``timeout_s`` is reported, its deficit forgiven, and the replay
goes on (a lost message must not hang an evaluation forever).
"""

from __future__ import annotations

import json
import logging
import struct
import threading
import time
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import zenoh

from onboard.bus.streams import admin_key

log = logging.getLogger("oasis.lockstep")
CLOCK = "@clock"
_CLOCK = struct.Struct("<q")


def encode_clock(t_ns: int) -> bytes:
    return _CLOCK.pack(int(t_ns))


def decode_clock(payload: bytes) -> int | None:
    return _CLOCK.unpack(payload)[0] if len(payload) == _CLOCK.size else None


# --- node side ---------------------------------------------------------------------------------------


class LockstepAgent:
    """The node side: counters, acks, probe answers, the clock input. Used by ``BusNode(lockstep=True)``."""

    def __init__(self, bus: Any, node: str, inputs: tuple[str, ...], on_clock: Callable[[int], None]) -> None:
        self.bus = bus
        self.node = node
        self.inputs = tuple(inputs)
        self._on_clock = on_clock
        self._lock = threading.Lock()
        self.handled: Counter = Counter()
        self.published: Counter = Counter()
        self._seq = 0
        v = bus.vehicle
        s = bus.session
        self._ack = s.declare_publisher(
            admin_key(v, "lockstep/ack/{node}", node=node),
            congestion_control=zenoh.CongestionControl.BLOCK,
            express=True,
        )
        self._probe = s.declare_subscriber(admin_key(v, "lockstep/probe"), lambda _s: self.send_ack())
        self._clock = s.declare_subscriber(admin_key(v, "lockstep/clock"), self._clock_sample)
        # declared last: a replayer that sees the token can rely on the subscriptions above
        self._token = s.liveliness().declare_token(admin_key(v, "lockstep/node/{node}", node=node))

    def _clock_sample(self, sample: zenoh.Sample) -> None:
        t = decode_clock(sample.payload.to_bytes())
        if t is not None:
            self._on_clock(t)

    def handled_one(self, stream: str, idle: bool) -> None:
        """Call after the message of ``stream`` was handled and its outputs published."""
        with self._lock:
            self.handled[stream] += 1
        if idle:
            self.send_ack()

    def published_one(self, stream: str) -> None:
        with self._lock:
            self.published[stream] += 1

    def snapshot(self) -> dict:
        with self._lock:
            self._seq += 1
            return {
                "node": self.node,
                "seq": self._seq,
                "inputs": list(self.inputs),
                "handled": dict(self.handled),
                "published": dict(self.published),
            }

    def send_ack(self) -> None:
        try:
            self._ack.put(json.dumps(self.snapshot()).encode())
        except zenoh.ZError:  # session closing
            pass

    def close(self) -> None:
        for entity in (self._token, self._probe, self._clock, self._ack):
            try:
                entity.undeclare()
            except zenoh.ZError:
                pass


# --- replayer side -----------------------------------------------------------------------------------


@dataclass
class NodeView:
    name: str
    inputs: tuple[str, ...] = ()
    seq: int = 0
    handled: dict[str, int] = field(default_factory=dict)
    published: dict[str, int] = field(default_factory=dict)
    base_handled: dict[str, int] | None = None
    base_published: dict[str, int] = field(default_factory=dict)
    expected_base: dict[str, int] = field(default_factory=dict)  # expectations at join time
    forgiven: Counter = field(default_factory=Counter)

    def handled_delta(self, s: str) -> int:
        return self.handled.get(s, 0) - (self.base_handled or {}).get(s, 0)

    def published_delta(self, s: str) -> int:
        return self.published.get(s, 0) - self.base_published.get(s, 0)


class LockstepCoordinator:
    """The replayer side of the protocol (see module docstring)."""

    def __init__(self, bus: Any, *, timeout_s: float = 10.0, probe_interval_s: float = 0.05) -> None:
        self.bus = bus
        self.timeout_s = timeout_s
        self.probe_interval_s = probe_interval_s
        self.nodes: dict[str, NodeView] = {}
        self.sent: Counter = Counter()
        self.clock_sent = 0
        self.timeouts = 0
        self.waits = 0
        self._cond = threading.Condition()
        v, s = bus.vehicle, bus.session
        self._probe = s.declare_publisher(admin_key(v, "lockstep/probe"), express=True)
        self._clock = s.declare_publisher(
            admin_key(v, "lockstep/clock"), congestion_control=zenoh.CongestionControl.BLOCK, express=True
        )
        self._acks = s.declare_subscriber(admin_key(v, "lockstep/ack/{node}", node="*"), self._on_ack)
        self._live = s.liveliness().declare_subscriber(
            admin_key(v, "lockstep/node/{node}", node="*"), self._on_token, history=True
        )
        self._started = False

    # Zenoh callbacks ------------------------------------------------------------------------
    def _on_token(self, sample: zenoh.Sample) -> None:
        name = str(sample.key_expr).rsplit("/", 1)[-1]
        with self._cond:
            if sample.kind == zenoh.SampleKind.DELETE:
                if self.nodes.pop(name, None) is not None:
                    log.info("lockstep: node %s left", name)
            elif name not in self.nodes:
                self.nodes[name] = NodeView(name)
                log.info("lockstep: node %s joined", name)
            self._cond.notify_all()

    def _on_ack(self, sample: zenoh.Sample) -> None:
        try:
            ack = json.loads(sample.payload.to_bytes())
            name = str(ack["node"])
            seq = int(ack["seq"])
            handled = {str(k): int(v) for k, v in ack["handled"].items()}
            published = {str(k): int(v) for k, v in ack["published"].items()}
            inputs = tuple(str(x) for x in ack.get("inputs", ()))
        except (ValueError, KeyError, TypeError, AttributeError):
            log.warning("lockstep: malformed ack on %s", sample.key_expr)
            return
        with self._cond:
            n = self.nodes.get(name)
            if n is None or seq <= n.seq:
                return
            n.seq, n.handled, n.published, n.inputs = seq, handled, published, inputs
            if n.base_handled is None and self._started:
                self._set_baseline(n)
            self._cond.notify_all()

    # baseline ---------------------------------------------------------------------------------
    def _expected(self, stream: str) -> int:
        return self.sent.get(stream, 0) + sum(
            m.published_delta(stream) for m in self.nodes.values() if m.base_handled is not None
        )

    def _set_baseline(self, n: NodeView) -> None:
        n.base_handled = dict(n.handled)
        n.base_published = dict(n.published)
        n.expected_base = {s: self._expected(s) for s in n.inputs}
        n.expected_base[CLOCK] = self.clock_sent

    def wait_for_nodes(self, names: list[str] | None = None, count: int = 0, timeout_s: float = 10.0) -> bool:
        """Wait until the named nodes (or at least ``count`` nodes) hold tokens."""
        end = time.monotonic() + timeout_s
        with self._cond:
            while True:
                have = set(self.nodes)
                if (names and set(names) <= have) or (not names and len(have) >= count):
                    return True
                left = end - time.monotonic()
                if left <= 0:
                    return False
                self._cond.wait(min(left, 0.1))

    def begin(self, timeout_s: float = 5.0) -> None:
        """Take every present node's baseline (probing until each has answered)."""
        end = time.monotonic() + timeout_s
        while True:
            with self._cond:
                missing = [n for n in self.nodes.values() if n.seq == 0]
            if not missing or time.monotonic() > end:
                break
            self._probe.put(b"")
            with self._cond:
                self._cond.wait(0.05)
        with self._cond:
            for n in self.nodes.values():
                if n.seq:
                    self._set_baseline(n)
            self._started = True
        if missing:
            log.warning("lockstep: no ack from %s; they join when they answer", ", ".join(n.name for n in missing))

    # replay -------------------------------------------------------------------------------------
    def note_sent(self, stream: str) -> None:
        with self._cond:
            self.sent[stream] += 1

    def publish_clock(self, t_ns: int) -> None:
        with self._cond:
            self.clock_sent += 1
        self._clock.put(encode_clock(t_ns))

    def _behind(self) -> list[tuple[str, str, int, int]]:
        """(node, stream, handled, expected) for every input not caught up (call under the lock)."""
        out = []
        for n in self.nodes.values():
            if n.base_handled is None:
                continue
            for s in n.inputs:
                want = self._expected(s) - n.expected_base.get(s, 0) - n.forgiven[s]
                have = n.handled_delta(s)
                if have < want:
                    out.append((n.name, s, have, want))
            want = self.clock_sent - n.expected_base.get(CLOCK, 0) - n.forgiven[CLOCK]
            have = n.handled_delta(CLOCK)
            if have < want:
                out.append((n.name, CLOCK, have, want))
        return out

    def wait_quiescent(self) -> bool:
        """Block until every lockstep node has handled everything published so far.
        Returns False after a timeout (the deficit is then forgiven and logged)."""
        end = time.monotonic() + self.timeout_s
        next_probe = time.monotonic() + self.probe_interval_s
        with self._cond:
            if not self._behind():
                return True
            self.waits += 1
            while True:
                behind = self._behind()
                if not behind:
                    return True
                now = time.monotonic()
                if now >= end:
                    self.timeouts += 1
                    for name, s, have, want in behind:
                        self.nodes[name].forgiven[s] += want - have
                    log.warning(
                        "lockstep: timed out after %.1f s waiting for %s",
                        self.timeout_s,
                        "; ".join(f"{n} {s} {h}/{w}" for n, s, h, w in behind),
                    )
                    return False
                if now >= next_probe:
                    next_probe = now + self.probe_interval_s
                    self._cond.release()
                    try:
                        self._probe.put(b"")
                    finally:
                        self._cond.acquire()
                self._cond.wait(min(0.01, max(0.0, end - now)))

    def close(self) -> None:
        for e in (self._live, self._acks, self._clock, self._probe):
            try:
                e.undeclare()
            except zenoh.ZError:
                pass


def follow_replay_clock(bus: Any, clock: Any) -> Any:
    """Keep ``clock`` (a ManualClock) on the replay time published by ``oasis replay``.

    For processes that are not lockstep nodes but want recording time (monitors, tools).
    Returns the subscriber; undeclare it (or close the bus) to stop following.
    """

    def on_clock(sample: zenoh.Sample) -> None:
        t = decode_clock(sample.payload.to_bytes())
        if t is not None:
            clock.set(t)

    return bus.session.declare_subscriber(admin_key(bus.vehicle, "lockstep/clock"), on_clock)
