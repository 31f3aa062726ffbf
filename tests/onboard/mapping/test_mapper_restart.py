"""The mapper torn down mid-dive and re-created from its checkpoint keeps its map and trajectory."""

from __future__ import annotations

import numpy as np
from gtsam.symbol_shorthand import X

from onboard.bus import types as msgs
from onboard.config import OasisConfig
from onboard.harness.synthetic.mapping import DiveSpec, make_dive
from onboard.mapping.mapper import Mapper

NS = 1_000_000_000


def _feed(mapper: Mapper, messages, out: list, tick_ns: int = 100_000_000) -> None:
    next_tick = None
    for stream, stamp, msg in messages:
        next_tick = stamp if next_tick is None else next_tick
        while next_tick <= stamp:
            out.extend((n, m) for n, m in mapper.tick(next_tick) if n == "nav/map_estimate")
            next_tick += tick_ns
        mapper.handle(stream, msg)


def _pos(m) -> np.ndarray:
    p = m.pose.pose.position
    return np.array([p.x, p.y, p.z])


def test_a_restarted_mapper_resumes_its_map_and_continues_like_the_uninterrupted_one(tmp_path, monkeypatch) -> None:
    dive = make_dive(
        DiveSpec(seed=1, laps=1.3, length_m=16.0, width_m=8.0, n_objects=8)
    )  # the loop closes after the restart
    messages = list(dive.messages())
    t_end = messages[-1][1]
    kill = messages[0][1] + (t_end - messages[0][1]) * 6 // 10
    ref_cfg = OasisConfig()
    ref_cfg.run.persist = False
    ref_out: list = []
    reference = Mapper(ref_cfg)
    _feed(reference, messages, ref_out)

    monkeypatch.setenv("OASIS_DIVE_ID", "mapper-dive")
    cfg = OasisConfig()
    cfg.run.state_dir = str(tmp_path)
    first = Mapper(cfg)
    _feed(first, [m for m in messages if m[1] <= kill], [])
    assert first.save_checkpoint(kill)
    n_kf, n_lm = len(first.keyframes), len(first.table.promoted())
    assert n_lm >= 3
    del first

    second = Mapper(cfg)
    assert second.resume_note.startswith("resumed"), second.resume_note
    assert len(second.keyframes) == n_kf and len(second.table.promoted()) == n_lm
    out: list = []
    _feed(second, [m for m in messages if m[1] >= kill + 2 * NS], out)  # 2 s down
    ref_t = np.array([msgs.stamp_ns(m) for _, m in ref_out])
    ref_p = np.array([_pos(m) for _, m in ref_out])
    got = [(msgs.stamp_ns(m), _pos(m)) for _, m in out]
    assert len(got) > 20
    # against the reference's estimate nearest in time (ticks of another phase), corrected for the motion between
    near = [int(np.argmin(np.abs(ref_t - t))) for t, _ in got]
    err = np.array([np.linalg.norm(p - ref_p[i]) for (t, p), i in zip(got, near)])
    print(
        f"mapper restart: first {err[0]:.3f} m, max {err.max():.3f} m, last {err[-1]:.3f} m off the uninterrupted run"
    )
    assert err[0] < 0.3 and err.max() < 0.5, (err[0], err.max())
    assert len(second.table.promoted()) == len(reference.table.promoted())
    assert second.counters["loop_closures"] >= 1

    # the same restart without the checkpoint: an empty map, and the map's estimate restarts from the odometry
    fresh = Mapper(ref_cfg)
    assert not fresh.keyframes and fresh.resume_note.startswith("no persistence")


def test_a_mapper_restarted_after_marginalising_resumes_with_its_summary(tmp_path, monkeypatch) -> None:
    """The checkpoint carries the fixed-lag summary (mapper.smoother_window_s): the resumed graph has the same live
    window and estimate, and lap 2 still closes the loop on landmarks whose lap-1 keyframes were marginalised."""
    dive = make_dive(DiveSpec(seed=2, laps=1.6, length_m=16.0, width_m=8.0, n_objects=8))
    messages = list(dive.messages())
    kill = messages[0][1] + (messages[-1][1] - messages[0][1]) * 6 // 10
    monkeypatch.setenv("OASIS_DIVE_ID", "mapper-window-dive")
    cfg = OasisConfig()
    cfg.run.state_dir = str(tmp_path)
    cfg.mapper.smoother_window_s, cfg.mapper.smoother_batch_keyframes, cfg.mapper.odometry_buffer_s = 20.0, 10, 10.0
    first = Mapper(cfg)
    _feed(first, [m for m in messages if m[1] <= kill], [])
    assert first._live_from > 0 and first._summary is not None
    assert first.save_checkpoint(kill)
    k = len(first.keyframes) - 1
    frozen = first.keyframes[first._live_from - 1].estimate.translation()
    newest = first.isam.calculateEstimatePose3(X(k)).translation()
    live, lc = first._live_from, first.counters["loop_closures"]
    del first

    second = Mapper(cfg)
    assert second.resume_note.startswith("resumed"), second.resume_note
    assert second._live_from == live and second._summary is not None
    assert np.allclose(second.keyframes[live - 1].estimate.translation(), frozen)
    assert np.linalg.norm(second.isam.calculateEstimatePose3(X(k)).translation() - newest) < 0.05
    _feed(second, [m for m in messages if m[1] > kill], [])
    assert second.counters["loop_closures"] > lc
    assert second._live_from > live
