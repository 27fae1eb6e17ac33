"""The paper's segmenter: an EfficientNet-B0 backbone (Table I) with a light decoder, in plain torch.

Backbone, exactly Table I (Tan & Le 2019): a 3x3 stem (32 ch, stride 2) and seven stages of
MBConv blocks (expansion, kernel, channels, repeats, first stride)::

    MBConv1 k3  16 x1 s1 | MBConv6 k3 24 x2 s2 | MBConv6 k5 40 x2 s2 | MBConv6 k3 80 x3 s2
    MBConv6 k5 112 x3 s1 | MBConv6 k5 192 x4 s2 | MBConv6 k3 320 x1 s1

every block with squeeze-and-excitation (ratio 0.25 of the block's input channels), swish
(SiLU) activations, batch norm, a residual connection where shapes allow, and optional
stochastic depth; then EfficientNet's 1x1 conv to 1280 channels.  That is 4.0M parameters,
EfficientNet-B0 without its classifier.

Head: a small feature-pyramid decoder.  The stride-32 features and (``skips=True``) the
stride-16, -8 and -4 stage outputs are projected to ``decoder_channels``, upsampled
bilinearly and summed, refined by a 3x3 conv, classified into 24 channels (the class list
of :mod:`curbkit.classes`; ids 16-23 are reserved and never appear in the built-in drive's
labels), and upsampled bilinearly to the input size.  The skips matter for the thin curb class:
at stride 32 a curb is a fraction of a feature cell.  Any input size divisible by 32 works.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import nn

from curbkit.classes import NUM_CLASSES

__all__ = ["STAGES", "MBConv", "EfficientNetB0Backbone", "CurbSegNet", "ModelConfig"]

# (expansion, kernel, out channels, repeats, first stride): Table I rows 2-8
STAGES: tuple[tuple[int, int, int, int, int], ...] = (
    (1, 3, 16, 1, 1),
    (6, 3, 24, 2, 2),
    (6, 5, 40, 2, 2),
    (6, 3, 80, 3, 2),
    (6, 5, 112, 3, 1),
    (6, 5, 192, 4, 2),
    (6, 3, 320, 1, 1),
)


def _bn(c: int) -> nn.BatchNorm2d:
    return nn.BatchNorm2d(c, eps=1e-3, momentum=0.1)


class SqueezeExcite(nn.Module):
    def __init__(self, channels: int, squeeze: int):
        super().__init__()
        self.reduce = nn.Conv2d(channels, squeeze, 1)
        self.expand = nn.Conv2d(squeeze, channels, 1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        s = F.adaptive_avg_pool2d(x, 1)
        return x * torch.sigmoid(self.expand(F.silu(self.reduce(s))))


class MBConv(nn.Module):
    """Mobile inverted bottleneck: expand 1x1 -> depthwise kxk -> SE -> project 1x1 (+ residual)."""

    def __init__(
        self,
        c_in: int,
        c_out: int,
        expansion: int,
        kernel: int,
        stride: int,
        se_ratio: float = 0.25,
        drop_path: float = 0.0,
    ):
        super().__init__()
        mid = c_in * expansion
        layers: list[nn.Module] = []
        if expansion != 1:
            layers += [nn.Conv2d(c_in, mid, 1, bias=False), _bn(mid), nn.SiLU()]
        layers += [
            nn.Conv2d(mid, mid, kernel, stride, kernel // 2, groups=mid, bias=False),
            _bn(mid),
            nn.SiLU(),
            SqueezeExcite(mid, max(1, int(c_in * se_ratio))),
            nn.Conv2d(mid, c_out, 1, bias=False),
            _bn(c_out),
        ]
        self.block = nn.Sequential(*layers)
        self.residual = stride == 1 and c_in == c_out
        self.drop_path = drop_path

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        y = self.block(x)
        if not self.residual:
            return y
        if self.training and self.drop_path > 0:  # stochastic depth, per sample
            keep = torch.rand(x.shape[0], 1, 1, 1, device=x.device) >= self.drop_path
            y = y * keep / (1.0 - self.drop_path)
        return x + y


class EfficientNetB0Backbone(nn.Module):
    """Table I's backbone; ``forward`` returns the features at strides 4, 8, 16 and 32."""

    def __init__(self, drop_path: float = 0.0):
        super().__init__()
        self.stem = nn.Sequential(nn.Conv2d(3, 32, 3, 2, 1, bias=False), _bn(32), nn.SiLU())
        blocks_total = sum(r for *_, r, _ in STAGES)
        stages, c_in, k = [], 32, 0
        for expansion, kernel, c_out, repeats, stride in STAGES:
            blocks = []
            for i in range(repeats):
                blocks.append(
                    MBConv(
                        c_in, c_out, expansion, kernel, stride if i == 0 else 1, drop_path=drop_path * k / blocks_total
                    )
                )
                c_in = c_out
                k += 1
            stages.append(nn.Sequential(*blocks))
        self.stages = nn.ModuleList(stages)
        self.head = nn.Sequential(nn.Conv2d(320, 1280, 1, bias=False), _bn(1280), nn.SiLU())
        self.channels = {4: 24, 8: 40, 16: 112, 32: 1280}

    def forward(self, x: torch.Tensor) -> dict[int, torch.Tensor]:
        x = self.stem(x)
        feats = {}
        for i, stage in enumerate(self.stages):
            x = stage(x)
            if i == 1:
                feats[4] = x
            elif i == 2:
                feats[8] = x
            elif i == 4:
                feats[16] = x
        feats[32] = self.head(x)
        return feats


@dataclass(frozen=True)
class ModelConfig:
    num_classes: int = NUM_CLASSES
    decoder_channels: int = 64
    skips: bool = True  # the stride-4/8/16 skip connections of the decoder
    drop_path: float = 0.1


class CurbSegNet(nn.Module):
    """EfficientNet-B0 + decoder -> per-pixel logits ``(B, num_classes, H, W)`` at the input size."""

    def __init__(self, cfg: ModelConfig = ModelConfig()):
        super().__init__()
        self.cfg = cfg
        self.backbone = EfficientNetB0Backbone(cfg.drop_path)
        d = cfg.decoder_channels
        strides = (4, 8, 16, 32) if cfg.skips else (32,)
        self.lateral = nn.ModuleDict({str(s): nn.Conv2d(self.backbone.channels[s], d, 1) for s in strides})
        self.refine = nn.Sequential(nn.Conv2d(d, d, 3, padding=1, bias=False), _bn(d), nn.SiLU())
        self.classify = nn.Conv2d(d, cfg.num_classes, 1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        h, w = x.shape[-2:]
        if h % 32 or w % 32:
            raise ValueError(f"CurbSegNet: input size {h}x{w} must be divisible by 32")
        feats = self.backbone(x)
        y = None
        for s in sorted((int(k) for k in self.lateral), reverse=True):
            z = self.lateral[str(s)](feats[s])
            y = z if y is None else z + F.interpolate(y, size=z.shape[-2:], mode="bilinear", align_corners=False)
        y = self.classify(self.refine(y))
        return F.interpolate(y, size=(h, w), mode="bilinear", align_corners=False)
