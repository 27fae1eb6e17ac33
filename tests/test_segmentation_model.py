"""The segmenter's architecture: the paper's EfficientNet-B0 and EfficientNet-Lite0 with its ImageNet weights."""

import pytest
import torch

from curbkit.classes import NUM_CLASSES
from curbkit.segmentation.model import (
    STAGES,
    Conv2dSame,
    CurbSegNet,
    EfficientNetBackbone,
    MBConv,
    ModelConfig,
    PretrainedWeightsError,
    SqueezeExcite,
    imagenet_lite0_path,
    load_imagenet_lite0,
)


def test_backbone_matches_efficientnet_b0():
    b = EfficientNetBackbone()
    n = sum(p.numel() for p in b.parameters())
    assert abs(n - 4.0e6) / 4.0e6 < 0.01, n  # EfficientNet-B0 without its classifier: 4,007,548
    blocks = [m for m in b.modules() if isinstance(m, MBConv)]
    assert len(blocks) == sum(s[3] for s in STAGES) == 16
    assert sum(isinstance(m, SqueezeExcite) for m in b.modules()) == 16, "SE in every MBConv"
    dw = [next(c for c in m.block if isinstance(c, torch.nn.Conv2d) and c.groups > 1) for m in blocks]
    assert [c.kernel_size[0] for c in dw] == [k for e, k, c, r, s in STAGES for _ in range(r)]
    feats = b.eval()(torch.zeros(1, 3, 64, 96))
    assert {s: tuple(f.shape[1:]) for s, f in feats.items()} == {
        4: (24, 16, 24),
        8: (40, 8, 12),
        16: (112, 4, 6),
        32: (1280, 2, 3),
    }


@pytest.mark.parametrize("skips", [True, False])
def test_output_is_24_channels_at_the_input_size(skips):
    m = CurbSegNet(ModelConfig(skips=skips)).eval()
    with torch.inference_mode():
        y = m(torch.zeros(2, 3, 64, 128))
    assert y.shape == (2, NUM_CLASSES, 64, 128) and NUM_CLASSES == 24
    with pytest.raises(ValueError, match="divisible by 32"):
        m(torch.zeros(1, 3, 60, 128))


def test_forward_backward_step_reduces_the_loss():
    torch.manual_seed(0)
    m = CurbSegNet(ModelConfig(drop_path=0.0))
    x = torch.randn(2, 3, 64, 64)
    target = torch.randint(0, 4, (2, 64, 64))
    opt = torch.optim.Adam(m.parameters(), lr=1e-3)
    losses = []
    for _ in range(5):
        opt.zero_grad()
        loss = torch.nn.functional.cross_entropy(m(x), target)
        loss.backward()
        opt.step()
        losses.append(loss.item())
    assert losses[-1] < losses[0]
    assert all(p.grad is not None for p in m.parameters() if p.requires_grad)


def test_lite0_is_b0_without_squeeze_excitation_with_relu6_and_same_padding():
    b = EfficientNetBackbone(kind="lite0")
    n = sum(p.numel() for p in b.parameters())
    assert abs(n - 3.371e6) / 3.371e6 < 0.01, n  # EfficientNet-Lite0 without its classifier
    assert not any(isinstance(m, SqueezeExcite) for m in b.modules())
    assert not any(isinstance(m, torch.nn.SiLU) for m in b.modules())
    assert any(isinstance(m, torch.nn.ReLU6) for m in b.modules())
    feats = b.eval()(torch.zeros(1, 3, 64, 96))
    assert {s: tuple(f.shape[1:]) for s, f in feats.items()} == {
        4: (24, 16, 24),
        8: (40, 8, 12),
        16: (112, 4, 6),
        32: (1280, 2, 3),
    }
    # TensorFlow's SAME padding: a stride-2 3x3 conv pads 0 before and 1 after on an even input
    conv = Conv2dSame(1, 1, 3, 2)
    with torch.no_grad():
        conv.weight.fill_(1.0)
        y = conv(torch.ones(1, 1, 4, 4))
    assert y.shape == (1, 1, 2, 2)
    assert y[0, 0].tolist() == [[9.0, 6.0], [6.0, 4.0]]  # the last row and column see the padding
    with pytest.raises(ValueError, match="backbone 'b1'"):
        ModelConfig(backbone="b1")


def test_imagenet_lite0_weights_load_tensor_by_tensor():
    b = EfficientNetBackbone(kind="lite0")
    before = b.stem[0].weight.detach().clone()
    assert load_imagenet_lite0(b) == 294  # every backbone tensor of the package's checkpoint; _fc left out
    published = torch.load(imagenet_lite0_path(), map_location="cpu", weights_only=True)
    torch.testing.assert_close(b.stem[0].weight, published["_conv_stem.weight"])
    torch.testing.assert_close(b.stages[6][0].block[6].weight, published["_blocks.15._project_conv.weight"])
    torch.testing.assert_close(b.head[1].running_var, published["_bn1.running_var"])
    assert not torch.equal(before, b.stem[0].weight)


