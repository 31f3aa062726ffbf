"""`oasis monitor --record OUT.mcap`: what the topside received, as a replayable OASIS recording."""

from __future__ import annotations

import subprocess
import sys
import time

import pytest

from onboard.bus.recording import RecordingReader
from onboard.monitor.state import cdr_stamp_ns

pytestmark = pytest.mark.slow


def test_record_from_topside_keeps_payloads_and_measurement_stamps(vehicle, tmp_path, project_root):
    out = tmp_path / "topside.mcap"
    r = subprocess.run(
        [
            sys.executable,
            "-m",
            "onboard.cli.main",
            "monitor",
            "--connect",
            f"tcp/127.0.0.1:{vehicle.port}",
            "--record",
            str(out),
            "--headless",
            "--duration",
            "3",
        ],
        cwd=project_root,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert r.returncode == 0, r.stderr
    with RecordingReader(out) as rec:
        streams = rec.streams()
        meta = rec.metadata()
        msgs = list(rec.messages())
    assert meta["topside"]["endpoint"] == f"tcp/127.0.0.1:{vehicle.port}"
    for name in ("nav/odometry", "nav/corrected", "camera/image", "sonar/ping", "health/ekf", "map/landmarks"):
        assert streams[name][1] > 0, name
    assert streams["nav/odometry"][0] == "nav_msgs/msg/Odometry"
    # rates close to the vehicle's: ~2 s of 20 Hz odometry at least
    assert streams["nav/odometry"][1] >= 30
    recorded = {(m.stream, m.payload) for m in msgs}
    published = {(s, p) for s, _, p in vehicle.messages}
    for m in msgs[:50]:
        assert m.log_time_ns == cdr_stamp_ns(m.payload)  # log time = the measurement stamp
        assert abs(m.publish_time_ns - time.time_ns()) < 60e9  # publish time = topside receive time
        decoded = m.decode()
        assert hasattr(decoded, "header")
    # the payloads are the bus's bytes (the vehicle restamps them; everything after the stamp is identical)
    by_stream = {}
    for s, p in published:
        by_stream.setdefault(s, set()).add(p[12:])
    assert all(p[12:] in by_stream[s] for s, p in recorded)
