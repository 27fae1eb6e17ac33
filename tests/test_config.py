import pytest

from curbkit.config import ConfigError, apply_overrides, to_dict
from curbkit.segmentation.train import TrainConfig
from curbkit.sim.config import PRESETS, load_drive_config


def test_presets_resolve():
    assert load_drive_config("ci").preset == "ci"
    assert load_drive_config("default").route.length_m == pytest.approx(1500.0)
    assert to_dict(PRESETS["ci"])["route"]["n_intersections"] == 1


def test_overrides_apply_and_typos_fail():
    cfg = load_drive_config("ci", {"errors": {"camera_time_offset_s": 0.01}}, seed=3)
    assert cfg.errors.camera_time_offset_s == 0.01 and cfg.seed == 3
    with pytest.raises(
        ConfigError, match=r"unknown key 'errors.camera_time_ofset_s'.*did you mean 'camera_time_offset_s'"
    ):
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


def test_clustering_and_filter_configs_take_nested_overrides(tmp_path):
    """The methods' parameters are nested frozen dataclasses: overridable from a dict or YAML,
    a typo named with a suggestion, and ``method`` picks the parameters used."""
    from curbkit.algorithms.clustering import ClusterConfig, ClusteringError, OpticsParams
    from curbkit.algorithms.filtering import DelaunayParams, FilterError
    from curbkit.config import apply_overrides, load_overrides
    from curbkit.stages.filtering import FilterConfig

    cfg = apply_overrides(ClusterConfig(), {"method": "optics", "optics": {"max_eps": 2.0}, "voxel_m": 0.2})
    assert cfg.method_params() == OpticsParams(max_eps=2.0) and cfg.voxel_m == 0.2
    assert cfg.dbscan == ClusterConfig().dbscan  # the other methods keep their defaults
    with pytest.raises(ConfigError, match=r"unknown key 'optics.max_esp'.*did you mean 'max_eps'"):
        apply_overrides(ClusterConfig(), {"optics": {"max_esp": 2.0}})
    with pytest.raises(ConfigError, match="expects an integer"):
        apply_overrides(ClusterConfig(), {"dbscan": {"min_samples": 2.5}})
    with pytest.raises(ClusteringError, match="expected one of"):
        ClusterConfig(method="kmeans").method_params()
    p = tmp_path / "filter.yaml"
    p.write_text("delaunay: {keep_m: 0.2}\n")
    f = load_overrides(FilterConfig(), p)
    assert f.method_params() == DelaunayParams(keep_m=0.2) and to_dict(f)["delaunay"]["keep_m"] == 0.2
    p.write_text("delaunay: {keep: 0.2}\n")
    with pytest.raises(ConfigError, match=r"filter.yaml: config: unknown key 'delaunay.keep'.*did you mean 'keep_m'"):
        load_overrides(FilterConfig(), p)
    with pytest.raises(FilterError, match="expected one of"):
        FilterConfig(method="kalman").method_params()


def test_config_values_are_range_checked_where_they_are_built():
    import dataclasses

    from curbkit.algorithms.clustering import ClusterConfig
    from curbkit.config import ConfigError
    from curbkit.stages.association import AssociationConfig

    for cls, key, bad in (
        (AssociationConfig, "radius_px", -3.0),
        (AssociationConfig, "radius_px", float("nan")),
        (AssociationConfig, "max_range_m", -12.0),
        (AssociationConfig, "semantics", "modle"),
        (AssociationConfig, "chunk_frames", 0),
        (ClusterConfig, "merge_m", -2.0),
        (ClusterConfig, "rule", "center"),
        (ClusterConfig, "min_curb_points", 0),
    ):
        with pytest.raises(ConfigError, match=rf"config: {cls.__name__}\.{key}: expected"):
            dataclasses.replace(cls(), **{key: bad})
    assert AssociationConfig(max_range_m=0.0).range_limit_m is None  # 0 still switches the limit off


def test_lists_of_names_take_any_length():
    """A list of drives or sources is not a fixed-size vector: a checkpoint of nine training drives resumes."""
    cfg = apply_overrides(TrainConfig(), {"train_drives": ["a", "b", "c"], "val_drives": []})
    assert cfg.train_drives == ("a", "b", "c") and cfg.val_drives == ()
    with pytest.raises(ConfigError, match="expects a list of strings"):
        apply_overrides(TrainConfig(), {"train_drives": [1, 2]})
    with pytest.raises(ConfigError, match="expects a list of 2"):
        apply_overrides(TrainConfig(), {"image_size": [64, 128, 3]})
