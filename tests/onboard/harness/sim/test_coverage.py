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
    assert rep.part_pass_share == pytest.approx(6 / 8)  # a centre in the aperture counts as a part in it
    # object 1's first pass: a part of it (not its centre) in the aperture at frame 11 covers that pass too
    rep.sightings[6].part_in_aperture = True
    assert (rep.sightings[6].obj, rep.sightings[6].frame) == (1, 11)
    assert rep.part_pass_share == pytest.approx(8 / 8) and rep.pass_share == pytest.approx(6 / 8)


@pytest.fixture(scope="module")
def run3_overlap(run3_sim):
    return coverage(run3_sim, 2.0)


def test_run3_rig_ranges_what_the_camera_sees(run3_overlap):
    """Table I's indoor rig: the M1200d at 2.1 MHz, 60 x 12 deg, tilted 16 deg down (run1.toml [sonar]).

    A 12 deg fan 1.4 m above the floor meets it only between ~3.5 m (lower edge, 22 deg down) and ~7.9 m
    (upper edge, 10 deg down) ahead, while the camera (80 x 64 deg) sees an object on the floor whole from
    further away down to below the vehicle's nose, and 10 deg further to each side than the sonar's +-30 deg.
    So the object's centre is inside the fan in only about half the frames that show it whole: of Run 3's fully
    visible (frame, object) pairs 61 % have the centre within +-6 deg of the boresight and 87 % within +-30 deg
    of bearing, together 49 % (the same sightings gave 70 % through the earlier 20 deg fan, the old threshold).
    No single tilt does much better (10-22 deg: 0.29-0.56 on Run 3; 16 deg is the best for Runs 1-3 together).
    """
    rep = run3_overlap
    assert rep.visible > 500
    # the old 20 deg fan's 0.7 scaled by the aperture, 0.7 x 12 / 20 (elevations spread evenly over the band);
    # measured 0.49, above it because the sightings crowd near the boresight
    assert rep.full_pair_share >= 0.42
    # by the centre alone 14 % of the pairs belong to passes that never put the centre in the fan: objects
    # first seen whole already nearer than the fan's floor footprint (after a corner, 2-3.5 m away, 7-24 deg
    # below the boresight) and objects across the pool at 31-37 deg bearing. 0.83-0.86 at any tilt of 10-22 deg.
    assert rep.pass_share >= 0.8
    # what mapping needs: the fusion ranges another part of the mask when the centroid ray misses the fan
    # (onboard/nav/fusion.py), so some part of nearly every object seen whole is in the fan during its pass
    assert rep.part_pass_share >= 0.9  # 0.96 measured; the earlier wide 130 x 20 deg fan: 0.97 by the centre alone


def test_analytic_overlap_agrees_with_rendered_masks(small_sim):
    """The sweep-friendly projection of bounding boxes and the renderer's masks give the same shares
    (run3 at 320 x 240: 100 px here are the 400 px of the full-size camera)."""
    window = dict(t0_s=20.0, t1_s=120.0, min_area_px=100)
    rendered = coverage(small_sim, 0.5, rendered=True, **window)
    analytic = coverage(small_sim, 0.5, **window)
    assert rendered.visible >= 40
    assert abs(rendered.full_pair_share - analytic.full_pair_share) < 0.12
    assert abs(rendered.pair_share - analytic.pair_share) < 0.12


def test_run5_wide_aperture_ranges_the_scored_objects():
    """Table I's outdoor run uses the M750d's wide 130 x 20 deg mode: every scored object seen whole has its
    centre in the fan during its pass (the algae markings on the tank wall, above the fan, are distractors
    the paper left out of its map score, and are left out here too)."""
    sim = Simulation(load_scenario("run5"))
    assert (sim.scenario.sonar.model, sim.scenario.sonar.frequency_mode) == ("M750d", 1)
    rep = coverage(sim, 1.0)
    scored = CoverageReport(
        rep.scenario, rep.frames, [s for s in rep.sightings if sim.objects[s.obj].scored], rep.gap_frames
    )
    assert scored.visible >= 50
    assert scored.pass_share >= 0.9  # 1.0 measured
