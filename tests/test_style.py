"""Appearance styles: apart from the geometry, reproducible, the default look unchanged, every
style rendering the same labels in a different look, a held-out style, named errors."""

import dataclasses

import numpy as np
import pytest
import yaml

from curbkit.config import ConfigError
from curbkit.io.drive import Drive
from curbkit.io.rig import default_rig
from curbkit.sim.config import PRESETS, load_drive_config
from curbkit.sim.drive import generate_drive
from curbkit.sim.sensors import FisheyeRenderer, make_scene, make_trajectory
from curbkit.sim.style import HELD_OUT, STYLES, TRAINING_STYLES, Appearance, appearance
from curbkit.sim.world import build_world


@pytest.fixture(scope="module")
def scene():
    cfg = PRESETS["ci"]
    world = build_world(cfg.route, np.random.default_rng(0))
    rig = default_rig(
        cfg.sensors.lidar_columns, cfg.sensors.camera_rate_hz, cfg.sensors.lidar_model, cfg.sensors.camera_model
    )
    truth = make_trajectory(world, cfg.sensors, rate_hz=rig.gnss.rate_hz)
    cam = next(iter(rig.cameras.values()))
    return world, make_scene(world), cam, rig.vehicle, truth.at(truth.times[len(truth.times) // 3])


def _render(scene, look=None, cfg=None):
    world, rc, cam, vehicle, pose = scene
    cfg = cfg or dataclasses.replace(PRESETS["ci"].render, shadows=False)
    r = FisheyeRenderer(rc, world, cam, vehicle, cfg, **({"appearance": look} if look is not None else {}))
    return r.render(pose, np.random.default_rng(1))


def test_a_style_seed_draws_one_look_and_the_default_ignores_it():
    assert appearance("wet", 3) == appearance("wet", 3)
    assert appearance("wet", 3) != appearance("wet", 4)
    assert appearance("wet", 3) != appearance("dusk", 3)
    assert appearance("default", 0) == dataclasses.replace(appearance("default", 7), seed=0) == Appearance()
    assert HELD_OUT in STYLES and HELD_OUT not in TRAINING_STYLES and len(TRAINING_STYLES) >= 5
    dusk = appearance("dusk", 1)
    assert 4 <= dusk.sun_elevation_deg <= 14 and dusk.light_rgb[0] > dusk.light_rgb[2]  # a low, warm sun
    assert appearance("overcast", 2).shadows is False and appearance("wet", 2).wet >= 0.4
    with pytest.raises(ValueError, match="style 'foggy'"):
        appearance("foggy")


def test_the_default_look_is_what_the_renderer_drew_before_styles(scene):
    plain, labels = _render(scene)
    styled, styled_labels = _render(scene, Appearance())
    np.testing.assert_array_equal(plain, styled)
    np.testing.assert_array_equal(labels, styled_labels)


@pytest.mark.parametrize("style", [s for s in STYLES if s != "default"])
def test_every_style_keeps_the_labels_and_changes_the_look(scene, style):
    base, labels = _render(scene)
    rgb, lab = _render(scene, appearance(style, 5))
    np.testing.assert_array_equal(lab, labels)  # the geometry is the drive's, not the style's
    changed = np.abs(rgb.astype(np.int16) - base.astype(np.int16)).mean()
    assert changed > 8, f"{style}: mean change {changed:.1f} grey levels"


def test_materials_and_light_do_what_they_say(scene):
    from curbkit.classes import CLASS_ID

    _, labels = _render(scene)
    road = labels == CLASS_ID["road"]
    dry = appearance("overcast", 9)
    wet = dataclasses.replace(dry, wet=1.0)
    # a wet road is darker where it looks down onto it (the sky's reflection grows only at grazing angles)
    assert _render(scene, wet)[0][road].mean() < _render(scene, dry)[0][road].mean()
    curb = labels == CLASS_ID["curb"]
    concrete, painted = (dataclasses.replace(Appearance(), curb_material=m) for m in ("concrete", "painted"))
    c, p = _render(scene, concrete)[0][curb].astype(float), _render(scene, painted)[0][curb].astype(float)
    assert (p[:, 0] - p[:, 2]).mean() > (c[:, 0] - c[:, 2]).mean() + 10  # red-ish stripes
    sharp = _render(scene, Appearance())[0]
    soft = _render(scene, dataclasses.replace(Appearance(), blur_px=2.0))[0]
    assert (
        np.abs(np.diff(soft.astype(float), axis=1)).mean() < 0.7 * np.abs(np.diff(sharp.astype(float), axis=1)).mean()
    )


def test_a_drive_records_its_look_and_a_bad_style_is_named(tiny_overrides, tmp_path):
    over = {**tiny_overrides, "render": {**tiny_overrides["render"], "style": "dusk", "style_seed": 2}}
    out = generate_drive(load_drive_config("ci", over), tmp_path / "dusk", progress=False)
    manifest = yaml.safe_load((out / "drive.yaml").read_text())
    assert manifest["appearance"]["style"] == "dusk" and manifest["appearance"]["seed"] == 2
    assert manifest["appearance"]["sun_elevation_deg"] == pytest.approx(appearance("dusk", 2).sun_elevation_deg)
    with Drive.open(out) as d:
        assert sum(1 for _ in d.images()) > 0
    with pytest.raises(ConfigError, match="field 'render.style': 'noir' is not a style"):
        load_drive_config("ci", {"render": {"style": "noir"}})


def test_a_styled_drive_has_a_name_of_its_own():
    from curbkit.cli import _config, build_parser
    from curbkit.paths import drive_dir

    assert drive_dir("ci", 3).name == "ci-seed3" == drive_dir("ci", 3, "default", 5).name
    assert drive_dir("ci", 3, "dusk", 2).name == "ci-seed3-dusk2"
    args = build_parser().parse_args(
        ["generate", "--preset", "ci", "--seed", "3", "--style", "wet", "--style-seed", "0"]
    )
    cfg = _config(args)
    assert (cfg.render.style, cfg.render.style_seed, cfg.seed) == ("wet", 0, 3)
    with pytest.raises(SystemExit):
        build_parser().parse_args(["generate", "--style", "noir"])
