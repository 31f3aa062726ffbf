"""The MAVLink defects seen on a real ArduSub 4.7.0-dev, against the simulator's ArduSub emulator over TCP
(real MAVLink 2 bytes): an autopilot reboot with the link down in between.

- the EKF origin (SET_GPS_GLOBAL_ORIGIN) is set again after the reboot;
- reset_counter does not move while sends fail, nor across the reboot (no reset was declared);
- after the reconnect nothing goes out on the old boot's clock, and the message choice stays ODOMETRY;
- ``last_reason`` is cleared once sending resumes; an all-zero SCALED_IMU3 is not counted as a failure.
"""

from __future__ import annotations

import socket
import threading

import numpy as np
import pytest

from drivers.ardusub import mav as mavmod
from drivers.ardusub.driver import TelemetryPublisher
from drivers.ardusub.link import CONNECTED, ArduSubLink
from onboard.autopilot.output import AutopilotOutput
from onboard.clock import WallClock
from onboard.config import OasisConfig
from onboard.mapping.odometry import odometry_msg
from tests.drivers.ardusub.test_link import fast_config, wait_until

sim_runner = pytest.importorskip("onboard.harness.sim.runner", reason="simulator (onboard/harness/sim) not available")
ml = mavmod.mavlink
gtsam = pytest.importorskip("gtsam")


def _free_tcp_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _corrected(stamp_ns: int, x: float):
    cov = np.diag([0.04, 0.04, 0.01, 1e-4, 1e-4, 1e-3])
    return odometry_msg(
        stamp_ns,
        gtsam.Pose3(gtsam.Rot3(), np.array([x, 1.0, 2.0])),
        cov,
        linear=np.array([0.2, 0.0, 0.0]),
        angular=np.zeros(3),
        twist_cov=np.eye(6) * 1e-4,
    )


class Pump:
    """Feeds the output a smooth nav/corrected at 10 Hz and ticks it, on one thread (as BusNode does)."""

    def __init__(self, out: AutopilotOutput, clock: WallClock) -> None:
        self.out, self.clock = out, clock
        self._stop = threading.Event()
        self.errors: list[BaseException] = []
        self._t = threading.Thread(target=self._run, daemon=True)
        self._t0 = clock.now_ns()

    def _run(self) -> None:
        try:
            while not self._stop.wait(0.1):
                now = self.clock.now_ns()
                self.out.handle("nav/corrected", _corrected(now, 0.2 * (now - self._t0) * 1e-9))
                self.out.tick(now)
        except BaseException as exc:  # surfaced by the test
            self.errors.append(exc)

    def start(self) -> Pump:
        self._t.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        self._t.join(5.0)


def test_reboot_resends_the_origin_keeps_reset_counter_and_waits_for_the_new_clock(tmp_path) -> None:
    from onboard.harness.sim.scenario import load_scenario

    port = _free_tcp_port()
    runner = sim_runner.SimulationRunner(
        load_scenario("run1"), sim_runner.Ports(mavlink=f"tcpin:127.0.0.1:{port}"), enable=("mavlink",)
    ).start()
    emu = runner.mavlink
    emu.intervals[ml.MAVLINK_MSG_ID_SCALED_IMU3] = 0.05  # a vehicle without a third IMU: zeros
    cfg = OasisConfig()
    cfg.run.persist = False
    clock = WallClock()
    link = ArduSubLink(fast_config(f"tcp:127.0.0.1:{port}", heartbeat_timeout_s=1.5), clock).start()
    tp = TelemetryPublisher(cfg, link, lambda n, m: None).attach()
    out = AutopilotOutput(cfg, link, clock)
    pump = Pump(out, clock).start()
    try:
        assert wait_until(lambda: emu.count("ODOMETRY") >= 5, 30.0), (out.last_reason, link.state)
        assert wait_until(lambda: emu.origin is not None, 15.0)  # no origin at boot: asked, then set
        first_origins = emu.count("SET_GPS_GLOBAL_ORIGIN")
        r0 = out.reset_counter
        failed_before = link.counters.send_failures

        emu.reboot(down_s=2.5)  # power cycle: link down, clock back to 0
        rebooted_sim_s = emu.clock.now_s()
        assert wait_until(lambda: link.counters.autopilot_reboots >= 1, 20.0)
        n_after = emu.count("ODOMETRY")
        assert wait_until(lambda: emu.count("ODOMETRY") >= n_after + 5, 20.0)
        assert wait_until(lambda: emu.origin is not None, 15.0)  # the origin again, for the new boot
        assert emu.count("SET_GPS_GLOBAL_ORIGIN") > first_origins
        # sends failed while the link was down, and none of them moved reset_counter
        assert (
            link.counters.send_failures > failed_before or out.counters["send failed"] > 0 or out.suppressed_count > 0
        )
        assert out.reset_counter == r0
        vision = emu.received("ODOMETRY") + emu.received("VISION_POSITION_ESTIMATE")
        assert not emu.received("VISION_POSITION_ESTIMATE")  # the message choice never fell back
        assert {r.fields["reset_counter"] for r in vision} == {r0}
        # every ODOMETRY that arrived after the reboot is stamped on the new boot's clock (it restarted at 0.5 s;
        # the old one ran 29.5 s ahead of it): within 2 s of the new clock at its arrival
        after = [r for r in emu.received("ODOMETRY") if r.sim_time_s >= rebooted_sim_s]
        off_ms = [r.fields["time_usec"] / 1000 - emu.boot_ms(r.sim_time_s) for r in after]
        assert after and all(abs(o) < 2000 for o in off_ms), off_ms[:5]
        assert out.state == "sending" and out.last_reason == ""
        # the all-zero third IMU is counted as absent, not as a failure
        assert tp.absent["SCALED_IMU3"] > 0 and tp.rejected["SCALED_IMU3"] == 0
        assert not pump.errors
        assert link.state == CONNECTED
    finally:
        pump.stop()
        tp.detach()
        link.stop()
        runner.stop()


def test_a_new_session_waits_for_the_clock_and_briefly_for_the_version() -> None:
    """output_blocker: nothing stamped before an autopilot clock stamp of this session; the message choice waits
    for AUTOPILOT_VERSION at most VERSION_WAIT_S (an autopilot that never tells gets VISION_POSITION_ESTIMATE)."""
    from drivers.ardusub.link import VERSION_WAIT_S
    from onboard.clock import ManualClock

    t0 = 1_700_000_000 * 10**9
    clock = ManualClock(t0)
    link = ArduSubLink(fast_config("udpin:127.0.0.1:1"), clock, connection=object())
    ap = ml.MAVLink(None, srcSystem=1, srcComponent=1)
    hb = ap.heartbeat_encode(ml.MAV_TYPE_SUBMARINE, ml.MAV_AUTOPILOT_ARDUPILOTMEGA, 0, 0, 4)
    hb.pack(ap)
    link.ingest(hb, t0)
    assert link.output_blocker(False) == "waiting for the autopilot clock"
    st = ap.system_time_encode(0, 40_000)
    st.pack(ap)
    link.ingest(st, t0 + 1_000_000)
    assert link.output_blocker(False) is None
    assert link.output_blocker(True) == "waiting for the autopilot firmware version"
    clock.set(t0 + int((VERSION_WAIT_S + 1) * 1e9))
    assert link.output_blocker(True) is None
    # a reboot (the boot clock back to 1 s) starts a new session: the clock must be seen again first
    session = link.session
    st = ap.system_time_encode(0, 1_000)
    st.pack(ap)
    link.ingest(st, clock.now_ns())
    assert link.session == session + 1 and link.counters.autopilot_reboots == 1 and link.firmware is None
