"""Faults in the loop (issue 11, item 4): the mapper and the applied correction in lockstep over a synthetic dive with
one fault injected between the dive and the pipeline. In each, what is sent (nav/corrected) must stay

- continuous: no step beyond the odometry's own motion plus the correction's bounded rate and 1 cm, except a
  declared (rate-limited) reset;
- consistent: NEES of the sent position against the truth below chi-square(3)'s 99 % quantile on at least 95 % of
  the samples, and the mean NEES below the 97.5 % bound of a mean of ``n`` chi-square(3) draws, with ``n`` the
  dive's duration over :data:`CORRELATION_S` (the samples of a dive are correlated: counting every sample as
  independent would make the interval far too narrow). Conservative is allowed, over-confident is not;
- never further from the truth than the odometry by more than :data:`MARGIN_M` at any time.

The dive: 1.6 laps of a 16 m x 10 m circuit at 0.5 m/s with 8 objects (150 s), camera 1 Hz, odometry 10 Hz, the
mapper on its default semantic association. About 10-15 s per case on a loaded 2-core machine (seven back-end runs).
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from scipy.stats import chi2

from onboard.config import OasisConfig
from onboard.harness import faults as F
from onboard.harness.synthetic.mapping import DiveSpec, make_dive

NS = 1_000_000_000
MARGIN_M = 0.6  # the sent error may exceed the odometry's by this much at any instant (map errors early on)
NEES_SHARE_MAX = 0.05
CORRELATION_S = 10.0  # errors of the sent position decorrelate over about this long (odometry drift, keyframes)


def _config() -> OasisConfig:
    cfg = OasisConfig()
    cfg.association = dataclasses.replace(cfg.association, method="semantic")
    return cfg


@pytest.fixture(scope="module")
def dive():
    return make_dive(
        DiveSpec(seed=2, laps=1.6, camera_rate_hz=1.0, odom_rate_hz=10.0, length_m=16.0, width_m=10.0, n_objects=8)
    )


@pytest.fixture(scope="module")
def clean_run(dive):
    return F.run_back_end(dive.messages(), _config())


def _t(dive, fraction: float) -> int:
    return dive.odometry[0][0] + int(fraction * dive.stats["duration_s"] * NS)


def _check(dive, run: F.ClosedLoopRun, label: str) -> F.SentStreamReport:
    cfg = _config()
    odo = {s: m for s, m in run.outputs["nav/odometry"]}
    rep = F.sent_stream_report(
        run.outputs["nav/corrected"],
        odo,
        lambda s: np.asarray(dive.truth_at(s).translation()),
        run.reset_stamps(),
        cfg.correction.max_translation_rate_mps,
    )
    print(f"{label}: {rep.text()}")
    assert rep.samples == len(run.outputs["nav/odometry"])  # one sent pose per odometry sample
    assert rep.steps_over_bound == 0, rep.text()  # continuous
    assert rep.declared_resets <= 1, rep.text()  # 150 s < reset_min_interval_s
    n = max(1.0, dive.stats["duration_s"] / CORRELATION_S)
    assert rep.nees_share_over_99 <= NEES_SHARE_MAX and rep.nees_mean <= chi2.ppf(0.975, 3 * n) / n, rep.text()
    assert rep.max_excess_over_odometry_m <= MARGIN_M, rep.text()  # never diverges beyond the odometry
    return rep


def test_a_clean_dive_sends_a_continuous_consistent_corrected_position(dive, clean_run):
    run = clean_run
    rep = _check(dive, run, "clean")
    assert rep.rmse_m < 0.9 * rep.rmse_odometry_m, rep.text()  # and the map does help
    assert run.correction.filter.gate.enter_count == 1 and run.correction.filter.gate.leave_count == 0


def test_one_wildly_wrong_sonar_range(dive):
    fault = F.wrong_range(_t(dive, 0.7), range_factor=3.0)
    _check(dive, F.run_back_end(F.chain(dive.messages(), [fault]), _config()), "wrong range")


def test_a_wrong_association_forced_into_the_graph(dive):
    forced = []

    def hook(mapper):
        forced.append(F.ForcedAssociation(mapper, _t(dive, 0.7)))

    run = F.run_back_end(dive.messages(), _config(), mapper_hook=hook)
    assert forced[0].forced is not None  # the fault did happen
    _check(dive, run, "wrong association")


def test_a_look_alike_confused_for_twenty_frames(dive):
    """The divergence class of the live demo: one object's measurements matched to another landmark frame after frame.
    The mapper drops the factors its estimate cannot explain (mapper.landmark_factor_reject_confidence) and the
    correction neither follows the map's excursion (the gate leaves) nor steps to it (reset_confirm_s)."""
    forced = []
    run = F.run_back_end(
        dive.messages(),
        _config(),
        mapper_hook=lambda m: forced.append(F.ForcedAssociation(m, _t(dive, 0.5), frames=20)),
    )
    assert forced[0].count == 20 and run.mapper.counters["landmark_factors_rejected"] > 0
    rep = _check(dive, run, "look-alike x20")
    assert rep.declared_resets == 0


def test_an_object_that_moves_one_metre_mid_dive(dive):
    first = dive.measurements[0][1].measurements[0].truth_id  # seen at the start, revisited on lap 2
    fault = F.moved_object(
        int(first), np.array([1.0, 0.0, 0.0]), _t(dive, 0.4), lambda s: dive.truth_at(s).rotation().matrix()
    )
    _check(dive, F.run_back_end(F.chain(dive.messages(), [fault]), _config()), "moved object")


def test_a_dvl_dropout_of_30_s(dive):
    """On the synthetic dive the EKF's output is given: the dropout is its unaided velocity error integrated for
    30 s (5 cm/s here, 1.5 m by the end) with the covariance growing to match, and the offset staying after it."""
    fault = F.odometry_drift(_t(dive, 0.6), 30.0, np.array([0.04, -0.03, 0.0]), 0.05)
    _check(dive, F.run_back_end(F.chain(dive.messages(), [fault]), _config()), "DVL dropout")


def test_a_sonar_dropout_of_30_s_then_the_camera_dark_for_60_s(dive):
    """Without the sonar no object has a range, without the camera no bearing: either way no measurement."""
    faults = [
        F.dropout(["perception/measurements"], _t(dive, 0.45), 30.0),
        F.dropout(["perception/measurements"], _t(dive, 0.45) + 40 * NS, 60.0),
    ]
    run = F.run_back_end(F.chain(dive.messages(), faults), _config())
    _check(dive, run, "sonar 30 s + camera 60 s dark")


def test_the_checks_catch_a_step_and_an_overconfident_covariance(dive, clean_run):
    """The checks themselves can fail: a 0.5 m step in the sent stream and a covariance 100x too small."""
    run = clean_run
    odo = {s: m for s, m in run.outputs["nav/odometry"]}
    sent = run.outputs["nav/corrected"]
    k = len(sent) // 2
    stepped = list(sent[:k])
    for s, m in sent[k:]:
        m = F.copy.deepcopy(m)
        m.pose.pose.position.x += 0.5
        m.pose.covariance = m.pose.covariance * 1e-2
        stepped.append((s, m))
    rep = F.sent_stream_report(stepped, odo, lambda s: np.asarray(dive.truth_at(s).translation()), set(), 0.05)
    assert rep.steps_over_bound == 1
    assert rep.nees_share_over_99 > NEES_SHARE_MAX and rep.nees_mean > chi2.ppf(0.5, 3)
