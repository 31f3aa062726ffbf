"""How far the odometry EKF drifts on a simulated dive: nav streams only, no camera or sonar rendering.

``odometry_drift(load_scenario("run3"))`` generates the navigation streams of the scenario in memory
(:func:`onboard.harness.sim.offline.nav_generators`: IMU, attitude, pressure, DVL or fixes, the same messages
an offline recording carries), runs :class:`onboard.nav.ekf.EkfComponent` over them in a
:class:`onboard.runtime.LockstepPipeline` with the scenario's own OASIS config
(:meth:`Scenario.oasis_config`), and compares ``nav/odometry`` with the true trajectory:

* APE: translation RMSE after SE(3) Umeyama alignment (what the paper reports as odometry APE), m;
* drift: horizontal error at the end after aligning the first pose (position and attitude; no
  alignment with absolute fixes, whose frame is the world's), m, the EKF's own horizontal 1-sigma
  there and the normalised squared error ``e^T C^-1 e`` of that end error under the EKF's horizontal
  covariance (chi-square with 2 degrees of freedom when the covariance is honest: mean 2, 99.9 %
  below 13.8).

Command line (prints one row per scenario)::

    python -m onboard.harness.eval.navdrift run1 run2 run3 run4 [--set attitude.magnetic_disturbance_deg=0]

Frames and units: world NED, metres, seconds.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from collections.abc import Iterator
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from onboard.config import OasisConfig
from onboard.frames import rot_from_quat
from onboard.harness.sim.offline import _Events, nav_generators
from onboard.harness.sim.scenario import Scenario, load_scenario
from onboard.harness.sim.trajectory import Trajectory
from onboard.harness.sim.world import World
from onboard.harness.synthetic.mapping import ape_rmse
from onboard.nav.ekf import EkfComponent
from onboard.runtime import LockstepPipeline


@dataclass
class DriftResult:
    """Odometry-only accuracy of one simulated dive (metres unless stated)."""

    scenario: str
    duration_s: float
    path_length_m: float  # horizontal distance travelled (truth)
    ape_m: float  # translation RMSE after SE(3) Umeyama alignment
    end_error_m: float  # horizontal error at the end, first poses aligned
    max_error_m: float  # largest horizontal error, first poses aligned
    end_sigma_m: float  # EKF horizontal 1-sigma (larger axis) at the end
    end_nees: float  # e^T C^-1 e of the end error under the EKF's horizontal covariance (chi-square, 2 dof)
    odometry_count: int


def nav_messages(
    sc: Scenario, traj: Trajectory | None = None, world: World | None = None
) -> Iterator[tuple[str, int, Any]]:
    """The scenario's navigation messages as ``(stream, stamp_ns, msg)`` in stamp order (LockstepPipeline input)."""
    traj = traj or Trajectory(sc)
    world = world or World(sc)
    start_ns = int(round(sc.start_time_s * 1e9))
    events = _Events()
    for prio, g in enumerate(
        nav_generators(sc, traj, world, sc.run_duration_s(), lambda t: start_ns + int(round(t * 1e9)))
    ):
        events.add(g, prio)
    for stamp, stream, msg in events:
        yield stream, stamp, msg


def odometry_drift(sc: Scenario, config: OasisConfig | None = None) -> DriftResult:
    """Run the odometry EKF over the scenario's nav streams and measure it against the truth (see the module doc).

    ``config`` replaces ``sc.oasis_config()`` (to try EKF settings against the same dive).
    """
    traj = Trajectory(sc)
    ekf = EkfComponent(config if config is not None else sc.oasis_config())
    stamps: list[int] = []
    pos: list[tuple[float, float, float]] = []
    first_q: list[float] = []
    last_cov: list[float] = []

    def tap(stream: str, stamp: int, msg: Any) -> None:
        if stream == "nav/odometry":
            p = msg.pose.pose.position
            stamps.append(stamp)
            pos.append((p.x, p.y, p.z))
            if not first_q:
                q = msg.pose.pose.orientation
                first_q[:] = [q.w, q.x, q.y, q.z]
            last_cov[:] = list(msg.pose.covariance)

    pipe = LockstepPipeline([ekf], tick_hz=0)
    pipe.taps.append(tap)
    pipe.run(nav_messages(sc, traj))
    if len(pos) < 3:
        raise RuntimeError(f"scenario {sc.name}: the EKF published {len(pos)} odometry messages; nothing to measure")
    failed = {n: h.last_error for n, h in pipe.health.items() if h.failed}
    if failed:
        raise RuntimeError(f"scenario {sc.name}: EKF failures {failed}")
    est = np.asarray(pos)
    t_s = (np.asarray(stamps, dtype=np.int64) - int(round(sc.start_time_s * 1e9))) * 1e-9
    truth, _rpy = traj.pose(t_s)
    if ekf.absolute:  # fixes put the odometry in the world frame: compare as it is
        R0, origin_aligned = np.eye(3), est
    else:  # align the first poses (origin alignment)
        R0 = traj.state(t_s[:1]).R[0] @ rot_from_quat(np.asarray(first_q)).T
        origin_aligned = (est - est[0]) @ R0.T + truth[0]
    err = (origin_aligned - truth)[:, :2]
    horiz = np.linalg.norm(err, axis=1)
    # the covariance is in the EKF's world frame: the end error rotated back into it
    e_end = (R0.T @ np.append(err[-1], 0.0))[:2]
    cov = np.asarray(last_cov, dtype=float).reshape(6, 6)[:2, :2]
    path = float(np.sum(np.linalg.norm(np.diff(truth[:, :2], axis=0), axis=1)))
    return DriftResult(
        sc.name,
        float(t_s[-1] - t_s[0]),
        path,
        ape_rmse(est, truth),
        float(horiz[-1]),
        float(horiz.max()),
        float(math.sqrt(max(np.linalg.eigvalsh(cov)))),
        float(e_end @ np.linalg.solve(cov, e_end)),
        len(pos),
    )


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m onboard.harness.eval.navdrift", description=__doc__.split("\n\n")[0])
    p.add_argument(
        "scenarios", nargs="*", default=["run1", "run2", "run3", "run4"], help="built-in names or TOML files"
    )
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="scenario override (repeatable)")
    p.add_argument("--json", action="store_true", help="print JSON rows instead of a table")
    args = p.parse_args(argv)
    if not args.json:
        print(
            f"{'scenario':10s} {'dive_s':>7s} {'path_m':>7s} {'APE_m':>7s} {'end_err_m':>9s} {'max_err_m':>9s} "
            f"{'ekf_sigma_m':>11s} {'end_nees':>8s}"
        )
    for name in args.scenarios:
        r = odometry_drift(load_scenario(name, args.set))
        if args.json:
            print(json.dumps(asdict(r)))
        else:
            print(
                f"{r.scenario:10s} {r.duration_s:7.0f} {r.path_length_m:7.1f} {r.ape_m:7.3f} {r.end_error_m:9.3f} "
                f"{r.max_error_m:9.3f} {r.end_sigma_m:11.3f} {r.end_nees:8.1f}"
            )
        sys.stdout.flush()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
