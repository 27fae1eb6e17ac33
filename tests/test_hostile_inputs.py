"""Hostile but realistic inputs (issue 17): each ends in a named error (file, field, expected, got)
or a counted skip, never a traceback or a silently wrong result; nothing finished is lost and no
process is left behind.  The whole-run cases (a corrupt image, NaN points, a pose gap, stamps out
of order or repeated) are in ``test_robustness.py``."""

from __future__ import annotations

import errno
import json
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest
import yaml
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from curbkit.cli import main
from curbkit.config import ConfigError, apply_overrides, read_yaml
from curbkit.errors import CurbkitError
from curbkit.io.artifacts import ArtifactError, Candidates, intact, read_key
from curbkit.io.files import OutputError, OutputLock, atomic_write_text, partial_path, save_npz, writing
from curbkit.io.rig import CalibrationError, Rig

REPO = Path(__file__).resolve().parents[1]


def _rig_dict() -> dict:
    return yaml.safe_load((REPO / "data" / "rig.yaml").read_text())


def _camera(d: dict) -> dict:
    return next(s for s in d["sensors"].values() if "intrinsics" in s)


# --------------------------------------------------------------------------- YAML and the rig


def test_a_key_given_twice_is_named_with_both_lines(tmp_path):
    text = (REPO / "data" / "rig.yaml").read_text()
    i = text.index("intrinsics:")
    line = text[i : text.index("\n", i)]
    indent = text[text.rindex("\n", 0, i) + 1 : i]
    bad = tmp_path / "rig.yaml"
    bad.write_text(text[: i + len(line)] + "\n" + indent + line + text[i + len(line) :])  # the same key again
    with pytest.raises(CalibrationError, match=r"rig.yaml: not valid YAML: key 'intrinsics' is given twice \(line \d+"):
        Rig.load(bad)
    over = tmp_path / "over.yaml"
    over.write_text("radius_px: 3\nradius_px: 5\n")
    with pytest.raises(ConfigError, match="key 'radius_px' is given twice"):
        read_yaml(over, ConfigError, "config overrides file")


@pytest.mark.parametrize(
    "change, field, match",
    [
        (lambda c: c["intrinsics"].__setitem__(2, 5000.0), "intrinsics", "principal point inside"),
        (lambda c: c["intrinsics"].__setitem__(0, 0.5), "intrinsics", "focal lengths between"),
        (lambda c: c["intrinsics"].__setitem__(1, c["intrinsics"][0] * 3), "intrinsics", "fu / fv"),
        (lambda c: [row.__setitem__(3, row[3] * 1000) for row in c["T_base_sensor"][:3]], "T_base_sensor", "within"),
    ],
    ids=["principal-point", "focal", "aspect", "millimetres"],
)
def test_an_implausible_camera_is_named(tmp_path, change, field, match):
    d = _rig_dict()
    change(_camera(d))
    with pytest.raises(CalibrationError, match=f"field '{field}': expected .*{match}"):
        Rig.from_dict(d, source="rig.yaml")


def test_a_lidar_far_from_the_vehicle_is_named():
    d = _rig_dict()
    lidar = next(s for s in d["sensors"].values() if s.get("type") == "lidar")
    lidar["T_base_sensor"][0][3] = 2500.0
    with pytest.raises(CalibrationError, match="T_base_sensor': expected a sensor within 20 m"):
        Rig.from_dict(d, source="rig.yaml")


_VALUES = st.one_of(
    st.none(),
    st.booleans(),
    st.integers(-(10**6), 10**6),
    st.floats(allow_nan=True, allow_infinity=True),
    st.text(max_size=5),
    st.lists(st.floats(allow_nan=True), max_size=6),
    st.dictionaries(st.text(max_size=4), st.integers(), max_size=2),
)


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    field=st.sampled_from(["intrinsics", "distortion_coeffs", "resolution", "T_base_sensor", "camera_model"]),
    value=_VALUES,
)
def test_rig_fuzz_gives_a_rig_or_a_named_error(field, value):
    """Any value in any camera field: a valid rig or a CalibrationError naming the rig file."""
    d = _rig_dict()
    _camera(d)[field] = value
    try:
        Rig.from_dict(d, source="fuzz.yaml")
    except CalibrationError as e:
        assert "fuzz.yaml" in str(e)


