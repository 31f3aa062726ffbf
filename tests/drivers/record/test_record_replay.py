"""Record -> replay over real Zenoh sessions: bit-identical payloads, timing, seek, filters, recovery."""

from __future__ import annotations

import shutil
import threading
import time

import cv2
import numpy as np
import pytest

from drivers.record.recorder import Recorder, header_stamp_ns, recover
from drivers.record.replayer import Replayer
from onboard.bus import types as msgs
from onboard.bus.recording import RecordingReader, RecordingWriter
from onboard.clock import ManualClock

T0 = 1_700_000_000 * 1_000_000_000


def wait_until(cond, timeout_s: float = 10.0) -> bool:
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        if cond():
            return True
        time.sleep(0.01)
    return cond()


def sample_messages(n_imu: int = 40) -> list[tuple[str, object]]:
    """A mix of the driver streams with realistic payload sizes, in stamp order."""
    rng = np.random.default_rng(4)
    out: list[tuple[str, object]] = []
    img = rng.integers(0, 255, (480, 640, 3), dtype=np.uint8)
    ok, jpg = cv2.imencode(".jpg", img)
    for i in range(n_imu):
        t = T0 + i * 10_000_000
        out.append(
            (
                "autopilot/imu",
                msgs.Imu(
                    header=msgs.header(t, "body"),
                    orientation=msgs.quaternion((1, 0, 0, 0)),
                    orientation_covariance=msgs.f64([-1.0] + [0.0] * 8),
                    angular_velocity=msgs.vector3(rng.normal(size=3)),
                    angular_velocity_covariance=msgs.f64(np.zeros(9)),
                    linear_acceleration=msgs.vector3((0.0, 0.0, -9.8)),
                    linear_acceleration_covariance=msgs.f64(np.zeros(9)),
                ),
            )
        )
        if i % 10 == 0:
            out.append(
                (
                    "camera/image",
                    msgs.CompressedImage(
                        header=msgs.header(t + 1, "camera"), format="jpeg", data=msgs.u8(jpg.tobytes())
                    ),
                )
            )
            out.append(
                (
                    "sonar/ping",
                    msgs.SonarPing(
                        header=msgs.header(t + 2, "sonar"),
                        device_model="M750d",
                        device_id=7,
                        ping_id=i,
                        master_mode=1,
                        frequency_hz=750e3,
                        speed_of_sound_mps=1500.0,
                        range_m=10.0,
                        range_resolution_m=0.014,
                        gain_percent=50.0,
                        horizontal_aperture_rad=2.27,
                        vertical_aperture_rad=0.35,
                        n_ranges=700,
                        n_beams=256,
                        bearings_rad=msgs.f32(np.linspace(-1.1, 1.1, 256)),
                        bytes_per_sample=1,
                        image=msgs.u8(rng.integers(0, 255, 700 * 256, dtype=np.uint8)),
                        row_gains=msgs.f32([]),
                    ),
                )
            )
            out.append(
                (
                    "health/{component}",
                    msgs.Health(
                        header=msgs.header(t + 3),
                        component="mapper",
                        state=0,
                        status="ok",
                        input_names=["a"],
                        input_rates_hz=msgs.f32([1.0]),
                        latency_ms=1.0,
                        processed=i,
                        dropped=0,
                        failed=0,
                        last_error="",
                    ),
                )
            )
    return out


def concrete(name: str, msg: object) -> str:
    return f"health/{msg.component}" if name == "health/{component}" else name


def test_header_stamp_read_from_cdr_bytes() -> None:
    for _name, msg in sample_messages(3):
        assert header_stamp_ns(msgs.encode(msg), msg.__msgtype__) == msgs.stamp_ns(msg)


def test_record_replay_round_trip_is_bit_identical(zenoh_pair, tmp_path) -> None:
    a, b = zenoh_pair
    path = tmp_path / "run.mcap"
    rec = Recorder(b, path, fsync_interval_s=0.2).start()
    hs = a.publisher("health/{component}", component="handshake")
    # Zenoh needs a moment to connect: publish a handshake until the recorder has seen it
    assert wait_until(
        lambda: (
            (
                hs.put(
                    msgs.Health(
                        header=msgs.header(1),
                        component="handshake",
                        state=0,
                        status="",
                        input_names=[],
                        input_rates_hz=msgs.f32([]),
                        latency_ms=0.0,
                        processed=0,
                        dropped=0,
                        failed=0,
                        last_error="",
                    )
                )
                or True
            )
            and "health/handshake" in rec.stats
        ),
        10.0,
    )
    messages = sample_messages()
    pubs = {}
    sent: dict[str, list[bytes]] = {}
    for name, msg in messages:
        key = concrete(name, msg)
        if key not in pubs:
            # lossless (BLOCK): this test is about the recorder's round trip, not the streams' DROP policy, which
            # drops a burst like this one when a loaded machine leaves the transmit queue full
            pubs[key] = (
                a.publisher(name, component=msg.component, lossless=True)
                if "{" in name
                else a.publisher(name, lossless=True)
            )
        raw = msgs.encode(msg)
        pubs[key].put_raw(raw)
        sent.setdefault(key, []).append(raw)
    total = sum(len(v) for v in sent.values())
    assert wait_until(lambda: sum(s.count for k, s in rec.stats.items() if k != "health/handshake") == total, 15.0)
    rec.stop()
    assert rec.dropped == 0

    with RecordingReader(path) as r:
        recorded: dict[str, list[bytes]] = {}
        for m in r.messages():
            if m.stream == "health/handshake":
                continue
            recorded.setdefault(m.stream, []).append(m.payload)
            assert m.log_time_ns == header_stamp_ns(m.payload, m.msgtype)  # log time = measurement stamp
        streams = r.streams()
    assert recorded == sent
    assert streams["sonar/ping"] == ("oasis_msgs/msg/SonarPing", 4)

    received: dict[str, list[bytes]] = {}
    lock = threading.Lock()

    def keep(spec, name, payload) -> None:
        with lock:
            received.setdefault(name, []).append(payload)

    a.subscribe_all(keep, decode=False)
    rp = Replayer(b, path, rate=0.0, exclude=["health/handshake"], warmup_s=0.5)
    stats = rp.run()
    rp.close()
    assert stats.total == total
    assert wait_until(lambda: sum(len(v) for v in received.values()) >= total, 15.0)
    assert received == sent


