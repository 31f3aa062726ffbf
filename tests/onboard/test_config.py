"""The config schema: documented defaults, TOML round trip, errors that name key, value and form."""

from __future__ import annotations

import dataclasses
import tomllib
from pathlib import Path

import pytest

from onboard import config
from onboard.config import ConfigError, OasisConfig


def test_defaults_are_valid_and_documented() -> None:
    keys = config.describe_keys()
    assert len(keys) > 80
    for key, _default, _unit, doc in keys:
        assert doc, f"{key} has no doc"
    # every angle in the file is in degrees and says so in its name (docs/conventions.md)
    for key, _d, unit, _doc in keys:
        if unit == "deg":
            assert key.endswith("_deg"), key


def test_toml_round_trip_of_defaults() -> None:
    text = config.to_toml(OasisConfig())
    assert config.from_dict(tomllib.loads(text)) == OasisConfig()
    assert config.from_dict(tomllib.loads(config.to_toml(OasisConfig(), comments=False))) == OasisConfig()


def test_file_values_override_defaults(tmp_path: Path) -> None:
    p = tmp_path / "oasis.toml"
    p.write_text('[vehicle]\nid = "rov7"\n[sonar]\nrange_m = 20\n[frames.body_T_sonar]\npitch_deg = -20.0\n')
    cfg = config.load(p)
    assert cfg.vehicle.id == "rov7"
    assert cfg.sonar.range_m == 20.0 and isinstance(cfg.sonar.range_m, float)
    assert cfg.frames.body_T_sonar.pitch_deg == -20.0
    assert cfg.frames.body_T_sonar.x == OasisConfig().frames.body_T_sonar.x  # untouched keys keep defaults
    assert cfg.camera == OasisConfig().camera


@pytest.mark.parametrize(
    ("text", "fragment"),
    [
        ("[sonar]\nrange_m = -1", "'sonar.range_m': got -1, expected a number in [0.1, 200.0] (m)"),
        ("[sonar]\nbits = 12", "'sonar.bits': got 12, expected one of 8, 16"),
        ('[sonar]\nrange_m = "far"', "'sonar.range_m': got 'far'"),
        ("[camera]\ndistortion = [0.1, 0.2]", "'camera.distortion': got [0.1, 0.2], expected a list of 5 numbers"),
        ('[zenoh]\nmode = "mesh"', "'zenoh.mode': got 'mesh', expected one of 'peer', 'client', 'router'"),
        ("[sonar]\ngain_rows = 1", "'sonar.gain_rows': got 1, expected true or false"),
        (
            '[perception]\nproviders = ["cuda", "gpu"]',
            "'perception.providers[1]': got 'gpu', expected one of 'tensorrt'",
        ),
        ('[perception]\nproviders = "cuda"', "'perception.providers': got 'cuda', expected a list of 'tensorrt'"),
        ("[dvl]\nport = 1.5", "'dvl.port': got 1.5, expected an integer"),
        ("[frames.body_T_camera]\nroll_deg = 400.0", "'frames.body_T_camera.roll_deg': got 400.0"),
        ("[sonar]\nrnage_m = 5", "unknown config key 'sonar.rnage_m'"),
        ("[sonnar]\nrange_m = 5", "unknown config key 'sonnar'"),
        ("sonar = 5", "'sonar': expected a table"),
    ],
)
def test_bad_values_name_key_value_and_form(tmp_path: Path, text: str, fragment: str) -> None:
    p = tmp_path / "bad.toml"
    p.write_text(text)
    with pytest.raises(ConfigError) as err:
        config.load(p)
    assert fragment in str(err.value)
    assert str(p) in str(err.value)


def test_broken_toml_and_missing_file_are_clear(tmp_path: Path) -> None:
    p = tmp_path / "broken.toml"
    p.write_text("[sonar\nrange_m = ")
    with pytest.raises(ConfigError, match="not valid TOML"):
        config.load(p)
    with pytest.raises(ConfigError, match="cannot read config file"):
        config.load(tmp_path / "missing.toml")


def test_overrides_parse_toml_values() -> None:
    cfg = config.load(
        None, ["sonar.range_m=15", 'zenoh.connect=["tcp/10.0.0.1:7447"]', "vehicle.id=rov9", "sonar.gain_rows=true"]
    )
    assert cfg.sonar.range_m == 15.0 and cfg.vehicle.id == "rov9" and cfg.sonar.gain_rows is True
    assert cfg.zenoh.connect == ["tcp/10.0.0.1:7447"]
    with pytest.raises(ConfigError, match="expected section.key=value"):
        config.load(None, ["sonar.range_m"])


def test_env_variable_selects_the_file(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    p = tmp_path / "env.toml"
    p.write_text('[vehicle]\nid = "fromenv"\n')
    monkeypatch.setenv(config.CONFIG_ENV, str(p))
    assert config.load().vehicle.id == "fromenv"


def test_sections_are_plain_dataclasses() -> None:
    cfg = OasisConfig()
    assert dataclasses.is_dataclass(cfg.association)
    assert cfg.association.chi2_dof == 3  # the 3-D innovation's dof, not the paper's 6
