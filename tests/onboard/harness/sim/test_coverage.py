"""Camera/sonar overlap: the built-in rigs put what the camera sees inside the sonar's aperture."""

from __future__ import annotations

import pytest

from onboard.harness.sim.core import Simulation
from onboard.harness.sim.coverage import CoverageReport, Sighting, coverage
from onboard.harness.sim.scenario import load_scenario


def test_pass_bookkeeping_on_hand_made_sightings():
    rep = CoverageReport("x", 20, gap_frames=1)
    # object 0: frames 0-4 fully visible, in the aperture at frame 3 only; object 1: frames 10, 11 (never in it),
    # then frame 14 (a new pass: the gap of 2 frames is longer than gap_frames); a cut-off sighting counts nowhere
    for f in range(5):
        rep.sightings.append(Sighting(f, 0, 900, True, f == 3, 0.0, 200))
    for f in (10, 11, 14):
        rep.sightings.append(Sighting(f, 1, 900, True, f == 14, 0.0, 200))
    rep.sightings.append(Sighting(6, 0, 900, False, True, 0.0, 470))
    assert [len(p) for p in rep.passes()] == [5, 2, 1]
    assert rep.full_pair_share == pytest.approx(2 / 8)
    assert rep.pair_share == pytest.approx(3 / 9)
    assert rep.pass_share == pytest.approx(6 / 8)  # the pass of object 0 and object 1's last one are ranged
    assert rep.passes_covered == pytest.approx(2 / 3)


@pytest.fixture(scope="module")
def run3_overlap(run3_sim):
    return coverage(run3_sim, 2.0)


def test_run3_rig_ranges_what_the_camera_sees(run3_overlap):
    rep = run3_overlap
    assert rep.visible > 500
    assert rep.full_pair_share >= 0.7  # the colleague's first rig: ~0.5
    assert rep.pass_share >= 0.9  # nearly every object the camera sees whole gets a sonar range during its pass


def test_analytic_overlap_agrees_with_rendered_masks(small_sim):
    """The sweep-friendly projection of bounding boxes and the renderer's masks give the same shares
    (run3 at 320 x 240: 100 px here are the 400 px of the full-size camera)."""
    window = dict(t0_s=20.0, t1_s=120.0, min_area_px=100)
    rendered = coverage(small_sim, 0.5, rendered=True, **window)
    analytic = coverage(small_sim, 0.5, **window)
    assert rendered.visible >= 40
    assert abs(rendered.full_pair_share - analytic.full_pair_share) < 0.12
    assert abs(rendered.pair_share - analytic.pair_share) < 0.12


def test_run2_uses_the_wide_aperture():
    sc = load_scenario("run2")
    assert (sc.sonar.model, sc.sonar.frequency_mode) == ("M750d", 1)
    assert coverage(Simulation(sc), 1.0).pass_share >= 0.85