def test_imagenet_weights_that_do_not_fit_get_a_named_error(tmp_path):
    with pytest.raises(PretrainedWeightsError, match="'lite0' backbone, not 'b0'"):
        load_imagenet_lite0(EfficientNetBackbone(kind="b0"))
    published = torch.load(imagenet_lite0_path(), map_location="cpu", weights_only=True)
    bad = dict(published)
    bad["_blocks.3._depthwise_conv.weight"] = torch.zeros(10, 1, 3, 3)
    torch.save(bad, tmp_path / "bad.pth")
    with pytest.raises(
        PretrainedWeightsError, match=r"bad.pth: tensor '_blocks.3._depthwise_conv.weight'.*expected shape"
    ):
        load_imagenet_lite0(EfficientNetBackbone(kind="lite0"), tmp_path / "bad.pth")
    del bad["_blocks.3._depthwise_conv.weight"]
    bad.pop("_conv_head.weight")
    torch.save(bad, tmp_path / "short.pth")
    with pytest.raises(PretrainedWeightsError, match="missing"):
        load_imagenet_lite0(EfficientNetBackbone(kind="lite0"), tmp_path / "short.pth")
    (tmp_path / "junk.pth").write_bytes(b"not a checkpoint")
    with pytest.raises(PretrainedWeightsError, match="junk.pth: not a readable torch checkpoint"):
        load_imagenet_lite0(EfficientNetBackbone(kind="lite0"), tmp_path / "junk.pth")


def test_the_cpu_engines_give_the_same_classes():
    """ONNX Runtime (the CPU default) and PyTorch give the same class images, and the fused
    upsampling + arg-max is F.interpolate's bilinear upsampling then arg-max, the same-size
    arg-max torch's (ties to the lower class)."""
    import numpy as np
    import torch.nn.functional as F

    from curbkit.segmentation.infer import Segmenter, _argmax, _upsample_argmax

    torch.manual_seed(0)
    net = CurbSegNet().eval()
    images = np.random.default_rng(0).integers(0, 255, (3, 128, 192, 3), dtype=np.uint8)
    fast = Segmenter(net, (64, 96), device="cpu", batch_size=2)
    plain = Segmenter(net, (64, 96), device="cpu", batch_size=2, engine="torch")
    assert fast.engine == "onnxruntime" and plain.engine == "torch"
    a, b = fast.predict(images), plain.predict(images)
    assert a.shape == (3, 128, 192) and np.mean(a != b) < 1e-4
    x = np.random.default_rng(1).normal(0, 1, (2, NUM_CLASSES, 37, 53)).astype(np.float32)
    want = F.interpolate(torch.from_numpy(x), size=(101, 150), mode="bilinear", align_corners=False).argmax(1)
    assert np.array_equal(_upsample_argmax(x, 101, 150), want.numpy().astype(np.uint8))
    x = np.round(x, 1)  # ties
    x[:, 7] = x[:, 2]
    assert np.array_equal(_argmax(x), torch.from_numpy(x).argmax(1).numpy().astype(np.uint8))
    with pytest.raises(ValueError, match="engine 'tensorrt'"):
        Segmenter(net, (64, 96), device="cpu", engine="tensorrt")


def test_the_onnx_graph_is_exported_once_and_a_damaged_copy_replaced(tmp_path, monkeypatch):
    """The ONNX graph is kept in the cache and read from there (exporting took 2 s in every process
    that segments); a cache file ONNX Runtime cannot read is exported and written again."""
    import numpy as np

    from curbkit.segmentation import runtime
    from curbkit.segmentation.infer import Segmenter

    torch.manual_seed(0)
    net = CurbSegNet().eval()
    cache = tmp_path / "cache" / "net.onnx"
    exports = []
    export = runtime.export_onnx
    monkeypatch.setattr(runtime, "export_onnx", lambda *a: exports.append(1) or export(*a))
    images = np.random.default_rng(0).integers(0, 255, (2, 64, 96, 3), dtype=np.uint8)
    first = Segmenter(net, (64, 96), device="cpu", onnx_cache=cache).predict(images)
    again = Segmenter(net, (64, 96), device="cpu", onnx_cache=cache).predict(images)
    assert len(exports) == 1 and cache.is_file() and np.array_equal(first, again)
    cache.write_bytes(b"not an onnx graph")
    repaired = Segmenter(net, (64, 96), device="cpu", onnx_cache=cache).predict(images)
    assert len(exports) == 2 and np.array_equal(first, repaired) and cache.read_bytes() != b"not an onnx graph"
    name = runtime.onnx_cache_path(__file__, (64, 96)).name  # named by the content, the size, torch and the opset
    assert f"-64x96-torch{torch.__version__}-opset{runtime.OPSET}.onnx" in name
