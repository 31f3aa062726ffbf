"""The EKF torn down mid-dive and re-created from its checkpoint continues near the uninterrupted run."""

from __future__ import annotations

import numpy as np
import pytest

from onboard.bus import types as msgs
from onboard.config import OasisConfig
from onboard.harness.synthetic.nav import simulate
from onboard.nav.ekf import EkfComponent

NS = 1_000_000_000


def _positions(outputs: list) -> dict[int, np.ndarray]:
    return {
        msgs.stamp_ns(m): np.array([m.pose.pose.position.x, m.pose.pose.position.y, m.pose.pose.position.z])
        for m in outputs
    }


def _feed(ekf: EkfComponent, messages, out: list) -> None:
    for stream, _stamp, msg in messages:
        out.extend(m for name, m in ekf.handle(stream, msg) if name == "nav/odometry")


@pytest.fixture
def dive_env(tmp_path, monkeypatch):
    monkeypatch.setenv("OASIS_DIVE_ID", "test-dive")
    cfg = OasisConfig()
    cfg.run.state_dir = str(tmp_path)
    return cfg


def test_a_restarted_ekf_resumes_from_its_checkpoint_and_never_jumps_to_the_origin(dive_env) -> None:
    cfg = dive_env
    dive = simulate(45.0, seed=3)
    t0 = dive.messages[0][1]
    saved_at, killed_at, back_at = t0 + 27 * NS, t0 + 30 * NS, t0 + 33 * NS  # 3 s lost, 3 s down
    reference: list = []
    ref_cfg = OasisConfig()
    ref_cfg.run.persist = False
    _feed(EkfComponent(ref_cfg), dive.messages, reference)
    ref = _positions(reference)

    first = EkfComponent(cfg)
    assert "no checkpoint" in first.resume_note
    before: list = []
    _feed(first, [m for m in dive.messages if m[1] <= saved_at], before)
    assert first.save_checkpoint()
    _feed(first, [m for m in dive.messages if saved_at < m[1] <= killed_at], before)  # lost with the process
    del first  # kill -9

    second = EkfComponent(cfg)
    assert second.resume_note.startswith("resumed"), second.resume_note
    after: list = []
    _feed(second, [m for m in dive.messages if m[1] >= back_at], after)
    got = _positions(after)
    assert got, "the resumed EKF publishes"
    ref_t = np.array(sorted(ref))

    def at(t: int) -> np.ndarray:  # the reference's output nearest in time (same rate, other phase)
        return ref[int(ref_t[np.argmin(np.abs(ref_t - t))])]

    common = sorted(got)
    err = np.array([np.linalg.norm(got[t][:2] - at(t)[:2]) for t in common])
    moved = np.linalg.norm(at(common[0])[:2] - ref[min(ref)][:2])
    print(
        f"EKF restart: first output {err[0]:.3f} m, max {err.max():.3f} m, last {err[-1]:.3f} m off the "
        f"uninterrupted run ({moved:.1f} m from the origin)"
    )
    # the first output after the restart is where the uninterrupted run is (a 6 s coast), never near the origin
    assert moved > 3.0 and err[0] < 0.5, (err[0], moved)
    assert float(np.max(err)) < 1.0 and float(err[-1]) < 1.0, (float(np.max(err)), float(err[-1]))
    assert second.stats.imu_gaps >= 1

    # without the checkpoint the same restart starts again at the origin: the bound above is not trivial
    fresh = EkfComponent(ref_cfg)
    out: list = []
    _feed(fresh, [m for m in dive.messages if m[1] >= back_at], out)
    first_fresh = _positions(out)[min(_positions(out))]
    assert np.linalg.norm(first_fresh[:2] - at(min(common))[:2]) > 3.0


def test_a_checkpoint_of_another_dive_is_not_resumed(dive_env, monkeypatch) -> None:
    dive = simulate(10.0, seed=1)
    ekf = EkfComponent(dive_env)
    _feed(ekf, dive.messages, [])
    assert ekf.save_checkpoint()
    monkeypatch.setenv("OASIS_DIVE_ID", "the-next-dive")
    again = EkfComponent(dive_env)
    assert not again.initialised and "test-dive" in again.resume_note
    assert "fresh start" in again.health_status()[1] or not again.initialised
