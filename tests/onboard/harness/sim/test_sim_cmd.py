"""``oasis sim``: listing and a tiny offline dive through the CLI."""

from __future__ import annotations

import json

from onboard.cli.main import main
from onboard.bus.recording import RecordingReader


def test_list(capsys):
    assert main(["sim", "--list"]) == 0
    out = capsys.readouterr().out
    assert all(f"run{k}:" in out for k in range(1, 6))


def test_offline(tmp_path, capsys):
    out = tmp_path / "d.mcap"
    rc = main(
        [
            "sim",
            "run1",
            "--offline",
            str(out),
            "--duration",
            "1.0",
            "--camera-rate",
            "1",
            "--scenario-set",
            "sonar.rate_hz=2",
        ]
    )
    assert rc == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["counts"]["camera/image"] == 2
    with RecordingReader(out) as r:
        assert "sonar/ping" in r.streams()
    assert main(["sim", "run1", "--offline", str(out), "--scenario-set", "sonar.beams=7"]) == 2


def test_live_stops_cleanly_when_the_dive_ends(capsys):
    """Default --at-end stop: the emulators run until the scenario's end, then stop with a message."""
    rc = main(
        [
            "sim",
            "run1",
            "--no-bus",
            "--only",
            "dvl",
            "--dvl-port",
            "0",
            "--rate",
            "4",
            "--scenario-set",
            "duration_s=1.0",
        ]
    )
    err = capsys.readouterr().err
    assert rc == 0
    assert "dive 1 s simulated, stops at 1 s simulated" in err and "the dive ended at 1 s simulated" in err
