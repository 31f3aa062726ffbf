"""Scenario schema: built-ins, validation errors that name the key and value, derived OASIS config."""

from __future__ import annotations

import math
import tomllib

import numpy as np
import pytest

from onboard.harness.sim.scenario import BUILTIN, ScenarioError, from_dict, load_scenario, scenario_to_toml
from onboard.frames import RigidTransform


@pytest.mark.parametrize("name", BUILTIN)
def test_builtins_load_and_round_trip(name):
    sc = load_scenario(name)
    assert sc.name == name and sc.objects
    assert from_dict(tomllib.loads(scenario_to_toml(sc))) == sc


# The paper's Table I: objects per run (class -> count), laps, and the sonar (model, masterMode):
# indoor runs 1-4 an Oculus M1200d at 2.1 MHz (mode 2), the outdoor run 5 an M750d at 750 kHz (mode 1).
TABLE_ONE = {
    "run1": (
        {
            "hand_net": 1,
            "large_hand_net": 1,
            "stairs": 2,
            "recycling_bin": 2,
            "towfish_a": 1,
            "towfish_b": 1,
            "trash_bin": 2,
            "paddle": 2,
        },
        2,
        ("M1200d", 2),
    ),
    "run2": (
        {
            "model_submarine": 1,
            "seaweed_green": 1,
            "pipe": 1,
            "towfish_a": 1,
            "star_lobster_cage": 1,
            "tire": 1,
            "hand_net": 1,
        },
        2,
        ("M1200d", 2),
    ),
    "run3": (
        {
            "round_lobster_cage": 2,
            "tire": 2,
            "pipe_anchor": 2,
            "seaweed_green": 1,
            "seaweed_blue": 1,
            "hand_net": 1,
            "towfish_a": 1,
            "towfish_b": 1,
            "star_lobster_cage": 1,
        },
        2,
        ("M1200d", 2),
    ),
    "run4": (
        {
            "round_lobster_cage": 2,
            "tire": 2,
            "pipe_anchor": 2,
            "seaweed_green": 1,
            "seaweed_blue": 1,
            "hand_net": 1,
            "towfish_a": 1,
            "towfish_b": 1,
            "star_lobster_cage": 1,
        },
        4,
        ("M1200d", 2),
    ),
    "run5": ({"fish_cage": 1, "ladder": 1, "pipe": 1, "t_slot_structure": 1}, 3, ("M750d", 1)),
}


@pytest.mark.parametrize("name", BUILTIN)
def test_table_one_contents(name):
    from collections import Counter

    from onboard.harness.sim.sonar import MODES

    classes, laps, (model, mode) = TABLE_ONE[name]
    sc = load_scenario(name)
    scored = Counter(o.cls for o in sc.objects if not o.excluded_from_score)
    assert scored == Counter(classes)
    assert sc.trajectory.laps == laps
    assert (sc.sonar.model, sc.sonar.frequency_mode) == (model, mode)
    h_deg, v_deg, freq, beam_deg, _ = MODES[(model, mode)]
    if name == "run5":  # 130 x 20 deg, 1 deg, 750 kHz, 5 Hz
        assert (h_deg, v_deg, freq, beam_deg, sc.sonar.rate_hz) == (130.0, 20.0, 750e3, 1.0, 5.0)
        assert sc.pool.shape == "circle" and math.pi * (sc.pool.diameter_m / 2) ** 2 == pytest.approx(64, abs=2)
        assert sc.fix.enabled and not sc.dvl.enabled and sc.lighting.caustics > 0
        # the paper excluded algae markings on the tank wall from its map score
        distractors = [o for o in sc.objects if o.excluded_from_score]
        assert distractors and all(o.cls == "algae_marking" and o.lean_against_wall for o in distractors)
    else:  # 60 x 12 deg, 0.4 deg, 2.1 MHz, a range the mode reaches
        assert (h_deg, v_deg, freq, beam_deg) == (60.0, 12.0, 2.1e6, 0.4)
        assert sc.sonar.range_m <= 10.0 and sc.sonar.range_resolution_m >= 0.0025
        assert sc.dvl.enabled and not any(o.excluded_from_score for o in sc.objects)


