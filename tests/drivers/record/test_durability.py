"""Recordings survive kill -9 and damage in the middle: fsync interval, automatic recovery, resync.

Messages carry their index in ``Health.processed``, so a recovered file is checked message by
message: everything fsynced before a kill is there, and damage loses only the damaged chunk.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest
from mcap.reader import make_reader

from drivers.record.recorder import is_complete, recover
from onboard.bus import types as msgs
from onboard.bus.recording import RecordingIncomplete, RecordingReader, RecordingWriter
from onboard.cli.replay_cmd import usable_recording

ROOT = Path(__file__).resolve().parents[3]
T0 = 1_700_000_000 * 1_000_000_000

RECORDER_SCRIPT = textwrap.dedent("""
    import sys, time
    from drivers.record.recorder import Recorder
    from onboard.bus import Bus, types as msgs
    from onboard.bus.session import loopback, open_session

    bus = Bus(open_session(loopback()), "rov")   # a peer: it receives its own publications
    rec = Recorder(bus, sys.argv[1], fsync_interval_s=0.2, chunk_size=4096).start()
    pub = bus.publisher("health/{component}", component="probe", lossless=True)
    i, last = 0, -1
    while True:
        i += 1
        pub.put(msgs.Health(header=msgs.header(1_700_000_000_000_000_000 + i * 1_000_000), component="probe",
                            state=0, status="x" * 200, input_names=[], input_rates_hz=msgs.f32([]), latency_ms=0.0,
                            processed=i, dropped=0, failed=0, last_error=""))
        if rec.synced != last:
            last = rec.synced
            print("synced", last, flush=True)
        time.sleep(0.001)
""")


def health(i: int) -> object:
    return msgs.Health(
        header=msgs.header(T0 + i * 1_000_000),
        component="probe",
        state=0,
        status=f"message {i:06d}",
        input_names=[],
        input_rates_hz=msgs.f32([]),
        latency_ms=0.0,
        processed=i,
        dropped=0,
        failed=0,
        last_error="",
    )


def indices(path: Path) -> list[int]:
    with RecordingReader(path) as r:
        return [int(m.decode().processed) for m in r.messages()]


def test_recorder_killed_with_sigkill_keeps_everything_fsynced(tmp_path: Path) -> None:
    path = tmp_path / "killed.mcap"
    proc = subprocess.Popen(
        [sys.executable, "-c", RECORDER_SCRIPT, str(path)],
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.DEVNULL,
        text=True,
        env={**os.environ, "PYTHONPATH": str(ROOT)},
    )
    synced = 0
    try:
        deadline = time.monotonic() + 60.0
        while synced < 300 and time.monotonic() < deadline:  # a few fsync rounds, mid-write
            line = proc.stdout.readline()
            if not line:
                break
            if line.startswith("synced"):
                synced = int(line.split()[1])
        assert synced >= 300, f"the recorder reported only {synced} fsynced messages"
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait(10)
    assert not is_complete(path)
    with pytest.raises(RecordingIncomplete, match="--recover"):
        RecordingReader(path)
    fixed = usable_recording(str(path))  # what `oasis replay killed.mcap` does
    assert fixed is not None and fixed != str(path) and is_complete(fixed)
    got = indices(Path(fixed))
    assert len(got) >= synced, f"recovered {len(got)} < {synced} fsynced before the kill"
    assert got == list(range(1, len(got) + 1)), "recovered messages are not the recorded prefix"


def write_recording(path: Path, n: int = 2000) -> None:
    with RecordingWriter(path, vehicle="rov", chunk_size=4096) as w:
        for i in range(1, n + 1):
            w.write("health/probe", health(i))


def chunk_spans(path: Path) -> list[tuple[int, int, int, int]]:
    """(offset, length, first index, last index) of every chunk, from the summary's chunk index."""
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
    out = []
    for ci in sorted(summary.chunk_indexes, key=lambda c: c.chunk_start_offset):
        first = (ci.message_start_time - T0) // 1_000_000
        last = (ci.message_end_time - T0) // 1_000_000
        out.append((ci.chunk_start_offset, ci.chunk_length, first, last))
    return out


def damage(path: Path, offset: int, length: int) -> None:
    with open(path, "r+b") as f:
        f.seek(offset)
        data = bytearray(f.read(length))
        f.seek(offset)
        f.write(bytes(b ^ 0x5A for b in data))


@pytest.mark.parametrize("which", ["first", "middle"])
def test_recovery_resynchronises_past_a_corrupt_chunk(tmp_path: Path, which: str) -> None:
    path = tmp_path / "damaged.mcap"
    write_recording(path)
    spans = chunk_spans(path)
    assert len(spans) > 10
    k = 0 if which == "first" else len(spans) // 2  # the first chunk also holds the Channel record
    off, length, first, last = spans[k]
    damage(path, off + length // 3, 40)  # inside the compressed data of chunk k
    cut = spans[-3][0] + spans[-3][1] // 2  # and torn two chunks before the end (no footer)
    os.truncate(path, cut)
    out = tmp_path / "fixed.mcap"
    n, reason = recover(path, out)
    got = indices(out)
    assert n == len(got)
    expected = [i for i in range(1, spans[-4][3] + 1) if not first <= i <= last]
    assert got == expected, f"{reason}; lost {sorted(set(expected) - set(got))[:10]}"
    assert "skipped 1 damaged region" in reason


def test_recovery_of_a_file_cut_in_the_middle_keeps_every_whole_chunk(tmp_path: Path) -> None:
    path = tmp_path / "cut.mcap"
    write_recording(path)
    spans = chunk_spans(path)
    k = len(spans) // 2
    os.truncate(path, spans[k][0] + spans[k][1] - 7)  # chunk k torn
    out = tmp_path / "fixed.mcap"
    n, reason = recover(path, out)
    assert indices(out) == list(range(1, spans[k - 1][3] + 1)), reason
    assert "torn or corrupt record" in reason


def test_finished_recording_is_used_as_is(tmp_path: Path) -> None:
    path = tmp_path / "ok.mcap"
    write_recording(path, 50)
    assert is_complete(path) and usable_recording(str(path)) == str(path)
    with RecordingReader(path) as r:
        meta = r.metadata()
    assert "oasis" in meta and not any(k.startswith("oasis.channel.") for k in meta)
