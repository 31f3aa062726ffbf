"""Decode speed of the Oculus path on the real liboculus capture (medians and p95, no assertions).

    python -m onboard.harness.bench.oculus [--data ../shared/data] [--repeat 300]

Shaped as an ``oasis bench`` module (HELP, add_arguments, run).
"""

from __future__ import annotations

import argparse
import statistics
import time
from collections.abc import Callable
from pathlib import Path

# The benchmarked code is imported inside run(): `oasis bench --help` imports every benchmark module
# (start-up time).

HELP = "Oculus framing/decoding speed on the real capture: median and p95 microseconds per ping"
DEFAULT_DATA = Path(__file__).resolve().parents[3].parent / "shared" / "data"


def _time(fn: Callable[[], object], repeat: int) -> tuple[float, float]:
    ts = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t0)
    ts.sort()
    return statistics.median(ts) * 1e6, ts[int(0.95 * (len(ts) - 1))] * 1e6


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--data", type=Path, default=DEFAULT_DATA, help="the shared data folder")
    p.add_argument("--repeat", type=int, default=300)


def run(args: argparse.Namespace) -> int:
    from drivers.oculus import protocol as P
    from onboard.bus import types as msgs

    raw = (args.data / "oculus_liboculus_raw" / "three_pings_8bit.raw").read_bytes()
    messages = [f.data for f in P.OculusFramer().feed(raw)]
    ping = P.decode_simple_ping(messages[0])
    bus_msg = P.to_sonar_ping(ping, 0, "M1200d")

    def frame_in_chunks() -> None:
        fr = P.OculusFramer()
        for i in range(0, len(raw), 65536):
            fr.feed(raw[i : i + 65536])

    rows = [
        ("frame (64 KiB chunks), per ping", lambda: frame_in_chunks(), 3),
        ("decode_simple_ping", lambda: P.decode_simple_ping(messages[0]), 1),
        ("to_sonar_ping", lambda: P.to_sonar_ping(ping, 0, "M1200d"), 1),
        ("CDR encode SonarPing", lambda: msgs.encode(bus_msg), 1),
    ]
    print(f"Oculus, {len(messages)} pings of {len(messages[0])} bytes (256 beams x 703 ranges, 8-bit)")
    for name, fn, per in rows:
        med, p95 = _time(fn, args.repeat)
        print(f"  {name:34s} median {med / per:8.1f} us   p95 {p95 / per:8.1f} us")
    return 0


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=HELP)
    add_arguments(parser)
    raise SystemExit(run(parser.parse_args()))
