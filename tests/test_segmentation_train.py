"""Training loop, checkpoints and inference of the segmenter (issue 4, item 7)."""

import numpy as np
import pytest
import torch

from curbkit.classes import CURB
from curbkit.config import to_dict
from curbkit.segmentation import SegmenterError
from curbkit.segmentation.infer import Segmenter
from curbkit.segmentation.model import CurbSegNet, ModelConfig
from curbkit.segmentation.train import TrainConfig, confusion, load_model, save_checkpoint, scores, train

TINY = dict(
    train_drives=("ci-seed0",),
    val_drives=("ci-seed0",),
    image_size=(64, 128),
    crop=(64, 96),
    batch_size=2,
    eval_every=1000,
    eval_images=4,
    checkpoint_every=2,
    model=ModelConfig(drop_path=0.0),
)


def test_checkpoint_roundtrip_and_errors(tmp_path):
    m = CurbSegNet(ModelConfig(decoder_channels=32)).eval()
    p = tmp_path / "m.pt"
    save_checkpoint(p, m, TrainConfig(), 7, [{"step": 7, "loss": 1.0}])
    back, state = load_model(p)
    assert state["step"] == 7 and back.cfg.decoder_channels == 32
    x = torch.randn(1, 3, 64, 64)
    with torch.inference_mode():
        torch.testing.assert_close(back(x), m(x))
    # a tensor of the wrong shape is named with both shapes
    sd = m.state_dict()
    sd["classify.weight"] = torch.zeros(5, 32, 1, 1)
    torch.save({**torch.load(p, weights_only=True), "model": sd}, tmp_path / "bad.pt")
    with pytest.raises(
        SegmenterError,
        match=r"bad.pt: tensor 'classify.weight': expected shape \(24, 32, 1, 1\), found \(5, 32, 1, 1\)",
    ):
        load_model(tmp_path / "bad.pt")
    (tmp_path / "corrupt.pt").write_bytes(p.read_bytes()[:1000])
    with pytest.raises(SegmenterError, match="corrupt.pt: not a readable torch checkpoint"):
        load_model(tmp_path / "corrupt.pt")
    torch.save({"weights": sd}, tmp_path / "foreign.pt")
    with pytest.raises(SegmenterError, match="foreign.pt: field 'format'"):
        load_model(tmp_path / "foreign.pt")


def test_scores_from_a_known_confusion():
    t = np.array([[1, 1, 3, 3], [0, 0, 3, 4]])
    p = np.array([[1, 3, 3, 3], [5, 5, 3, 4]])
    s = scores(confusion(p, t))
    assert s["curb_iou"] == pytest.approx(3 / 4) and s["iou"]["road"] == pytest.approx(1 / 2)
    assert s["pixel_accuracy"] == pytest.approx(5 / 6)  # unlabeled pixels are ignored
    assert set(s["iou"]) == {"road", "curb", "sidewalk"}


def test_overfit_two_images_drives_curb_iou_up(ci_drive_dir, tmp_path):
    from curbkit.segmentation.data import build_cache, load_cache
    from curbkit.segmentation.train import _evaluate, _loss, _to_tensor

    images, labels, _ = load_cache(build_cache(ci_drive_dir, tmp_path / "c", (128, 256), progress=False))
    pick = [int(np.argmax([(lab == CURB).sum() for lab in labels]))]
    pick.append((pick[0] + len(labels) // 2) % len(labels))
    x_np, y_np = np.asarray(images[pick]), np.asarray(labels[pick])
    torch.manual_seed(0)
    model = CurbSegNet(ModelConfig(drop_path=0.0))
    opt = torch.optim.Adam(model.parameters(), lr=3e-3)
    cfg = TrainConfig()
    before = _evaluate(model, x_np, y_np, "cpu")["curb_iou"]
    x, y = _to_tensor(x_np, "cpu"), torch.from_numpy(y_np.astype(np.int64))
    for _ in range(60):
        opt.zero_grad()
        _loss(model(x), y, None, cfg).backward()
        opt.step()
    after = _evaluate(model, x_np, y_np, "cpu")["curb_iou"]
    assert after > max(0.3, before + 0.2), (before, after)


def test_training_loss_falls_and_checkpoints(tmp_path):
    ckpt = train(TrainConfig(**{**TINY, "iterations": 12, "lr": 3e-3, "warmup": 2}), tmp_path / "run", progress=False)
    _, state = load_model(ckpt)
    history = __import__("json").loads(state["history"])
    assert state["step"] == 12 and "optimizer" in state
    assert np.mean([h["loss"] for h in history[-3:]]) < np.mean([h["loss"] for h in history[:3]])


def test_training_resumes_exactly(tmp_path):
    a = train(TrainConfig(**{**TINY, "iterations": 4}), tmp_path / "straight", progress=False)
    # an interrupted 4-step run: the checkpoint of a 2-step run, relabelled with the 4-step config
    import json
    import shutil

    cfg4 = TrainConfig(**{**TINY, "iterations": 4})
    run = tmp_path / "resumed"
    run.mkdir()
    two = train(TrainConfig(**{**TINY, "iterations": 2}), tmp_path / "two", progress=False)
    st = torch.load(two, weights_only=True)
    st["train_config"] = json.dumps(to_dict(cfg4))
    torch.save(st, run / "checkpoint.pt")
    b = train(cfg4, run, progress=False)
    ma, _ = load_model(a)
    mb, _ = load_model(b)
    for (k, va), vb in zip(ma.state_dict().items(), mb.state_dict().values()):
        torch.testing.assert_close(va, vb, msg=k)
    shutil.rmtree(tmp_path / "two")


def test_segmenter_predicts_at_the_camera_resolution(ci_drive):
    seg = Segmenter(CurbSegNet(ModelConfig(decoder_channels=16)), input_size=(64, 128))
    im = next(ci_drive.images("camera_fl"))
    out = seg(im)
    assert out.shape == (640, 1024) and out.dtype == np.uint8 and out.max() < 24
    assert seg.predict(np.stack([im.image, im.image])).shape == (2, 640, 1024)
    with pytest.raises(ValueError, match="divisible by 32"):
        Segmenter(CurbSegNet(), input_size=(60, 128))
    assert CURB == 3
