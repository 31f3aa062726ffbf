"""kill -9 mid-dive, live: the supervisor's EKF worker (and mapper), then the whole stack; they resume.

A synthetic dive (onboard/harness/synthetic/nav.py) is published in real time on a Zenoh router hosted
by the test (``run.bus = external``: the supervisor and its workers are clients of it, so the feed and
the observer outlive a killed stack). After each kill the new EKF worker resumes its checkpoint: its
first nav/odometry is where the vehicle is, not at the dive origin, stamped on the same time line.

CI runs the EKF alone (~35 s). ``OASIS_LONG_RESTART_TEST=1`` adds the mapper to the stack and kills its worker
too (~80 s on 2 loaded cores); the mapper's resume itself is tested in lockstep (tests/onboard/mapping/
test_mapper_restart.py).
"""

from __future__ import annotations

import dataclasses
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from onboard.bus import Bus
from onboard.bus import types as msgs
from onboard.bus.session import free_tcp_port
from onboard.clock import WallClock
from onboard.config import OasisConfig, ZenohConfig
from onboard.harness.synthetic.nav import simulate
from tests.onboard.supervisor.test_supervisor import alive, wait_for

pytestmark = pytest.mark.slow(seconds=50)
NS = 1_000_000_000


def ekf_workers(supervisor_pid: int, unit: bytes = b"ekf") -> list[int]:
    """Pids of the `oasis run --only UNIT` children of a supervisor."""
    out = []
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            argv = (d / "cmdline").read_bytes().split(b"\0")
            ppid = int((d / "stat").read_text().rsplit(")", 1)[1].split()[1])
        except (OSError, ValueError, IndexError):
            continue
        if ppid == supervisor_pid and b"--only" in argv and unit in argv and alive(int(d.name)):
            out.append(int(d.name))
    return out


class Feed:
    """Publishes the dive's sensor messages in real time, restamped on the run clock (t0 = start)."""

    STREAMS = ("autopilot/imu", "autopilot/attitude", "autopilot/pressure", "dvl/velocity")

    def __init__(self, bus: Bus, dive) -> None:
        self.bus, self.dive = bus, dive
        self.pubs = {s: bus.publisher(s) for s in self.STREAMS}
        self.clock = WallClock()
        self.t0_ns = self.clock.now_ns()
        self.first_stamp = dive.messages[0][1]
        self._stop = threading.Event()
        self._t = threading.Thread(target=self._run, daemon=True)

    def truth_at(self, run_stamp_ns: int) -> np.ndarray:
        return self.dive.truth_at(run_stamp_ns - self.t0_ns + self.first_stamp)[0]

    def _run(self) -> None:
        for stream, stamp, msg in self.dive.messages:
            if self._stop.is_set() or stream not in self.pubs:
                continue
            due = self.t0_ns + (stamp - self.first_stamp)
            while self.clock.now_ns() < due:
                if self._stop.wait(min(0.02, max(0.0, (due - self.clock.now_ns()) / 1e9))):
                    return
            self.pubs[stream].put(dataclasses.replace(msg, header=msgs.header(due, msg.header.frame_id)))

    def start(self) -> Feed:
        self._t.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        self._t.join(5.0)


LONG = os.environ.get("OASIS_LONG_RESTART_TEST", "") not in ("", "0")


def _stack(port: int, state_dir: Path, project_root: Path) -> subprocess.Popen:
    components = '["ekf", "mapper"]' if LONG else '["ekf"]'
    sets = [
        "run.drivers=[]",
        f"run.components={components}",
        "run.bus=external",
        "run.health_timeout_s=3.0",
        "run.restart_backoff_s=0.2",
        "run.stop_timeout_s=2.0",
        f'run.state_dir="{state_dir}"',
        "run.checkpoint_interval_s=0.5",
        "run.resume_max_age_s=120",
        "zenoh.mode=client",
        f'zenoh.connect=["tcp/127.0.0.1:{port}"]',
        "zenoh.listen=[]",
        "zenoh.shared_memory=false",
        "zenoh.multicast_scouting=false",
    ]
    env = dict(os.environ)
    for key in ("OASIS_CONFIG", "OASIS_DIVE_ID", "OASIS_EPOCH_OFFSET_NS", "OASIS_NEW_DIVE"):
        env.pop(key, None)
    argv = [sys.executable, "-m", "onboard.cli.main", "run"] + [a for s in sets for a in ("--set", s)]
    return subprocess.Popen(
        argv, cwd=project_root, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True
    )