@settings(max_examples=150, deadline=None)
@given(
    key=st.sampled_from(["radius_px", "max_range_m", "semantics", "chunk_frames", "zbuffer_margin_m", "nope"]),
    value=_VALUES,
)
def test_config_fuzz_gives_a_config_or_a_named_error(key, value):
    from curbkit.stages.association import AssociationConfig

    try:
        cfg = apply_overrides(AssociationConfig(), {key: value})
    except ConfigError as e:
        assert key in str(e)
    else:  # what was accepted is in range
        assert cfg.radius_px > 0 and cfg.max_range_m >= 0 and cfg.chunk_frames > 0


@pytest.mark.parametrize(
    "section, values, match",
    [
        ("dbscan", {"eps": -1}, "DbscanParams.eps: expected > 0"),
        ("optics", {"min_samples": 0}, "OpticsParams.min_samples"),
        ("birch", {"threshold": 0}, "BirchParams.threshold"),
        ("agglomerative", {"linkage": "wards"}, "AgglomerativeParams.linkage: expected one of"),
    ],
)
def test_a_bad_clustering_parameter_is_named_at_start(section, values, match):
    from curbkit.algorithms.clustering import ClusterConfig

    with pytest.raises(ConfigError, match=match):
        apply_overrides(ClusterConfig(), {section: values})


def test_a_bad_filter_parameter_or_name_is_named_at_start():
    from curbkit.pipeline import PipelineConfig
    from curbkit.stages.filtering import FilterConfig

    with pytest.raises(ConfigError, match="DelaunayParams.center_m: expected >= 0"):
        apply_overrides(FilterConfig(), {"delaunay": {"center_m": -1}})
    with pytest.raises(ConfigError, match="RansacParams.degree"):
        apply_overrides(FilterConfig(), {"ransac": {"degree": 0}})
    with pytest.raises(ConfigError, match="PipelineConfig.methods: expected names from .* got 'dbscn'"):
        PipelineConfig(methods=("dbscn",))
    with pytest.raises(ConfigError, match="PipelineConfig.jobs"):
        PipelineConfig(jobs=0)


# --------------------------------------------------------------------------- outputs


def test_atomic_writes_use_unique_partials_and_leave_nothing_on_failure(tmp_path):
    a, b = partial_path(tmp_path / "x.json"), partial_path(tmp_path / "x.json")
    assert a != b and a.name.startswith(".x.json.") and str(os.getpid()) in a.name
    atomic_write_text(tmp_path / "x.json", "{}")

    class Boom(RuntimeError):
        pass

    with pytest.raises(Boom):
        from curbkit.io.files import atomic_path

        with atomic_path(tmp_path / "y.txt") as tmp:
            tmp.write_text("half")
            raise Boom
    assert sorted(p.name for p in tmp_path.iterdir()) == ["x.json"]  # no partial, no y.txt


@pytest.mark.parametrize("code, words", [(errno.ENOSPC, "no space left"), (errno.EFBIG, "file too large")])
def test_a_full_disk_names_the_file(tmp_path, code, words):
    with pytest.raises(OutputError, match=f"out.npz: cannot write candidates: {words}") as e:
        with writing(tmp_path / "out.npz", "candidates"):
            raise OSError(code, os.strerror(code))
    assert e.value.errno == code and isinstance(e.value, CurbkitError)


def test_an_unwritable_out_is_a_message_not_a_traceback(ci_drive_dir, tmp_path, capsys):
    blocker = tmp_path / "file"
    blocker.write_text("not a directory")
    rc = main(["run", "--data", str(ci_drive_dir), "--out", str(blocker / "out"), "--no-progress"])
    err = capsys.readouterr().err
    assert rc == 2 and str(blocker) in err and "Traceback" not in err


