"""``oasis bench record``: recorder throughput and replay / lockstep replay rates over real Zenoh.

1. record: ``--pings`` 180 kB sonar pings and 10 IMU messages per ping published as fast as
   Zenoh takes them on 127.0.0.1; recorded messages/s and MB/s, dropped count.
2. replay at ``--rate 0`` of that recording to a subscriber: messages/s.
3. lockstep replay of ``--imu`` IMU messages to 1 and 2 lockstep BusNodes that do no work:
   messages/s and the wall time of each barrier (median, p95).
Never asserts anything.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np

# The benchmarked code is imported inside run(): `oasis bench --help` imports every benchmark module
# (start-up time).

HELP = "record/replay: recorder MB/s, replay msg/s, lockstep msg/s and per-message cost (median, p95)"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--pings", type=int, default=100, help="sonar pings recorded")
    p.add_argument("--imu", type=int, default=1000, help="IMU messages replayed in lockstep")


def _buses():
    from onboard.bus import Bus
    from onboard.bus.session import loopback
    from onboard.config import OasisConfig

    a_cfg = loopback()
    port = int(a_cfg.listen[0].rsplit(":", 1)[1])
    return Bus.open(OasisConfig(), zenoh_cfg=a_cfg), Bus.open(OasisConfig(), zenoh_cfg=loopback(connect_ports=[port]))


def _imu(t: int):
    from onboard.bus import types as msgs

    z9 = msgs.f64(np.zeros(9))
    return msgs.Imu(
        header=msgs.header(t, "body"),
        orientation=msgs.quaternion((1, 0, 0, 0)),
        orientation_covariance=z9,
        angular_velocity=msgs.vector3((0, 0, 0)),
        angular_velocity_covariance=z9,
        linear_acceleration=msgs.vector3((0, 0, -9.8)),
        linear_acceleration_covariance=z9,
    )


class _Sink:
    inputs = ("autopilot/imu",)

    def __init__(self, name: str) -> None:
        self.name = name
        self.n = 0

    def handle(self, stream: str, msg: object) -> list:
        self.n += 1
        return []


def run(args: argparse.Namespace) -> int:
    from onboard.bus.lockstep import LockstepCoordinator
    from drivers.record.recorder import Recorder
    from drivers.record.replayer import Replayer
    from onboard.bus import types as msgs
    from onboard.bus.recording import RecordingWriter
    from onboard.clock import ManualClock
    from onboard.runtime import BusNode

    t0 = 1_700_000_000 * 10**9
    tmp = Path(tempfile.mkdtemp(prefix="oasis-bench-record-"))
    rng = np.random.default_rng(0)
    a, b = _buses()
    try:
        # 1. record
        path = tmp / "bench.mcap"
        rec = Recorder(a, path).start()
        # Max-speed publishing into the recorder: BLOCK, so that the count measures the recorder, not DROP.
        pub_p, pub_i = b.publisher("sonar/ping", lossless=True), b.publisher("autopilot/imu", lossless=True)
        while "autopilot/imu" not in rec.stats:
            pub_i.put(_imu(t0))
            time.sleep(0.05)
        image = msgs.u8(rng.integers(0, 255, 700 * 256, dtype=np.uint8))
        ping = msgs.SonarPing(
            header=msgs.header(t0, "sonar"),
            device_model="M750d",
            device_id=1,
            ping_id=0,
            master_mode=1,
            frequency_hz=750e3,
            speed_of_sound_mps=1500.0,
            range_m=10.0,
            range_resolution_m=0.014,
            gain_percent=50.0,
            horizontal_aperture_rad=2.2,
            vertical_aperture_rad=0.35,
            n_ranges=700,
            n_beams=256,
            bearings_rad=msgs.f32(np.linspace(-1, 1, 256)),
            bytes_per_sample=1,
            image=image,
            row_gains=msgs.f32([]),
        )
        raw_ping = msgs.encode(ping)
        raw_imu = msgs.encode(_imu(t0))
        base = rec.written + rec._queue.qsize()
        total = args.pings * 11
        start = time.perf_counter()
        for _ in range(args.pings):
            pub_p.put_raw(raw_ping)
            for _ in range(10):
                pub_i.put_raw(raw_imu)
        while sum(s.count for s in rec.stats.values()) < base + total and time.perf_counter() - start < 60:
            time.sleep(0.01)
        rec.stop()
        dt = time.perf_counter() - start
        mb = args.pings * (len(raw_ping) + 10 * len(raw_imu)) / 1e6
        print(
            f"record: {total} messages ({mb:.1f} MB) in {dt:.2f} s = {total / dt:,.0f} msg/s, {mb / dt:.1f} MB/s, "
            f"dropped {rec.dropped}; file {path.stat().st_size / 1e6:.1f} MB (zstd)"
        )

        # 2. replay as fast as possible
        got = [0]
        b.subscribe_all(lambda s, n, p: got.__setitem__(0, got[0] + 1), decode=False)
        rp = Replayer(a, path, rate=0.0, warmup_s=0.5)
        st = rp.run()
        rp.close()
        print(
            f"replay --rate 0: {st.total} messages in {st.wall_s:.2f} s = {st.total / max(st.wall_s, 1e-9):,.0f} msg/s"
        )

        # 3. lockstep
        lpath = tmp / "imu.mcap"
        with RecordingWriter(lpath) as w:
            for i in range(args.imu):
                w.write("autopilot/imu", _imu(t0 + i * 10_000_000))
        for n_nodes in (1, 2):
            b.clock = ManualClock()
            comps = [_Sink(f"sink{i}") for i in range(n_nodes)]
            nodes = [BusNode(b, c, queue_size=4, lockstep=True).start() for c in comps]
            coord = LockstepCoordinator(a)
            coord.wait_for_nodes([c.name for c in comps], timeout_s=10)
            time.sleep(0.3)
            coord.begin()
            per: list[float] = []
            rp = Replayer(a, lpath, rate=0.0, lockstep=coord, warmup_s=0.3)
            orig = coord.wait_quiescent

            def timed() -> bool:
                t = time.perf_counter()
                ok = orig()  # noqa: B023 (called within this iteration)
                per.append(time.perf_counter() - t)  # noqa: B023
                return ok

            coord.wait_quiescent = timed  # type: ignore[method-assign]
            st = rp.run()
            rp.close()
            for n in nodes:
                n.stop()
            coord.close()
            handled = [c.n for c in comps]
            waits = np.array(per) * 1e3
            print(
                f"lockstep, {n_nodes} node(s): {st.total} messages in {st.wall_s:.2f} s = "
                f"{st.total / max(st.wall_s, 1e-9):,.0f} msg/s; wait per barrier median {np.median(waits):.3f} ms "
                f"p95 {np.percentile(waits, 95):.3f} ms; handled {handled}, timeouts {st.lockstep_timeouts}"
            )
    finally:
        b.close()
        a.close()
    return 0
