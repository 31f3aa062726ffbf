"""``oasis bench perception`` (timing mode): rows per model x input x threads, the overlapped sequence timing."""

from __future__ import annotations

import argparse
import json

import pytest

from onboard.harness.bench import perception as bench


def test_parse_threads():
    assert bench.parse_threads("1, 2") == [1, 2]
    for bad in ("0", "two", "-1"):
        with pytest.raises(ValueError):
            bench.parse_threads(bad)


def test_timing_rows_per_thread_count_with_overlap(capsys, monkeypatch):
    written: dict[str, str] = {}
    monkeypatch.setattr(bench, "write_section", lambda path, section, text: written.update({section: text}))
    p = argparse.ArgumentParser()
    bench.add_arguments(p)
    p.add_argument("--config")
    p.add_argument("--set", dest="overrides", action="append", default=[])
    args = p.parse_args(
        ["--models", "tokens_int8", "--input", "112x84", "--threads", "1,2", "--frames", "2", "--warmup", "0"]
        + ["--overlap", "--json", "--providers", "cpu", "--write-docs"]
    )
    assert bench.run(args) == 0
    out = capsys.readouterr().out
    results = json.loads(out[out.index("{") : out.rindex("}") + 1])["results"]
    assert sorted(e["threads"] for e in results.values()) == [1, 2]
    for entry in results.values():
        assert entry["model"] == "tokens_int8" and entry["input"] == [112, 84] and entry["provider"]
        assert entry["cpu_forward"]["median_ms"] > 0 and entry["forward"]["median_ms"] > 0
        seq = entry["sequence"]
        assert seq["overlapped_interval_ms"] > 0 and seq["serial_cpu_ms"] > 0
    assert "overlap wall" in out and "threads" in out
    table = written["perception-timing"]
    assert "| threads |" in table and "not timed" not in table  # every row has its overlapped sequence