def test_a_second_run_on_one_out_is_refused_with_the_holders_pid(ci_drive_dir, tmp_path):
    out = tmp_path / "out"
    with OutputLock(out):
        run = subprocess.run(
            [sys.executable, "-m", "curbkit", "run", "--data", str(ci_drive_dir), "--out", str(out), "--no-progress"],
            capture_output=True,
            text=True,
            timeout=300,
            cwd=REPO,
        )
        assert run.returncode == 2, run.stderr[-2000:]
        assert f"in use by another curbkit run (PID {os.getpid()})" in run.stderr and "Traceback" not in run.stderr
        with OutputLock(out):  # re-entrant in the holder's own process
            pass
    with OutputLock(out):  # released
        pass
    a, b = OutputLock(out), OutputLock(out)
    a.__enter__()
    b.__enter__()
    a.__exit__(None, None, None)  # left in the other order: the last one out releases
    b.__exit__(None, None, None)
    probe = subprocess.run(
        [sys.executable, "-c", f"from curbkit.io.files import OutputLock\nwith OutputLock({str(out)!r}): pass"],
        capture_output=True,
        text=True,
        timeout=120,
        cwd=REPO,
    )
    assert probe.returncode == 0, probe.stderr[-500:]
    import pickle

    e = pickle.loads(pickle.dumps(OutputError("x: in use", errno.EBUSY)))  # as joblib returns a worker's
    assert str(e) == "x: in use" and e.errno == errno.EBUSY


def test_workers_exit_when_the_main_process_is_killed(tmp_path):
    """The branches' worker processes end within seconds of a SIGKILL of the main job (no orphans
    that go on writing artifacts)."""
    pids = tmp_path / "pids"
    script = textwrap.dedent(
        f"""
        import os, time
        from joblib import Parallel, delayed
        from curbkit.pipeline import _exit_with

        def task(parent, i):
            _exit_with(parent)
            with open({str(pids)!r}, "a") as f:
                f.write(f"{{os.getpid()}}\\n")
            time.sleep(120)
            return i

        list(Parallel(n_jobs=2)(delayed(task)(os.getpid(), i) for i in range(2)))
        """
    )
    parent = subprocess.Popen([sys.executable, "-c", script], cwd=REPO)
    try:
        deadline = time.time() + 120
        while time.time() < deadline and (not pids.exists() or len(pids.read_text().split()) < 2):
            time.sleep(0.2)
        workers = [int(p) for p in pids.read_text().split()]
        assert len(workers) == 2
        os.kill(parent.pid, signal.SIGKILL)
        parent.wait(10)
        deadline = time.time() + 10
        alive = workers
        while alive and time.time() < deadline:
            time.sleep(0.2)
            alive = [p for p in alive if _alive(p)]
        assert not alive, f"workers {alive} outlived their parent"
    finally:
        if parent.poll() is None:
            parent.kill()


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    try:  # a zombie is dead (its parent, pytest's child, is gone; init reaps it)
        return Path(f"/proc/{pid}/stat").read_text().split()[2] != "Z"
    except OSError:
        return False


# --------------------------------------------------------------------------- artifacts and checkpoints


