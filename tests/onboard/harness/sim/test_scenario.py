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


def test_table_one_contents():
    run3 = [o.cls for o in load_scenario("run3").objects]
    for cls, n in {"round_lobster_cage": 2, "tire": 2, "pipe_anchor": 2, "seaweed_green": 1, "seaweed_blue": 1,
                   "hand_net": 1, "towfish_a": 1, "towfish_b": 1, "star_lobster_cage": 1}.items():
        assert run3.count(cls) == n
    assert load_scenario("run3").trajectory.laps == 2 and load_scenario("run4").trajectory.laps == 4
    run5 = load_scenario("run5")
    assert {o.cls for o in run5.objects} == {"fish_cage", "ladder", "pipe", "t_slot_structure"}
    assert run5.pool.shape == "circle" and math.pi * (run5.pool.diameter_m / 2) ** 2 == pytest.approx(64, abs=2)
    assert run5.trajectory.laps == 3 and run5.fix.enabled and not run5.dvl.enabled and run5.lighting.caustics > 0


@pytest.mark.parametrize("override, key", [
    (["sonar.beams=300"], "sonar.beams"),
    (["camera.rate_hz=-1"], "camera.rate_hz"),
    (["pool.floor='lava'"], "pool.floor"),
    (["trajectory.depth_m=2.95"], "trajectory.depth_m"),
    (["water.attenuation_rgb=[0.1, 0.2]"], "water.attenuation_rgb"),
])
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
    sc = load_scenario("run2", ['sonar.model="M1200d"', "sonar.frequency_mode=2"])
    cfg = sc.oasis_config()
    assert (cfg.camera.fx, cfg.camera.width, cfg.camera.distortion) == (sc.camera.fx, sc.camera.width, sc.camera.distortion)
    assert cfg.sonar.model == "M1200d" and cfg.sonar.frequency_mode == 2 and cfg.sonar.range_m == sc.sonar.range_m
    assert load_scenario("run2").oasis_config().sonar.model == "M750d"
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
