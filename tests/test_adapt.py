"""Self-training on a drive without labels: the pseudo-labels (a constructed street seen by a pinhole
camera) and the adapt stage (the tiny drive: it never reads the label images, writes a checkpoint with its
provenance, resumes, and names what a drive lacks)."""

import json
import shutil

import numpy as np
import pytest
import torch

from curbkit.algorithms.pseudo_labels import EGO, ROAD, PseudoLabelParams, map_curb_samples, pseudo_labels
from curbkit.camera.pinhole import PinholeRadtan
from curbkit.classes import CLASS_ID, CURB
from curbkit.cli import main
from curbkit.io.drive import Drive
from curbkit.io.hdmap import CurbLine
from curbkit.segmentation.adapt import AdaptConfig, AdaptError, adapt, recalibrate_batchnorm
from curbkit.segmentation.model import CurbSegNet, ModelConfig
from curbkit.segmentation.train import TrainConfig, load_model, save_checkpoint

CAM = PinholeRadtan(400.0, 400.0, 320.0, 200.0, (0.0, 0.0, 0.0, 0.0), 640, 400)
# base frame: x forward, y left, z up; the camera 1.5 m up, looking forward (camera z = base x)
T_BASE_CAM = np.array([[0, 0, 1, 0], [-1, 0, 0, 0], [0, -1, 0, 1.5], [0, 0, 0, 1]], float)
SIDEWALK = CLASS_ID["sidewalk"]


def _street(y_curb=-3.0):
    """A straight curb 3 m to the right along x (top edge 0.12 m over the road at z = 0), the trajectory on y = 0."""
    x = np.linspace(-5, 40, 46)
    curb = CurbLine("c", np.column_stack([x, np.full_like(x, y_curb), np.full_like(x, 0.12)]))
    traj = np.column_stack([x, np.zeros_like(x), np.zeros_like(x)])
    return map_curb_samples([curb], traj, 0.1)


def _labels(samples, cloud=None, pred=None, prob=None, **kw):
    shape = (200, 320)
    cloud = np.zeros((0, 3)) if cloud is None else cloud
    pred = np.full(shape, SIDEWALK, np.uint8) if pred is None else pred
    prob = np.full(shape, 0.95, np.float32) if prob is None else prob
    return pseudo_labels(
        shape, CAM, T_BASE_CAM, samples.points, samples.to_road, samples.curb, cloud, np.zeros(0, int), pred, prob,
        PseudoLabelParams(**kw),
    )  # fmt: skip


def test_pseudo_labels_of_a_street():
    s = _street()
    assert np.allclose(s.to_road[:, 1], 1.0)  # the road side of a curb on the right is +y, towards the trajectory
    lab = _labels(s)
    curb = lab == CURB
    assert 200 < curb.sum() < 4000  # a thin band of the image
    rows, cols = np.nonzero(curb)
    assert cols.mean() > 160  # the curb 3 m to the right is right of the image's centre
    road = lab == ROAD
    assert road.sum() > 100 and np.nonzero(road)[1].mean() < cols.mean()  # the road strip lies towards the middle
    band = (lab == 0) & ~curb
    assert band.sum() > 0  # an unlabeled band round the curb ...
    assert (lab == SIDEWALK).sum() > 0.5 * lab.size  # ... and the model's confident labels elsewhere
    far = _labels(s, max_range_m=8.0)
    assert 0 < (far == CURB).sum() < curb.sum()  # a shorter range labels less of the curb


def test_pseudo_labels_drop_hidden_curbs_and_keep_the_unsure_unlabeled():
    s = _street()
    # a wall of lidar returns 2 m ahead across the whole view hides the curb behind it
    yy, zz = np.meshgrid(np.linspace(-8, 8, 1600), np.linspace(-1, 3, 200))  # at 2 m, about 1 px apart
    wall = np.column_stack([np.full(yy.size, 2.0), yy.ravel(), zz.ravel()])
    assert (_labels(s, wall) == CURB).sum() < 0.05 * (_labels(s) == CURB).sum()
    unsure = _labels(s, prob=np.full((200, 320), 0.5, np.float32))
    assert not (unsure == SIDEWALK).any() and (unsure == CURB).any()  # only the map's labels where the model is unsure
    pred = np.full((200, 320), SIDEWALK, np.uint8)
    pred[150:] = EGO  # the vehicle's body in the lower part of the image hides the curb there
    ego = _labels(s, pred=pred)
    assert not (ego[150:] == CURB).any() and (ego[150:] == EGO).all()


