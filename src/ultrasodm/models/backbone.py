"""Frame-pair encoders: image features of each pair (I_{t-1}, I_t) of a window.

Every encoder maps a stack of grayscale frames (plus, optionally, the optical flow as extra
channels) to a feature map: (N, C_in, h, w) -> (N, C, h / s, w / s) with ``s = out_stride``, and
exposes ``out_channels`` / ``out_stride``. All are built from scratch (``weights=None``): nothing
is downloaded.

- :class:`EfficientNetEncoder` - torchvision's EfficientNet (MBConv stages), the paper's backbone.
  ``width_mult=1.0, depth_mult=1.1`` is exactly EfficientNet-B1 (``1.0, 1.0`` is B0). The stem takes
  ``in_channels`` grayscale frames instead of RGB. Truncating at ``out_stride`` 8 or 16 keeps a
  token grid at low input resolution (64 x 80 px at stride 16 gives 4 x 5 tokens).
- :class:`ResNetEncoder` - the ResNet-18 layout ([2, 2, 2, 2] torchvision ``BasicBlock``s) with a
  configurable base width; ``base_width=64`` is torchvision's resnet18 trunk (DC2-Net's backbone).
- :class:`SmallCNN` - a plain conv net, the CNN of the CNN-OF comparison row.
"""

from __future__ import annotations

from typing import Sequence

import torch
import torch.nn as nn
from torchvision.models import efficientnet as tv_efficientnet
from torchvision.models.resnet import BasicBlock

# Number of torchvision ``EfficientNet.features`` modules to keep for each output stride:
# features[0] stem (/2), [1] MBConv1 (/2), [2] (/4), [3] (/8), [4] (/16), [5] (/16), [6] (/32),
# [7] (/32), [8] the final 1x1 conv.
_EFFICIENTNET_CUT = {8: 4, 16: 6, 32: 9}


class EfficientNetEncoder(nn.Module):
    """EfficientNet trunk on grayscale frame stacks. (N, in_channels, h, w) -> (N, C, h/s, w/s)"""

    def __init__(
        self,
        in_channels: int,
        width_mult: float = 1.0,
        depth_mult: float = 1.1,
        out_stride: int = 32,
        stochastic_depth: float = 0.0,
    ):
        super().__init__()
        if out_stride not in _EFFICIENTNET_CUT:
            raise ValueError(f"out_stride must be one of {sorted(_EFFICIENTNET_CUT)}, got {out_stride}")
        setting, last_channel = tv_efficientnet._efficientnet_conf(
            "efficientnet_b1", width_mult=width_mult, depth_mult=depth_mult
        )
        net = tv_efficientnet.EfficientNet(
            setting, dropout=0.0, stochastic_depth_prob=stochastic_depth, last_channel=last_channel
        )
        features = net.features
        stem = features[0][0]
        # Grayscale stack instead of RGB: same stem, another input channel count.
        features[0][0] = nn.Conv2d(
            in_channels, stem.out_channels, stem.kernel_size, stem.stride, stem.padding, bias=False
        )
        self.features = features[: _EFFICIENTNET_CUT[out_stride]]
        if out_stride == 8:
            self.out_channels = setting[2].out_channels
        elif out_stride == 16:
            self.out_channels = setting[4].out_channels
        else:
            self.out_channels = last_channel if last_channel is not None else 4 * setting[-1].out_channels
        self.out_stride = out_stride

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.features(x)  # (N, C, h/s, w/s)


class ResNetEncoder(nn.Module):
    """ResNet-18 layout from torchvision ``BasicBlock``s. (N, in_channels, h, w) -> (N, C, h/s, w/s)"""

    def __init__(self, in_channels: int, base_width: int = 64, out_stride: int = 32):
        super().__init__()
        if out_stride not in (8, 16, 32):
            raise ValueError(f"out_stride must be 8, 16 or 32, got {out_stride}")
        w = base_width
        self.stem = nn.Sequential(
            nn.Conv2d(in_channels, w, 7, 2, 3, bias=False),
            nn.BatchNorm2d(w),
            nn.ReLU(inplace=True),
            nn.MaxPool2d(3, 2, 1),
        )  # /4
        widths = [w, 2 * w, 4 * w, 8 * w]
        n_stages = {8: 2, 16: 3, 32: 4}[out_stride]
        stages, c_in = [], w
        for k, c_out in enumerate(widths[:n_stages]):
            stride = 1 if k == 0 else 2
            stages.append(self._stage(c_in, c_out, stride))
            c_in = c_out
        self.stages = nn.Sequential(*stages)
        self.out_channels = c_in
        self.out_stride = out_stride

    @staticmethod
    def _stage(c_in: int, c_out: int, stride: int) -> nn.Sequential:
        # Two BasicBlocks, the first with a 1x1 projection when the shape changes (as torchvision).
        down = None
        if stride != 1 or c_in != c_out:
            down = nn.Sequential(nn.Conv2d(c_in, c_out, 1, stride, bias=False), nn.BatchNorm2d(c_out))
        return nn.Sequential(BasicBlock(c_in, c_out, stride, down), BasicBlock(c_out, c_out))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.stages(self.stem(x))  # (N, C, h/s, w/s)


class SmallCNN(nn.Module):
    """Stride-2 3x3 conv + BN + ReLU layers. (N, in_channels, h, w) -> (N, widths[-1], h/2^L, w/2^L)"""

    def __init__(self, in_channels: int, widths: Sequence[int] = (16, 32, 64, 64)):
        super().__init__()
        layers, c_in = [], in_channels
        for c_out in widths:
            layers += [nn.Conv2d(c_in, c_out, 3, 2, 1, bias=False), nn.BatchNorm2d(c_out), nn.ReLU(inplace=True)]
            c_in = c_out
        self.net = nn.Sequential(*layers)
        self.out_channels = c_in
        self.out_stride = 2 ** len(widths)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.net(x)


def build_encoder(kind: str, in_channels: int, arch: dict) -> nn.Module:
    """The pair encoder named by a variant's ``components.encoder`` with sizes from ``arch``."""
    if kind == "efficientnet":
        e = arch["efficientnet"]
        return EfficientNetEncoder(
            in_channels, e["width_mult"], e["depth_mult"], e["out_stride"], e["stochastic_depth"]
        )
    if kind == "resnet":
        r = arch["resnet"]
        return ResNetEncoder(in_channels, r["base_width"], r["out_stride"])
    if kind == "cnn":
        return SmallCNN(in_channels, arch["cnn"]["widths"])
    raise ValueError(f"unknown encoder {kind!r} (efficientnet, resnet, cnn)")
