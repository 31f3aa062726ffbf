"""A pymavlink peer that plays ArduSub on 127.0.0.1 for the link tests.

It sends HEARTBEAT (SUBMARINE / ARDUPILOTMEGA, sysid 1 compid 1), RAW_IMU, ATTITUDE and
SCALED_PRESSURE2 stamped with its own boot clock (it "booted" ``boot_s`` seconds before it was
created, so ``offset_ns = run clock - boot clock`` is known exactly), answers
TIMESYNC, COMMAND_LONG (ACK) and the AUTOPILOT_VERSION request, and records what the link sent.
"""

from __future__ import annotations

import math
import random
import threading
import time
from collections import Counter

from drivers.ardusub import mav as mavmod
from onboard.clock import Clock

ml = mavmod.mavlink


class FakeAutopilot:
    def __init__(
        self,
        endpoint: str,
        clock: Clock,
        boot_s: float = 1234.567891234,
        *,
        telemetry_hz: float = 50.0,
        heartbeat_hz: float = 10.0,
        version: tuple[int, int, int] = (4, 5, 2),
        slow_timesync_fraction: float = 0.0,
        seed: int = 1,
    ) -> None:
        self.conn = mavmod.mavutil.mavlink_connection(
            endpoint, source_system=1, source_component=1, dialect=mavmod.DIALECT
        )
        if endpoint.startswith("udpout:"):
            self.conn.port.bind(("127.0.0.1", 0))
        self.clock = clock
        self.offset_ns = clock.now_ns() - int(boot_s * 1e9)
        self.telemetry_hz = telemetry_hz
        self.heartbeat_hz = heartbeat_hz
        self.version = version
        self.slow_timesync_fraction = slow_timesync_fraction
        self.rng = random.Random(seed)
        self.lock = threading.Lock()
        self.received: Counter = Counter()
        self.heartbeats: list = []  # (msg, was_mavlink2)
        self.interval_requests: list[tuple[int, float]] = []
        self.commands: list = []
        self.vision: list = []
        self.sent_imu: list[tuple[int, int]] = []  # (time_usec, run-clock send ns)
        self.paused = threading.Event()
        self._stop = threading.Event()
        self._delayed: list[tuple[float, int, int]] = []
        self._thread = threading.Thread(target=self._loop, daemon=True)

    def boot_ns(self) -> int:
        return self.clock.now_ns() - self.offset_ns

    def start(self) -> FakeAutopilot:
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(2.0)
        self.conn.close()

    def _send(self, fn: str, *args: object) -> None:
        getattr(self.conn.mav, fn + "_send")(*args)

    def _loop(self) -> None:
        next_hb = next_tm = time.monotonic()
        while not self._stop.is_set():
            now = time.monotonic()
            if not self.paused.is_set():
                if now >= next_hb:
                    next_hb = now + 1.0 / self.heartbeat_hz
                    self._send(
                        "heartbeat", ml.MAV_TYPE_SUBMARINE, ml.MAV_AUTOPILOT_ARDUPILOTMEGA, 0, 0, ml.MAV_STATE_ACTIVE
                    )
                if now >= next_tm:
                    next_tm = now + 1.0 / self.telemetry_hz
                    self._telemetry()
                self._flush_delayed(now)
            while True:
                msg = self.conn.recv_msg()
                if msg is None:
                    break
                if not self.paused.is_set():
                    self._handle(msg)
            self.conn.select(0.002)

    def _telemetry(self) -> None:
        t_ns = self.boot_ns()
        usec, ms = t_ns // 1000, t_ns // 1_000_000
        # at rest, level: gravity on -z (specific force, FRD), mG and mrad/s as ArduPilot fills RAW_IMU
        self._send("raw_imu", usec, 5, -3, -1000, 2, -1, 0, 100, 20, 300, 0, 2500)
        with self.lock:
            self.sent_imu.append((usec, self.clock.now_ns()))
        self._send("attitude", ms, 0.1, -0.05, math.radians(30.0), 0.0, 0.0, 0.0)
        self._send("scaled_pressure2", ms, 1113.25, 0.0, 1500, 0)

    def _flush_delayed(self, now: float) -> None:
        due = [d for d in self._delayed if d[0] <= now]
        self._delayed = [d for d in self._delayed if d[0] > now]
        for _, ts1, _ in due:
            self._send("timesync", self.boot_ns(), ts1)

    def _handle(self, msg: object) -> None:
        kind = msg.get_type()
        with self.lock:
            self.received[kind] += 1
        if kind == "HEARTBEAT":
            with self.lock:
                self.heartbeats.append((msg, msg.get_msgbuf()[0] == 0xFD))
        elif kind == "COMMAND_LONG":
            with self.lock:
                self.commands.append(msg)
                if msg.command == ml.MAV_CMD_SET_MESSAGE_INTERVAL:
                    self.interval_requests.append((int(msg.param1), float(msg.param2)))
            self._send(
                "command_ack", msg.command, ml.MAV_RESULT_ACCEPTED, 0, 0, msg.get_srcSystem(), msg.get_srcComponent()
            )
            if msg.command == ml.MAV_CMD_REQUEST_MESSAGE and int(msg.param1) == ml.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
                major, minor, patch = self.version
                sw = (major << 24) | (minor << 16) | (patch << 8) | 255
                self._send(
                    "autopilot_version", 0b1110011110100111, sw, 0, 0, 0, [0] * 8, [0] * 8, [0] * 8, 0, 0, 0, [0] * 18
                )
        elif kind == "TIMESYNC" and msg.tc1 == 0:
            if self.rng.random() < self.slow_timesync_fraction:
                # a queued answer: made late, so its offset is off by up to the delay
                self._delayed.append((time.monotonic() + self.rng.uniform(0.02, 0.08), int(msg.ts1), 0))
            else:
                self._send("timesync", self.boot_ns(), msg.ts1)
        elif kind == "VISION_POSITION_ESTIMATE":
            with self.lock:
                self.vision.append(msg)