def test_a_truncated_or_corrupt_artifact_is_detected_and_never_trusted(tmp_path):
    path = tmp_path / "candidates.npz"
    save_npz(path, {"a": np.arange(100_000, dtype=np.float64)}, {"key": "abc"})
    assert intact(path) and read_key(path) == "abc"
    raw = path.read_bytes()
    path.write_bytes(raw[: len(raw) // 2])  # truncated
    assert not intact(path) and read_key(path) is None  # the stage recomputes it
    with pytest.raises(ArtifactError, match="candidates.npz: damaged or truncated"):
        Candidates.load(path)
    flipped = bytearray(raw)
    flipped[len(raw) // 2] ^= 0xFF  # one bit pattern inside the array's bytes
    path.write_bytes(bytes(flipped))
    assert not intact(path) and read_key(path) is None


def test_a_damaged_cached_candidates_file_is_recomputed(ci_drive, tmp_path):
    from curbkit.stages.association import AssociationConfig, run_associate

    out = tmp_path / "assoc"
    cfg = AssociationConfig(semantics="oracle")
    first = run_associate(cfg, ci_drive, out, progress=False, max_frames=4)
    good = Candidates.load(first)
    raw = first.read_bytes()
    first.write_bytes(raw[: len(raw) - 200])
    again = run_associate(cfg, ci_drive, out, progress=False, max_frames=4)
    assert intact(again) and len(Candidates.load(again)) == len(good)


def test_a_checkpoint_with_other_classes_is_named(tmp_path):
    from curbkit.classes import NUM_CLASSES
    from curbkit.segmentation import SegmenterError
    from curbkit.segmentation.model import CurbSegNet, ModelConfig
    from curbkit.segmentation.train import TrainConfig, load_model, save_checkpoint

    ten = tmp_path / "ten.pt"
    save_checkpoint(ten, CurbSegNet(ModelConfig(num_classes=10, decoder_channels=8)), TrainConfig(), 0, [])
    with pytest.raises(SegmenterError, match=f"num_classes': expected {NUM_CLASSES} classes .* got a 10-class"):
        load_model(ten)
    import torch

    renamed = tmp_path / "renamed.pt"
    good = CurbSegNet(ModelConfig(decoder_channels=8))
    save_checkpoint(renamed, good, TrainConfig(), 0, [])
    state = torch.load(renamed, weights_only=True)
    state["classes"] = [f"c{i}" for i in range(NUM_CLASSES)]
    torch.save(state, renamed)
    with pytest.raises(SegmenterError, match="field 'classes': expected \\['unlabeled', 'road'"):
        load_model(renamed)


def test_a_checkpoint_of_another_backbone_is_named(tmp_path):
    import torch

    from curbkit.segmentation import SegmenterError
    from curbkit.segmentation.model import CurbSegNet, ModelConfig
    from curbkit.segmentation.train import TrainConfig, load_model, save_checkpoint

    for saved, claimed in (("b0", "lite0"), ("lite0", "b0")):
        path = tmp_path / f"{saved}.pt"
        save_checkpoint(path, CurbSegNet(ModelConfig(decoder_channels=8, backbone=saved)), TrainConfig(), 0, [])
        assert load_model(path)[0].cfg.backbone == saved
        state = torch.load(path, weights_only=True)
        state["model_config"]["backbone"] = claimed
        torch.save(state, path)
        with pytest.raises(SegmenterError, match=f"backbone' says '{claimed}'.*\\({saved}\\)"):
            load_model(path)
    state["model_config"]["backbone"] = "resnet50"
    torch.save(state, path)
    with pytest.raises(SegmenterError, match="field 'model_config'.*backbone 'resnet50'"):
        load_model(path)


def test_cli_turns_a_bad_checkpoint_into_a_message(tmp_path, capsys, ci_drive_dir):
    bad = tmp_path / "model.pt"
    bad.write_bytes(b"not a checkpoint")
    rc = main(["evaluate-segmenter", str(ci_drive_dir), "--checkpoint", str(bad), "--no-progress"])
    err = capsys.readouterr().err
    assert rc == 2 and "model.pt: not a readable torch checkpoint" in err


# --------------------------------------------------------------------------- maps


def test_a_map_in_degrees_labelled_utm_is_named(ci_drive_dir, tmp_path):
    from curbkit.io.hdmap import HDMapError, read_curbs_geojson

    doc = json.loads((ci_drive_dir / "hdmap_curbs.geojson").read_text())
    for f in doc["features"]:
        f["geometry"]["coordinates"] = [[18.0 + x * 1e-6, 59.0 + y * 1e-6] for x, y, *_ in f["geometry"]["coordinates"]]
    bad = tmp_path / "degrees.geojson"
    bad.write_text(json.dumps(doc))  # still says EPSG:32633
    with pytest.raises(
        HDMapError, match=r"degrees.geojson: field 'crs': .*look like degrees\) do not lie in EPSG:32633"
    ):
        read_curbs_geojson(bad)


def test_a_map_of_another_place_is_named_with_both_extents(ci_drive):
    from curbkit.io.hdmap import CurbLine, HDMapError
    from curbkit.io.maps import check_near_drive

    trajectory = ci_drive.poses.T_world_base[:, :3, 3]
    check_near_drive(ci_drive.curbs, trajectory, "hdmap_curbs.geojson")  # its own map is near
    far = [CurbLine(c.id, c.points_utm + [5000.0, 0.0, 0.0], c.properties) for c in ci_drive.curbs]
    with pytest.raises(
        HDMapError, match=r"hdmap_curbs.geojson: none of its \d+ curbs comes within 500 m .* trajectory x"
    ):
        check_near_drive(far, trajectory, "hdmap_curbs.geojson")
