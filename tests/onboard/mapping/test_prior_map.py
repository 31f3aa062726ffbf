"""A dive started from an earlier dive's map (onboard/mapping/prior_map.py) is localised in that map's frame."""

from __future__ import annotations

import numpy as np
import pytest

from onboard.bus import types as msgs
from onboard.config import OasisConfig
from onboard.harness.synthetic.mapping import DiveSpec, make_dive
from onboard.mapping.mapper import Mapper
from onboard.mapping.prior_map import install_map, landmarks_of_table, load_map, prior_map_path, save_map

NS = 1_000_000_000


def _run(mapper: Mapper, messages, tick_ns: int = 100_000_000) -> list:
    out, next_tick = [], None
    for stream, stamp, msg in messages:
        next_tick = stamp if next_tick is None else next_tick
        while next_tick <= stamp:
            out.extend(m for n, m in mapper.tick(next_tick) if n == "nav/map_estimate")
            next_tick += tick_ns
        mapper.handle(stream, msg)
    return out


def test_a_returning_vehicle_is_localised_in_the_earlier_dives_map(tmp_path) -> None:
    dive = make_dive(DiveSpec(seed=2, laps=1.0, length_m=16.0, width_m=8.0, n_objects=8))
    cfg = OasisConfig()
    cfg.run.persist = False
    first = Mapper(cfg)
    _run(first, dive.messages())
    records = landmarks_of_table(first.table)
    assert len(records) >= 5
    # the earlier dive's EKF started elsewhere: its map's frame is this dive's shifted by `offset`
    offset = np.array([2.0, -1.5, 0.0])
    for r in records:
        r["position"] = r["position"] + offset
    path = tmp_path / "site.map.npz"
    save_map(path, records, source="dive 1")
    assert len(load_map(path)) == len(records)

    cfg2 = OasisConfig()
    cfg2.run.persist = False
    cfg2.mapper.prior_map = str(path)
    second = Mapper(cfg2)
    assert second.prior_map_note.endswith(f"{len(records)} landmarks")
    out = _run(second, dive.messages())
    half = [m for m in out if msgs.stamp_ns(m) > dive.messages()[len(dive.messages()) // 2][1]]
    est = np.array([[m.pose.pose.position.x, m.pose.pose.position.y] for m in half])
    truth = np.array([dive.truth_at(msgs.stamp_ns(m)).translation()[:2] for m in half])
    err = np.linalg.norm(est - (truth + offset[:2]), axis=1)
    print(
        f"prior map: error in the old map's frame {np.mean(err):.3f} m mean, {np.max(err):.3f} m max "
        f"(offset {np.linalg.norm(offset):.1f} m); {len(second.table.promoted())} landmarks vs {len(records)}"
    )
    assert float(np.mean(err)) < 0.8 and float(np.max(err)) < 1.5  # vs 2.5 m without the map
    assert len(second.table.promoted()) <= len(records) + 1  # the old landmarks re-found, not duplicated


def test_a_broken_map_file_is_refused_clearly_and_load_installs_a_good_one(tmp_path) -> None:
    bad = tmp_path / "bad.npz"
    bad.write_bytes(b"not a map")
    with pytest.raises(ValueError, match="not an OASIS map"):
        load_map(bad)
    cfg = OasisConfig()
    cfg.run.state_dir = str(tmp_path / "state")
    with pytest.raises(ValueError):
        install_map(cfg, bad)
    assert prior_map_path(cfg) is None
    good = tmp_path / "good.npz"
    save_map(
        good,
        [
            {
                "id": 0,
                "position": np.zeros(3),
                "cov": np.eye(3) * 0.01,
                "embedding": None,
                "embedding_kind": "",
                "count": 3,
                "class_counts": [],
            }
        ],
    )
    target = install_map(cfg, good)
    assert prior_map_path(cfg) == target and len(load_map(target)) == 1
    cfg.mapper.prior_map = str(bad)
    assert "prior map not used" in Mapper(cfg).prior_map_note  # counted and said, the dive starts without it
