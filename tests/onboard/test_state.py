"""Dive identity and atomic checkpoints (onboard/state.py)."""

from __future__ import annotations

import json
import time

import numpy as np

from onboard.state import CheckpointStore, DiveFile, decode_tree, encode_tree, resolve_dive


def test_tree_round_trip_keeps_arrays_and_scalars_and_runs_no_pickle(tmp_path) -> None:
    tree = {
        "x": np.arange(6.0).reshape(2, 3),
        "n": 3,
        "f": float("inf"),
        "s": "kf",
        "l": [1, {"b": np.eye(2)}],
        "none": None,
        "flag": True,
        "i64": np.int64(7),
    }
    back = decode_tree(encode_tree(tree))
    assert np.array_equal(back["x"], tree["x"]) and back["x"].shape == (2, 3)
    assert back["n"] == 3 and back["f"] == float("inf") and back["s"] == "kf" and back["none"] is None
    assert np.array_equal(back["l"][1]["b"], np.eye(2)) and back["flag"] is True and back["i64"] == 7


def test_checkpoint_resumes_only_the_same_dive_and_a_young_one(tmp_path) -> None:
    store = CheckpointStore(tmp_path, "ekf", "dive-a", interval_s=1.0, max_age_s=5.0)
    assert store.save({"p": np.array([1.0, 2.0, 3.0])}, stamp_ns=123)
    r = store.load_for_resume()
    assert r.state is not None and np.allclose(r.state["p"], [1, 2, 3]) and r.state["_stamp_ns"] == 123
    other = CheckpointStore(tmp_path, "ekf", "dive-b", max_age_s=5.0).load_for_resume()
    assert other.state is None and "dive-a" in other.reason
    old = CheckpointStore(tmp_path, "ekf", "dive-a", max_age_s=5.0)
    tree = decode_tree(old.path.read_bytes())
    tree["written_monotonic_ns"] -= 60_000_000_000  # written a minute ago
    tree["written_unix_s"] -= 60.0
    old.path.write_bytes(encode_tree(tree))
    r = old.load_for_resume()
    assert r.state is None and "60 s old" in r.reason
    assert CheckpointStore(tmp_path, "ekf", None).load_for_resume().state is None  # no dive: no persistence


def test_a_torn_or_foreign_file_is_not_resumed_and_the_previous_checkpoint_survives_a_failed_write(tmp_path) -> None:
    store = CheckpointStore(tmp_path, "mapper", "d", max_age_s=60.0)
    store.save({"k": 1}, 1)
    # a failing write (an object that cannot be checkpointed) leaves the previous file whole
    assert not store.save({"k": object()}, 2)
    assert store.failures == 1 and store.load_for_resume().state["k"] == 1
    assert not list(tmp_path.glob(".*.tmp"))
    store.path.write_bytes(b"garbage")
    assert store.load_for_resume().state is None


def test_a_dive_continues_after_a_short_stop_and_a_new_one_starts_after_a_long_one(tmp_path) -> None:
    dive, epoch = resolve_dive(tmp_path, 30.0)
    assert not dive.continued and epoch is None
    DiveFile(tmp_path).write(dive.id, 42)
    again, epoch = resolve_dive(tmp_path, 30.0)
    assert again.continued and again.id == dive.id and epoch == 42  # same boot: the epoch is reused
    rec = json.loads((tmp_path / "dive.json").read_text())
    rec["alive_monotonic_ns"] -= 120_000_000_000
    rec["alive_unix_s"] = time.time() - 120.0
    (tmp_path / "dive.json").write_text(json.dumps(rec))
    later, epoch = resolve_dive(tmp_path, 30.0)
    assert not later.continued and later.id != dive.id and epoch is None and "120 s ago" in later.note
    forced, _ = resolve_dive(tmp_path, 1e6, force_new=True)
    assert not forced.continued and forced.id != dive.id


def test_a_background_save_lands_and_a_stale_temp_file_is_cleaned(tmp_path) -> None:
    store = CheckpointStore(tmp_path, "mapper", "d", max_age_s=60.0)
    (tmp_path / f".{store.path.name}.abc.tmp").write_bytes(b"left by a kill -9")
    store = CheckpointStore(tmp_path, "mapper", "d", max_age_s=60.0)
    assert not list(tmp_path.glob(".*.tmp"))
    assert store.save({"k": np.arange(3)}, 5, background=True)
    store.flush()
    assert np.array_equal(store.load_for_resume().state["k"], [0, 1, 2]) and store.saved == 1
