"""Back-pressure: how a stalled subscriber delays ``nav/corrected`` to another one (medians, no assertions).

    oasis bench backpressure [--stall 10] [--frame-kb 250] [--results]

Topology of the onboard stack on 127.0.0.1: a router (the supervisor's), the vehicle publisher and the
autopilot output as its clients, and a "topside" client subscribed to every stream whose callback
stops reading for ``--stall`` seconds while camera frames keep coming at 30 Hz. Run twice: with the
registry's congestion control (streams.py: DROP everywhere, frames at DATA_LOW) and with every
publisher forced to BLOCK (what OASIS did before). Prints the delay of ``nav/corrected`` at the
output (sent at 15 Hz, stamped with the send time) during the stall, and the longest ``put()``.
"""

from __future__ import annotations

import argparse
import os
import statistics
import threading
import time
from pathlib import Path

import numpy as np

from onboard.bus import Bus
from onboard.bus import types as msgs
from onboard.bus.session import free_tcp_port, loopback, open_session

# The modules a benchmark measures are imported inside the functions that run it: `oasis` builds every
# benchmark's parser at start-up (onboard/cli/bench_cmd.py), and importing the stack here would add seconds
# to every command.

HELP = "nav/corrected delay to the output while a topside subscriber stalls: registry DROP vs all BLOCK"


def _odometry() -> object:
    return msgs.Odometry(
        header=msgs.header(0, "world"),
        child_frame_id="body",
        pose=msgs.PoseWithCovariance(
            pose=msgs.Pose(position=msgs.point((0.0, 0.0, 0.0)), orientation=msgs.quaternion((1, 0, 0, 0))),
            covariance=msgs.f64(np.eye(6).ravel()),
        ),
        twist=msgs.TwistWithCovariance(
            twist=msgs.Twist(linear=msgs.vector3((0, 0, 0)), angular=msgs.vector3((0, 0, 0))),
            covariance=msgs.f64(np.eye(6).ravel()),
        ),
    )


def measure(*, block: bool, stall_s: float, frame_bytes: int) -> dict[str, float]:
    """One run; delays in seconds of the nav/corrected samples that arrived during the stall."""
    port = free_tcp_port()
    router = Bus(open_session(loopback(port, mode="router")), "rov")
    clients = [Bus(open_session(loopback(mode="client", connect_ports=[port])), "rov") for _ in range(3)]
    vehicle, output, topside = clients
    release, stalled = threading.Event(), threading.Event()
    arrivals: list[tuple[float, float]] = []
    lock = threading.Lock()

    def on_nav(msg: object) -> None:
        now = time.monotonic()
        with lock:
            arrivals.append((now, now - float(msg.pose.pose.position.x)))  # type: ignore[attr-defined]

    def on_any(*_: object) -> None:
        if not release.is_set():
            stalled.set()
            release.wait(stall_s + 30)

    try:
        output.subscribe("nav/corrected", on_nav)
        topside.subscribe_all(on_any, decode=False)
        nav = vehicle.publisher("nav/corrected", lossless=block)
        image = vehicle.publisher("camera/image", lossless=block)
        frame = msgs.CompressedImage(
            header=msgs.header(0, "camera"),
            format="jpeg",
            data=msgs.u8(np.random.default_rng(0).integers(0, 255, frame_bytes, dtype=np.uint8)),
        )
        odom = _odometry()
        puts: list[float] = []

        def send_nav() -> None:
            odom.pose.pose.position.x = time.monotonic()  # type: ignore[attr-defined]
            t0 = time.monotonic()
            nav.put(odom)
            puts.append(time.monotonic() - t0)

        deadline = time.monotonic() + 30
        while not stalled.is_set() and time.monotonic() < deadline:
            send_nav()
            image.put(frame)
            time.sleep(0.02)
        start = time.monotonic()
        sent = i = 0
        while time.monotonic() - start < stall_s:
            image.put(frame)
            if i % 2 == 0:
                send_nav()
                sent += 1
            i += 1
            time.sleep(1 / 30)
        end = time.monotonic()
        release.set()
        with lock:
            during = sorted(d for at, d in arrivals if start + 0.5 <= at <= end)
        q = statistics.quantiles(during, n=100, method="inclusive") if len(during) >= 2 else [float("nan")] * 99
        return {
            "sent": float(sent),
            "received": float(len(during)),
            "median_s": statistics.median(during) if during else float("nan"),
            "p99_s": q[98],
            "max_s": during[-1] if during else float("nan"),
            "max_put_s": max(puts) if puts else 0.0,
        }
    finally:
        release.set()
        for b in (*reversed(clients), router):
            b.close()


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--stall", type=float, default=10.0, metavar="S", help="how long the topside stops reading (10 s)")
    p.add_argument("--frame-kb", type=int, default=250, metavar="KB", help="camera frame size (250 kB: a 1080p JPEG)")
    p.add_argument(
        "--results", action="store_true", help="also write the table to docs/RESULTS.md (section backpressure)"
    )


def run(args: argparse.Namespace) -> int:
    rows = []
    for label, block in (("registry (DROP)", False), ("all BLOCK", True)):
        r = measure(block=block, stall_s=args.stall, frame_bytes=args.frame_kb * 1000)
        rows.append(
            f"| {label} | {r['received']:.0f} / {r['sent']:.0f} | {r['median_s'] * 1e3:.1f} | "
            f"{r['p99_s'] * 1e3:.1f} | {r['max_s'] * 1e3:.1f} | {r['max_put_s'] * 1e3:.1f} |"
        )
    load = "load average {:.1f} / {:.1f} / {:.1f} on {} CPUs".format(*os.getloadavg(), os.cpu_count() or 0)
    text = "\n".join(
        [
            f"`oasis bench backpressure --stall {args.stall:g} --frame-kb {args.frame_kb}` ({load}): a topside subscriber "
            f"stops reading for {args.stall:g} s while {args.frame_kb} kB frames go out at 30 Hz; nav/corrected at 15 Hz "
            "to the output:",
            "",
            "| congestion control | nav/corrected received during the stall | median delay ms | p99 ms | max ms | longest put() ms |",
            "|---|---:|---:|---:|---:|---:|",
            *rows,
        ]
    )
    print(text)
    if args.results:
        from onboard.harness.eval.results_doc import write_section

        write_section(Path("docs/RESULTS.md"), "backpressure", text + "\n")
    return 0