def test_adapt_on_the_tiny_drive(tiny_drive_dir, tmp_path, monkeypatch):
    torch.manual_seed(0)
    start = tmp_path / "start.pt"
    mcfg = ModelConfig()
    save_checkpoint(start, CurbSegNet(mcfg), TrainConfig(image_size=(64, 128), model=mcfg), 0, [])
    read = []
    original = Drive._image

    def spy(self, topic, msg, with_labels):
        read.append(with_labels)
        return original(self, topic, msg, with_labels)

    monkeypatch.setattr(Drive, "_image", spy)
    cfg = AdaptConfig(iterations=3, batch_size=2, image_size=(64, 128), crop=(64, 96), warmup=1)
    out = adapt(tiny_drive_dir, tmp_path / "adapted.pt", cfg, start, progress=False)
    assert read and not any(read)  # the drive's label images were never decoded
    model, state = load_model(out)
    prov = json.loads(state["adapted"])
    assert prov["adapted_from"] == str(start) and prov["label_images_read"] is False
    assert prov["pseudo_labels"]["images"] > 0 and 0 < prov["pseudo_labels"]["curb_fraction"] < 0.2
    assert json.loads(out.with_suffix(".json").read_text())["drive"] == str(tiny_drive_dir)
    assert int(state["step"]) == 3
    stamp = out.stat().st_mtime_ns
    assert adapt(tiny_drive_dir, out, cfg, start, progress=False) == out  # a re-run: cache and checkpoint reused
    history = json.loads(torch.load(out, weights_only=True)["history"])
    assert history[-1]["step"] == 3 and out.stat().st_mtime_ns >= stamp


def test_adapt_names_what_a_drive_lacks(tiny_drive_dir, tmp_path, capsys):
    bare = tmp_path / "no-map"
    shutil.copytree(tiny_drive_dir, bare)
    (bare / "hdmap_curbs.geojson").unlink()
    with pytest.raises(AdaptError, match="needs an HD map with curbs"):
        adapt(bare, tmp_path / "x.pt", AdaptConfig(iterations=1), progress=False)
    assert main(["adapt", "--data", str(bare), "--out", str(tmp_path / "x.pt"), "--no-progress"]) != 0
    assert "HD map" in capsys.readouterr().err
    with pytest.raises(Exception, match="iterations"):
        AdaptConfig(iterations=-1)


def _bn_buffers(model):
    return {k: v.clone() for k, v in model.state_dict().items() if k.endswith(("running_mean", "running_var"))}


def test_batchnorm_recalibration_learns_the_look_not_the_weights():
    """AdaBN: the running statistics follow the new images (a darker, bluer look), the weights do
    not move, and the first layer's means are those of the images whatever the batch size (a
    cumulative mean over equal batches)."""
    torch.manual_seed(0)
    model = CurbSegNet(ModelConfig())
    weights = {k: v.clone() for k, v in model.named_parameters()}
    before = _bn_buffers(model)
    rng = np.random.default_rng(0)
    dark = (rng.random((6, 64, 96, 3)) * 60 + [0, 0, 80]).astype(np.uint8)
    assert recalibrate_batchnorm(model, dark, batch=2) > 10 and not model.training
    after = _bn_buffers(model)
    assert all(torch.equal(v, dict(model.named_parameters())[k]) for k, v in weights.items())
    assert max((after[k] - before[k]).abs().max().item() for k in before) > 0.1
    again = CurbSegNet(ModelConfig())
    again.load_state_dict({**model.state_dict(), **before})
    recalibrate_batchnorm(again, dark, batch=3)
    first = next(k for k in after if k.endswith("running_mean"))
    assert torch.allclose(_bn_buffers(again)[first], after[first], atol=1e-5)


def test_adapt_with_no_steps_recalibrates_only(tiny_drive_dir, tmp_path):
    """``iterations=0``: the checkpoint is the start with the drive's batch-norm statistics, no pseudo-labels built."""
    torch.manual_seed(0)
    start = tmp_path / "start.pt"
    mcfg = ModelConfig()
    save_checkpoint(start, CurbSegNet(mcfg), TrainConfig(image_size=(64, 128), model=mcfg), 0, [])
    cfg = AdaptConfig(iterations=0, image_size=(64, 128), crop=(64, 96))
    out = adapt(tiny_drive_dir, tmp_path / "bn.pt", cfg, start, progress=False)
    a, b = load_model(start)[0], load_model(out)[0]
    assert all(torch.equal(x, y) for x, y in zip(a.parameters(), b.parameters()))
    ka, kb = _bn_buffers(a), _bn_buffers(b)
    assert max((ka[k] - kb[k]).abs().max().item() for k in ka) > 1e-3
    assert not list((tmp_path / "bn.pt.work").glob("pseudo-*"))


def test_a_model_that_sees_the_curb_draws_its_extent():
    """``agree_px``: where the model sees a curb near the map's, the pseudo-curb is the model's
    (the map's drawn face and top are wider than the stone); where it sees none (it missed the
    curb), the map's stays."""
    samples = _street()
    drawn = _labels(samples, agree_px=0) == CURB
    cols, rows = np.flatnonzero(drawn.any(0)), np.flatnonzero(drawn.any(1))
    mid = (cols[0] + cols[-1]) // 2
    seen = drawn.copy()
    seen[:, :mid] = False  # the model sees the far half of the curb only ...
    seen[: rows[len(rows) // 2]] = False  # ... and only the lower rows of it
    pred = np.where(seen, CURB, SIDEWALK).astype(np.uint8)
    lab = _labels(samples, pred=pred, agree_px=3) == CURB
    near, far = np.s_[:, mid + 10 :], np.s_[:, : mid - 10]
    assert (lab[near] >= seen[near]).all() and (lab[near] <= (seen | drawn)[near]).all()
    assert lab[near].sum() < drawn[near].sum()  # the map's wider drawing gave way to the model's
    assert (lab[far] == drawn[far]).all() and lab[far].any()  # missed there: the map's curb stays
