"""``oasis bench mavlink``: MAVLink ingest throughput and time-sync accuracy of the ArduSub link.

1. ingest: the real BlueROV2 tlog (../shared/data/ardusub_tlog/small.tlog) through
   ``ArduSubLink.ingest`` + ``TelemetryPublisher`` (parse, time sync, conversion): messages/s.
2. time sync over UDP on 127.0.0.1 against a pymavlink peer whose boot clock is offset by a
   known amount: the offset error after ``--settle`` seconds and the error of published
   ATTITUDE stamps against the peer's measurement times (median, p95 over ``--runs`` runs).
Never asserts anything.
"""

from __future__ import annotations

import argparse
import socket
import threading
import time
from pathlib import Path

import numpy as np

# The benchmarked code is imported inside run(): `oasis bench --help` imports every benchmark module
# (start-up time).

HELP = "ArduSub link: tlog ingest rate, time-sync offset and stamp error over UDP (median, p95)"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--tlog", default=None, help="tlog to ingest (default ../shared/data/ardusub_tlog/small.tlog)")
    p.add_argument("--runs", type=int, default=5, help="time-sync runs")
    p.add_argument("--settle", type=float, default=2.0, help="seconds of TIMESYNC (10 Hz) before measuring")


def _ingest_rate(path: Path) -> tuple[int, float]:
    from drivers.ardusub import mav as mavmod
    from drivers.ardusub.driver import TelemetryPublisher
    from drivers.ardusub.link import ArduSubLink
    from onboard.clock import ManualClock
    from onboard.config import OasisConfig

    cfg = OasisConfig()
    clock = ManualClock()
    conn = mavmod.mavutil.mavlink_connection(str(path), dialect=mavmod.DIALECT)
    msgs = []
    while True:
        m = conn.recv_msg()
        if m is None:
            break
        msgs.append(m)
    conn.close()
    link = ArduSubLink(cfg.autopilot, clock)
    TelemetryPublisher(cfg, link, lambda n, m: None).attach()
    t0 = time.perf_counter()
    for m in msgs:
        t = int(m._timestamp * 1e9)
        clock.set(t)
        link.ingest(m, t)
    return len(msgs), time.perf_counter() - t0


class _Peer:
    """Minimal ArduSub stand-in: HEARTBEAT, ATTITUDE at 50 Hz on a boot clock, TIMESYNC answers."""

    def __init__(self, port: int, clock: object, boot_s: float = 777.0) -> None:
        from drivers.ardusub import mav as mavmod

        self.ml = mavmod.mavlink
        self.conn = mavmod.mavutil.mavlink_connection(
            f"udpout:127.0.0.1:{port}", source_system=1, source_component=1, dialect=mavmod.DIALECT
        )
        self.conn.port.bind(("127.0.0.1", 0))
        self.clock = clock
        self.offset_ns = clock.now_ns() - int(boot_s * 1e9)  # type: ignore[attr-defined]
        self.sent: list[int] = []
        self._stop = threading.Event()
        self._t = threading.Thread(target=self._loop, daemon=True)
        self._t.start()

    def _loop(self) -> None:
        ml, mav = self.ml, self.conn.mav
        next_hb = next_att = time.monotonic()
        while not self._stop.is_set():
            now = time.monotonic()
            if now >= next_hb:
                next_hb = now + 0.2
                mav.heartbeat_send(ml.MAV_TYPE_SUBMARINE, ml.MAV_AUTOPILOT_ARDUPILOTMEGA, 0, 0, 4)
            if now >= next_att:
                next_att = now + 0.02
                boot_ns = self.clock.now_ns() - self.offset_ns  # type: ignore[attr-defined]
                ms = boot_ns // 1_000_000
                self.sent.append(ms)
                mav.attitude_send(ms, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
            while True:
                m = self.conn.recv_msg()
                if m is None:
                    break
                if m.get_type() == "TIMESYNC" and m.tc1 == 0:
                    mav.timesync_send(self.clock.now_ns() - self.offset_ns, m.ts1)  # type: ignore[attr-defined]
            self.conn.select(0.002)

    def stop(self) -> None:
        self._stop.set()
        self._t.join(2.0)
        self.conn.close()


def _sync_run(settle_s: float) -> tuple[float, float, float]:
    from drivers.ardusub.driver import TelemetryPublisher
    from drivers.ardusub.link import ArduSubLink
    from onboard.bus import types as msgs
    from onboard.clock import WallClock
    from onboard.config import AutopilotConfig, OasisConfig

    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    clock = WallClock()
    link = ArduSubLink(AutopilotConfig(endpoint=f"udpin:127.0.0.1:{port}", timesync_hz=10.0), clock).start()
    peer = _Peer(port, clock)
    stamps: list[int] = []
    TelemetryPublisher(
        OasisConfig(), link, lambda n, m: stamps.append(msgs.stamp_ns(m)) if n == "autopilot/attitude" else None
    ).attach()
    try:
        time.sleep(settle_s)
        stamps.clear()
        time.sleep(1.0)
        off_err_ms = (link.timesync.offset_ns - peer.offset_ns) / 1e6
        measured = np.array(peer.sent[-200:], dtype=np.int64) * 1_000_000 + peer.offset_ns
        errs = [min(abs(st - measured)) / 1e6 for st in stamps] if stamps else [float("nan")]
        rtt = (link.timesync.state().min_rtt_ns or 0) / 1e6
        return off_err_ms, float(np.median(errs)), rtt
    finally:
        peer.stop()
        link.stop()


def run(args: argparse.Namespace) -> int:
    root = Path(__file__).resolve().parents[3]
    path = Path(args.tlog) if args.tlog else root.parent / "shared" / "data" / "ardusub_tlog" / "small.tlog"
    if path.is_file():
        rates = []
        for _ in range(3):
            n, dt = _ingest_rate(path)
            rates.append(n / dt)
        print(
            f"ingest {path.name}: {n} messages, median {np.median(rates):,.0f} msg/s "
            f"({1e6 / np.median(rates):.1f} us per message; parse excluded)"
        )
    else:
        print(f"ingest: {path} not found, skipped")
    offs, stamp_errs, rtts = [], [], []
    for _ in range(args.runs):
        o, e, r = _sync_run(args.settle)
        offs.append(abs(o))
        stamp_errs.append(e)
        rtts.append(r)
    print(
        f"time sync over UDP loopback ({args.runs} runs, {args.settle:.0f} s of 10 Hz TIMESYNC): "
        f"|offset error| median {np.median(offs):.3f} ms p95 {np.percentile(offs, 95):.3f} ms; "
        f"ATTITUDE stamp error median {np.median(stamp_errs):.3f} ms p95 {np.percentile(stamp_errs, 95):.3f} ms; "
        f"fastest round trip median {np.median(rtts):.3f} ms"
    )
    return 0