def test_kill_9_of_the_ekf_worker_and_of_the_whole_stack_resume_mid_dive(tmp_path, project_root) -> None:
    port = free_tcp_port()
    hub = Bus.open(
        OasisConfig(),
        zenoh_cfg=ZenohConfig(
            mode="router",
            listen=[f"tcp/127.0.0.1:{port}"],
            connect=[],
            multicast_scouting=False,
            gossip_scouting=False,
            shared_memory=False,
        ),
    )
    odo: list[tuple[float, int, np.ndarray, np.ndarray]] = []  # (arrival monotonic, stamp, position, xy covariance)
    health: dict[str, str] = {}
    hub.subscribe(
        "nav/odometry",
        lambda m: odo.append(
            (
                time.monotonic(),
                msgs.stamp_ns(m),
                np.array([m.pose.pose.position.x, m.pose.pose.position.y, m.pose.pose.position.z]),
                np.asarray(m.pose.covariance, dtype=float).reshape(6, 6)[:2, :2],
            )
        ),
    )
    hub.subscribe("health/{component}", lambda m: health.__setitem__(str(m.component), str(m.status)), component="*")
    feed = Feed(hub, simulate(200.0, seed=5)).start()  # long enough for slow restarts on a loaded machine
    stacks: list[subprocess.Popen] = []
    try:
        stacks.append(_stack(port, tmp_path / "state", project_root))
        wait_for(lambda: len(odo) > 20 and np.linalg.norm(odo[-1][2][:2] - odo[0][2][:2]) > 2.0, 180, "the EKF moving")
        ckpt = tmp_path / "state" / "ekf.ckpt.npz"
        wait_for(lambda: ckpt.exists(), 60, "an EKF checkpoint")

        def resumed_after(kill_time: float) -> tuple[int, np.ndarray, np.ndarray]:
            first = wait_for(lambda: next((o for o in odo if o[0] > kill_time + 0.05), None), 180, "odometry again")
            return first[1], first[2], first[3]

        def check(stamp: int, pos: np.ndarray, cov: np.ndarray, last_stamp: int) -> None:
            before = [o for o in odo if o[1] <= last_stamp][-1]
            err_before = before[2][:2] - feed.truth_at(before[1])[:2]  # the EKF's own drift until the kill
            truth = feed.truth_at(stamp)
            err = pos[:2] - truth[:2]
            added = err - err_before  # what the restart added
            nees = float(added @ np.linalg.solve(cov, added))
            print(
                f"resumed {(stamp - last_stamp) / 1e9:.1f} s after the last output: error {np.linalg.norm(err):.2f} m "
                f"(before the kill {np.linalg.norm(err_before):.2f} m; added {np.linalg.norm(added):.2f} m, "
                f"{nees:.1f} in its own covariance), {np.linalg.norm(truth[:2]):.1f} m from the origin"
            )
            assert stamp > last_stamp  # one time line, going on
            assert np.linalg.norm(truth[:2]) > 3.0  # far from the dive origin ...
            # ... and so is the estimate: a restart at the origin would put it near 0; its own drift (compared
            # with the covariance below) may leave it somewhat nearer than the truth
            assert np.linalg.norm(pos[:2]) > 0.5 * np.linalg.norm(truth[:2]), (pos, truth)
            # what the restart added is inside the estimate's own covariance (chi2(2) 99.9 %): however long the
            # restart took on a loaded machine, the EKF coasted the gap and its covariance grew with it
            assert nees < 13.8, (pos, truth, err_before, cov)

        # 1. kill -9 of the EKF worker: the supervisor restarts it, it resumes its checkpoint
        sup = stacks[-1]
        pid = wait_for(lambda: ekf_workers(sup.pid), 60, "the EKF worker")[0]
        last = odo[-1][1]
        killed = time.monotonic()
        os.kill(pid, signal.SIGKILL)
        stamp, pos, cov = resumed_after(killed)
        check(stamp, pos, cov, last)
        wait_for(lambda: "resumed" in health.get("ekf", ""), 60, "health/ekf to say it resumed")

        # 2. kill -9 of the mapper worker: it resumes its keyframes (its health says so)
        def keyframes() -> int:
            text = health.get("mapper", "")
            return int(text.split(" keyframes")[0].split()[-1]) if " keyframes" in text else 0

        if LONG:
            wait_for(
                lambda: keyframes() >= 5 and (tmp_path / "state" / "mapper.ckpt.npz").exists(), 30, "mapper keyframes"
            )
            mapper_pid = wait_for(lambda: ekf_workers(sup.pid, b"mapper"), 20, "the mapper worker")[0]
            before = keyframes()
            os.kill(mapper_pid, signal.SIGKILL)
            health.pop("mapper", None)
            wait_for(lambda: "resumed" in health.get("mapper", ""), 60, "health/mapper to say it resumed")
            assert keyframes() >= before - 3  # at most a checkpoint interval of keyframes lost

        # 3. kill -9 of the whole stack (supervisor first; its worker stops when its parent is gone), started again
        workers = ekf_workers(sup.pid) + ekf_workers(sup.pid, b"mapper")
        last = odo[-1][1]
        os.kill(sup.pid, signal.SIGKILL)
        sup.wait(10)
        wait_for(lambda: not any(alive(p) for p in workers), 60, "the orphaned worker to stop")
        health.pop("ekf", None)
        killed = time.monotonic()
        stacks.append(_stack(port, tmp_path / "state", project_root))
        stamp, pos, cov = resumed_after(killed)
        check(stamp, pos, cov, last)  # coasted over the whole stack's start-up (~10 s on 2 loaded cores)
        wait_for(lambda: "resumed" in health.get("ekf", ""), 60, "health/ekf to say it resumed")
    finally:
        feed.stop()
        for p in stacks:
            if p.poll() is None:
                p.send_signal(signal.SIGTERM)
                try:
                    p.wait(20)
                except subprocess.TimeoutExpired:
                    p.kill()
                    p.wait(5)
        hub.close()