def test_wall_markings_sit_on_the_wall_above_the_floor_and_are_not_scored():
    from onboard.harness.sim.world import World

    sc = load_scenario("run5")
    world = World(sc)
    marks = [o for o in world.objects if o.class_name == "algae_marking"]
    assert marks and not any(o.scored for o in marks) and all(o.scored for o in world.objects if o not in marks)
    for o in marks:
        assert math.hypot(o.position[0], o.position[1]) == pytest.approx(sc.pool.diameter_m / 2, abs=0.15)
        assert sc.pool.depth_m - o.position[2] == pytest.approx(0.25 * sc.pool.depth_m)


def test_new_object_classes_are_as_large_as_the_real_objects():
    from onboard.harness.sim.catalog import CLASSES, class_size

    sizes = {
        n: class_size(n, 1.0, 3.0)
        for n in ("large_hand_net", "stairs", "recycling_bin", "trash_bin", "paddle", "model_submarine")
    }
    assert sizes["large_hand_net"][0] > class_size("hand_net", 1.0, 3.0)[0]  # same shape, larger
    assert (
        0.3 < sizes["stairs"][2] < 0.8 and 0.3 < sizes["recycling_bin"][2] < 0.5 and 0.5 < sizes["trash_bin"][2] < 0.8
    )
    assert 1.2 < sizes["paddle"][0] < 1.6 and 1.0 < sizes["model_submarine"][0] < 1.5
    for name in sizes:  # every primitive lies inside the nominal extent (plus a wire's width)
        sx, sy, sz = sizes[name]
        for prim in CLASSES[name].build(1.0, 3.0):
            z_top = prim.t[2] - (prim.size[2] if prim.kind != "cylinder" or prim.R[2, 2] > 0.5 else prim.size[0])
            assert -z_top <= sz + 0.02, (name, prim)


@pytest.mark.parametrize(
    "override, key",
    [
        (["sonar.beams=300"], "sonar.beams"),
        (["camera.rate_hz=-1"], "camera.rate_hz"),
        (["pool.floor='lava'"], "pool.floor"),
        (["trajectory.depth_m=2.95"], "trajectory.depth_m"),
        (["water.attenuation_rgb=[0.1, 0.2]"], "water.attenuation_rgb"),
    ],
)
def test_bad_values_name_key_and_value(override, key):
    with pytest.raises(ScenarioError) as exc:
        load_scenario("run3", override)
    assert f"'{key}'" in str(exc.value) and "run3.toml" in str(exc.value)


def test_unknown_key_and_class_and_position():
    with pytest.raises(ScenarioError, match=r"unknown scenario key 'camera.fov'.*known keys here"):
        from_dict({"camera": {"fov": 80}})
    with pytest.raises(ScenarioError, match=r"'objects\[0\].class': got 'anchor'"):
        from_dict({"objects": [{"class": "anchor"}]})
    with pytest.raises(ScenarioError, match=r"'objects\[0\]'.*outside the pool"):
        from_dict({"objects": [{"class": "tire", "north_m": 50.0}]})
    with pytest.raises(ScenarioError, match="unknown scenario 'nope'"):
        load_scenario("nope")


def test_oasis_config_matches_the_simulation():
    sc = load_scenario("run2", ['sonar.model="M750d"', "sonar.frequency_mode=1"])
    cfg = sc.oasis_config()
    assert (cfg.camera.fx, cfg.camera.width, cfg.camera.distortion) == (
        sc.camera.fx,
        sc.camera.width,
        sc.camera.distortion,
    )
    assert cfg.sonar.model == "M750d" and cfg.sonar.frequency_mode == 1 and cfg.sonar.range_m == sc.sonar.range_m
    assert load_scenario("run2").oasis_config().sonar.model == "M1200d"
    assert cfg.ekf.mode == "dvl" and load_scenario("run5").oasis_config().ekf.mode == "absolute"
    assert cfg.water.fluid_density_kgm3 == sc.water.density_kgm3
    # the optical axis points forward and down by the camera tilt; the sonar boresight by its tilt
    cam = RigidTransform.from_config(cfg.frames.body_T_camera)
    z_axis = cam.R @ np.array([0, 0, 1.0])
    assert math.degrees(math.asin(z_axis[2])) == pytest.approx(sc.camera.mount.tilt_down_deg)
    assert z_axis[0] > 0 and abs(z_axis[1]) < 1e-9
    sonar = RigidTransform.from_config(cfg.frames.body_T_sonar)
    x_axis = sonar.R @ np.array([1.0, 0, 0])
    assert math.degrees(math.asin(x_axis[2])) == pytest.approx(sc.sonar.mount.tilt_down_deg)
