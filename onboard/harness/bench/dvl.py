"""Decode speed of the DVL parsers on real data (medians and p95, no assertions).

    python -m onboard.harness.bench.dvl [--data ../shared/data] [--repeat 2000]

PD0 on the dolfyn Ocean Surveyor capture, A50 on the vendor's example report, PD6 on the
vendor's example block. Shaped as an ``oasis bench`` module (HELP, add_arguments, run).
"""

from __future__ import annotations

import argparse
import json
import statistics
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

# The benchmarked code is imported inside run(): `oasis bench --help` imports every benchmark module
# (start-up time).

HELP = "DVL parser speed (PD0 real capture, A50 JSON, PD6): median and p95 microseconds per message"
DEFAULT_DATA = Path(__file__).resolve().parents[3].parent / "shared" / "data"

A50_VELOCITY = {
    "time": 106.39,
    "vx": -3.7e-05,
    "vy": 5.7e-05,
    "vz": 2.5e-05,
    "fom": 0.00016,
    "covariance": [[2.4e-08, -3.4e-09, -1.7e-09], [-3.4e-09, 1.5e-08, 4.0e-10], [-1.7e-09, 4.0e-10, 1.6e-09]],
    "altitude": 0.495,
    "transducers": [
        {"id": i, "velocity": 1e-4, "distance": 0.55, "rssi": -30.5, "nsd": -88.7, "beam_valid": True} for i in range(4)
    ],
    "velocity_valid": True,
    "status": 0,
    "tracking_mode": "bottom",
    "format": "json_v3.2",
    "type": "velocity",
    "time_of_validity": 1638191471563017,
    "time_of_transmission": 1638191471752336,
}
PD6_BLOCK = (
    b":SA, +0.00, +0.00,  0.00\r\n:TS,22020812061800, 0.0, +0.0,   0.0,1475.0,  0\r\n"
    b":BI,  +123,  -420, +2000,    +0,A\r\n:BS,  -420,  +123, +2000,A\r\n"
    b":BD,       +0.00,       +0.00,       +0.00,   5.32,  0.00\r\n"
)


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
    p.add_argument("--repeat", type=int, default=2000)


def run(args: argparse.Namespace) -> int:
    from drivers.dvl import a50, pd0, pd6
    from drivers.dvl.velocity import Solution, dvl_velocity_msg

    data = (args.data / "pd0_teledyne_dolfyn" / "vmdas02_os.ENR").read_bytes()
    ensembles = [e for e, _ in pd0.Pd0Framer().feed(data)]
    line = (json.dumps(A50_VELOCITY) + "\n").encode()
    report = a50.parse_line(line)
    assert isinstance(report, a50.VelocityReport)
    sol = Solution(report.velocity, True, report.covariance_matrix(), report.fom, report.altitude_m)
    it = iter(range(10**9))

    def frame_all() -> None:
        pd0.Pd0Framer().feed(data)

    rows = [
        (f"PD0 frame+checksum, {len(ensembles)} ens.", frame_all, len(ensembles), max(5, args.repeat // 200)),
        (
            "PD0 parse_ensemble (1928 B, 80 cells)",
            lambda: pd0.parse_ensemble(ensembles[next(it) % 690]),
            1,
            args.repeat,
        ),
        (
            "PD0 parse + bottom_track_solution",
            lambda: pd0.bottom_track_solution(pd0.parse_ensemble(ensembles[0])),
            1,
            args.repeat,
        ),
        ("A50 parse_line (velocity report)", lambda: a50.parse_line(line), 1, args.repeat),
        ("A50 stream feed (velocity line)", lambda: a50.A50Stream().feed(line), 1, args.repeat),
        ("PD6 stream feed (5-line block)", lambda: pd6.Pd6Stream().feed(PD6_BLOCK), 1, args.repeat),
        (
            "DvlVelocity message (rotate + build)",
            lambda: dvl_velocity_msg(sol, 0, "a50", np.eye(3), default_sigma_mps=0.01, lost_sigma_mps=10.0),
            1,
            args.repeat,
        ),
    ]
    print("DVL parsers")
    for name, fn, per, repeat in rows:
        med, p95 = _time(fn, repeat)
        print(f"  {name:40s} median {med / per:8.1f} us   p95 {p95 / per:8.1f} us")
    return 0


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=HELP)
    add_arguments(parser)
    raise SystemExit(run(parser.parse_args()))