def _write_recording(path, n: int = 40, dt_ms: int = 50) -> list[int]:
    stamps = []
    with RecordingWriter(path) as w:
        for i in range(n):
            t = T0 + i * dt_ms * 1_000_000
            stamps.append(t)
            w.write(
                "autopilot/pressure",
                msgs.FluidPressure(header=msgs.header(t, "body"), fluid_pressure=1e5 + i, variance=0.0),
            )
            if i % 4 == 0:
                w.write(
                    "dvl/velocity",
                    msgs.DvlVelocity(
                        header=msgs.header(t, "body"),
                        velocity=msgs.vector3((i, 0, 0)),
                        covariance=msgs.f64(np.eye(3).reshape(-1)),
                        valid=True,
                        figure_of_merit_mps=0.01,
                        altitude_m=2.0,
                        source="a50",
                    ),
                )
    return stamps


class FakeBus:
    """Enough of Bus for the Replayer's timing logic: publishers that record (wall time, payload)."""

    def __init__(self, clock=None) -> None:
        self.vehicle = "bluerov2"
        self.clock = clock or ManualClock()
        self.got: list[tuple[float, str, bytes]] = []
        outer = self

        class _Pub:
            def __init__(self, name: str) -> None:
                self.name = name

            def put_raw(self, payload: bytes) -> None:
                outer.got.append((time.monotonic(), self.name, payload))

            def close(self) -> None:
                pass

        self._Pub = _Pub

        class _Session:
            def declare_publisher(self, *a, **k):
                class P:
                    def put(self, *a):
                        pass

                    def undeclare(self):
                        pass

                return P()

        self.session = _Session()

    def publisher(self, name: str, **params: str):
        return self._Pub(name.replace("{component}", params.get("component", "")))


def test_original_timing_scaled_by_rate(tmp_path) -> None:
    path = tmp_path / "t.mcap"
    stamps = _write_recording(path)  # 1.95 s of recording
    bus = FakeBus()
    rp = Replayer(bus, path, rate=4.0, warmup_s=0.0)
    stats = rp.run()
    assert stats.total == 40 + 10
    t = np.array([g[0] for g in bus.got if g[1] == "autopilot/pressure"])
    # never faster than the recording / rate (pacing is a lower bound; the machine may add delay)
    assert t[-1] - t[0] >= (stamps[-1] - stamps[0]) * 1e-9 / 4.0 * 0.98
    gaps = np.diff(t)
    assert np.median(gaps) == pytest.approx(0.05 / 4.0, abs=0.01)
    assert bus.clock.now_ns() == stamps[-1]  # the replay clock followed the recording


def test_seek_duration_and_stream_filters(tmp_path) -> None:
    path = tmp_path / "t.mcap"
    stamps = _write_recording(path)
    bus = FakeBus()
    stats = Replayer(bus, path, rate=0.0, start_s=1.0, duration_s=0.5, streams=["autopilot/*"], warmup_s=0.0).run()
    first = [msgs.decode(p, "sensor_msgs/msg/FluidPressure") for _, n, p in bus.got]
    got_stamps = [msgs.stamp_ns(m) for m in first]
    assert {n for _, n, _ in bus.got} == {"autopilot/pressure"}
    assert got_stamps == [s for s in stamps if T0 + 1_000_000_000 <= s < T0 + 1_500_000_000]
    assert stats.skipped["dvl/velocity"] > 0
    bus2 = FakeBus()
    Replayer(bus2, path, rate=0.0, exclude=["autopilot/*"], warmup_s=0.0).run()
    assert {n for _, n, _ in bus2.got} == {"dvl/velocity"}


def test_recover_a_recording_cut_off_mid_write(tmp_path) -> None:
    path = tmp_path / "live.mcap"
    w = RecordingWriter(path, chunk_size=4096)
    for i in range(300):
        w.write(
            "autopilot/pressure",
            msgs.FluidPressure(header=msgs.header(T0 + i, "body"), fluid_pressure=float(i), variance=0.0),
        )
        if i == 199:
            w.flush()  # what the recorder does every second
    # the process dies here: no summary, no footer; copy the file as the disk has it
    size_at_crash = path.stat().st_size
    broken = tmp_path / "broken.mcap"
    shutil.copyfile(path, broken)
    with open(broken, "r+b") as f:  # and the last write was torn
        f.truncate(size_at_crash - 7)
    w.close()
    with pytest.raises(Exception):  # noqa: B017 (whichever error the MCAP reader gives, as long as it raises)
        RecordingReader(broken).streams()
    fixed = tmp_path / "fixed.mcap"
    n, reason = recover(broken, fixed)
    assert n >= 200 and reason
    with RecordingReader(fixed) as r:
        values = [m.decode().fluid_pressure for m in r.messages()]
        assert r.streams()["autopilot/pressure"][1] == n
    assert values == [float(i) for i in range(n)]
