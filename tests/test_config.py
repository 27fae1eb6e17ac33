import pytest

from curbkit.sim.config import PRESETS, load_drive_config

from curbkit.config import ConfigError, to_dict


def test_presets_resolve():
    assert load_drive_config("ci").preset == "ci"
    assert load_drive_config("default").route.length_m == pytest.approx(1500.0)
    assert to_dict(PRESETS["ci"])["route"]["n_intersections"] == 1


def test_overrides_apply_and_typos_fail():
    cfg = load_drive_config("ci", {"errors": {"camera_time_offset_s": 0.01}}, seed=3)
    assert cfg.errors.camera_time_offset_s == 0.01 and cfg.seed == 3
    with pytest.raises(ConfigError, match=r"unknown key 'errors.camera_time_ofset_s'.*did you mean 'camera_time_offset_s'"):
        load_drive_config("ci", {"errors": {"camera_time_ofset_s": 0.01}})
    with pytest.raises(ConfigError, match="expects a number"):
        load_drive_config("ci", {"route": {"length_m": "long"}})
    with pytest.raises(ConfigError, match="expects a list of 2"):
        load_drive_config("ci", {"route": {"curve_radius_m": [10]}})
    with pytest.raises(ConfigError, match="unknown preset"):
        load_drive_config("nope")


def test_yaml_overrides(tmp_path):
    p = tmp_path / "o.yaml"
    p.write_text("render: {shadows: false}\n")
    assert load_drive_config("ci", p).render.shadows is False
    p.write_text("render: {shadow: false}\n")
    with pytest.raises(ConfigError, match="render.shadow"):
        load_drive_config("ci", p)
