"""``oasis map save|load|show`` on a mapper checkpoint (onboard/cli/map_cmd.py)."""

from __future__ import annotations

import numpy as np

from onboard.cli.main import main
from onboard.state import CheckpointStore


def _landmark(i: int, tentative: bool) -> dict:
    return {
        "id": i,
        "tentative": tentative,
        "position": np.array([1.0 * i, 2.0, 3.0]),
        "cov": np.eye(3) * 0.04,
        "first_ns": 0,
        "last_ns": 0,
        "last_keyframe": 0,
        "count": 4,
        "embedding_kind": "pa",
        "emb_sum": np.array([[2.0, 0.0]]),
        "class_counts": [[-1, 4]],
        "truth_counts": [],
        "pending": [],
        "view_min": None,
        "view_max": None,
        "info": None,
        "info_vec": None,
    }


def test_save_show_and_load_a_map(tmp_path, capsys) -> None:
    state = tmp_path / "state"
    CheckpointStore(state, "mapper", "dive-7").save(
        {
            "table": {
                "landmarks": [_landmark(0, False), _landmark(1, True), _landmark(2, False)],
                "next_id": 3,
                "discarded": 0,
            }
        },
        1,
    )
    out = tmp_path / "site.npz"
    assert main(["map", "save", str(out), "--set", f'run.state_dir="{state}"']) == 0
    assert "2 landmarks of dive dive-7" in capsys.readouterr().out  # the tentative one is not a map landmark
    assert main(["map", "show", str(out)]) == 0
    shown = capsys.readouterr().out.splitlines()
    assert len(shown) == 2 and shown[1].startswith("L2") and "embedding 1x2" in shown[1]
    assert main(["map", "load", str(out), "--set", f'run.state_dir="{state}"']) == 0
    assert (state / "prior_map.npz").exists()
    (tmp_path / "junk.npz").write_bytes(b"junk")
    assert main(["map", "load", str(tmp_path / "junk.npz"), "--set", f'run.state_dir="{state}"']) == 1
    assert "not an OASIS map" in capsys.readouterr().err
    assert main(["map", "save", str(out), "--set", f'run.state_dir="{tmp_path / "none"}"']) == 1
