"""Offline MCAP generation: registry types, ground truth, determinism by seed."""

from __future__ import annotations

import json

import numpy as np
import pytest

from onboard.harness.sim.offline import offline_camera_rate_hz, write_recording
from onboard.harness.sim.scenario import load_scenario
from onboard.bus.masks import rle_decode
from onboard.bus.recording import RecordingReader
from onboard.bus.streams import STREAMS

SHORT = ["duration_s=3.0", "camera.rate_hz=2.0", "sonar.rate_hz=4.0"]


def _payloads(path):
    with RecordingReader(path) as r:
        return [(m.stream, m.log_time_ns, m.payload) for m in r.messages()]


@pytest.fixture(scope="module")
def recording(tmp_path_factory):
    path = tmp_path_factory.mktemp("sim") / "run3.mcap"
    summary = write_recording(load_scenario("run3", SHORT + ["start_time_s=100.0"]), path, truth_files=True)
    return path, summary


def test_streams_types_and_rates(recording):
    path, summary = recording
    with RecordingReader(path) as r:
        streams = r.streams()
        for name, (msgtype, count) in streams.items():
            assert STREAMS[name].msgtype == msgtype and count > 0
        assert {
            "camera/image",
            "camera/info",
            "sonar/ping",
            "autopilot/imu",
            "autopilot/attitude",
            "autopilot/pressure",
            "dvl/velocity",
            "sim/truth_pose",
            "sim/truth_objects",
            "sim/truth_masks",
        } <= set(streams)
        assert "nav/fix" not in streams
        assert streams["autopilot/imu"][1] == pytest.approx(300, abs=2)
        assert streams["camera/image"][1] == 7 and streams["sonar/ping"][1] == 12
        att = r.attachments()
        assert set(att) == {"truth_trajectory.tum", "truth_objects.json", "scenario.toml"}
        objects = json.loads(att["truth_objects.json"])["objects"]
        assert len(objects) == 12
        tum = att["truth_trajectory.tum"].decode().splitlines()
        assert len(tum) == streams["sim/truth_pose"][1] and float(tum[0].split()[0]) == pytest.approx(100.0)
        last_t = -1
        acc_z = []
        for stream, t_ns, msg in r.decoded():
            assert t_ns >= last_t
            last_t = t_ns
            if stream == "camera/image":
                assert msg.format == "jpeg" and msg.header.frame_id == "camera" and bytes(msg.data[:2]) == b"\xff\xd8"
            elif stream == "sonar/ping":
                assert msg.header.frame_id == "sonar" and msg.image.size == msg.n_ranges * msg.n_beams
                assert msg.bearings_rad.size == msg.n_beams == 256
            elif stream == "autopilot/imu":
                acc_z.append(msg.linear_acceleration.z)
                assert msg.orientation_covariance[0] == -1
            elif stream == "autopilot/pressure":
                assert msg.fluid_pressure == pytest.approx(101325 + 997 * 9.80665 * 1.7, abs=800)
            elif stream == "dvl/velocity":
                assert msg.header.frame_id == "body" and msg.source == "sim"
            elif stream == "sim/truth_masks":
                for o in msg.objects:
                    m = rle_decode(o.mask_rle, o.mask_height, o.mask_width)
                    assert m.sum() == o.area_px and o.truth_id >= 0 and o.class_name
    assert np.mean(acc_z) == pytest.approx(-9.81, abs=0.15)  # at rest: specific force up, body FRD
    assert path.with_suffix(".tum").is_file() and path.with_suffix(".objects.json").is_file()
    assert summary.counts["camera/image"] == 7


def test_same_seed_identical_messages_other_seed_differs(recording, tmp_path):
    path, _ = recording
    again = tmp_path / "again.mcap"
    write_recording(load_scenario("run3", SHORT + ["start_time_s=100.0"]), again)
    assert _payloads(path) == _payloads(again)
    other = tmp_path / "other.mcap"
    write_recording(load_scenario("run3", SHORT + ["start_time_s=100.0", "seed=99"]), other)
    a = dict(((s, t), p) for s, t, p in _payloads(path))
    b = dict(((s, t), p) for s, t, p in _payloads(other))
    assert a.keys() == b.keys()
    assert any(a[k] != b[k] for k in a if k[0] == "autopilot/imu")


def test_run5_uses_fixes_not_dvl_and_rates_can_be_overridden(tmp_path):
    path = tmp_path / "run5.mcap"
    sc = load_scenario("run5", ["duration_s=2.6"])
    assert offline_camera_rate_hz(sc) == 2.0 and sc.camera.rate_hz == 5.0  # offline: the perception rate
    summary = write_recording(sc, path, camera_rate_hz=1.0, sonar_rate_hz=2.0)
    assert summary.counts["camera/image"] == summary.counts["sim/truth_masks"] == 3  # t = 0, 1, 2 s
    assert summary.counts["sonar/ping"] == 6 and (summary.camera_rate_hz, summary.sonar_rate_hz) == (1.0, 2.0)
    assert "dvl/velocity" not in summary.counts and summary.counts["nav/fix"] >= 2
    with RecordingReader(path) as r:
        fixes = [m for s, _t, m in r.decoded(["nav/fix"])]
    assert fixes[0].header.frame_id == "world" and fixes[0].pose.covariance[21] == -1
    assert np.sqrt(fixes[0].pose.covariance[0]) == pytest.approx(0.15)
