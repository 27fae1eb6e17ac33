"""The EfficientNet-B0 segmenter's architecture (issue 4, item 1)."""

import pytest
import torch

from curbkit.classes import NUM_CLASSES
from curbkit.segmentation.model import STAGES, CurbSegNet, EfficientNetB0Backbone, MBConv, ModelConfig, SqueezeExcite


def test_backbone_matches_efficientnet_b0():
    b = EfficientNetB0Backbone()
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
