"""Optical-flow stream and its attention blend with the learned image features.

The flow between consecutive frames (precomputed with OpenCV, pixels at model resolution), with the
mean flow of the recent pairs beside it when ``architecture.flow_context`` > 0, is encoded by a
small CNN onto the same grid and channel count as the image features; the two are blended per
location and channel (the paper's attention-based blending):

    alpha   = sigmoid(W_a [f_learned, f_flow])                 (1x1 conv over the concatenation)
    f_fused = alpha * f_learned + (1 - alpha) * f_flow
"""

from __future__ import annotations

import math
from typing import Sequence

import torch
import torch.nn as nn
import torch.nn.functional as F


class FlowEncoder(nn.Module):
    """Flow (N, in_channels, h, w) -> features (N, out_channels, h/s, w/s), s = ``out_stride`` (power of
    2); ``in_channels`` 4 with the flow context (the pair's flow and the recent mean flow)."""

    def __init__(self, out_channels: int, out_stride: int, widths: Sequence[int] = (8, 16, 32), in_channels: int = 2):
        super().__init__()
        n_down = int(round(math.log2(out_stride)))
        if 2**n_down != out_stride:
            raise ValueError(f"out_stride must be a power of 2, got {out_stride}")
        # One stride-2 conv per halving; the widths list is stretched/truncated to that depth.
        chans = [widths[min(k, len(widths) - 1)] for k in range(n_down)]
        layers, c_in = [], int(in_channels)
        for c in chans:
            layers += [nn.Conv2d(c_in, c, 3, 2, 1, bias=False), nn.BatchNorm2d(c), nn.ReLU(inplace=True)]
            c_in = c
        # The context channels (a mean over many pairs) are several times smaller than a pair's flow:
        # each input channel is standardised first, so the first convolution sees both at one scale.
        norm = [nn.BatchNorm2d(int(in_channels))] if in_channels > 2 else []
        self.net = nn.Sequential(*norm, *layers)
        self.project = nn.Conv2d(c_in, out_channels, 1)

    def forward(self, flow: torch.Tensor, grid: tuple[int, int]) -> torch.Tensor:
        f = self.project(self.net(flow))  # (N, C, ~h/s, ~w/s)
        if tuple(f.shape[-2:]) != tuple(grid):
            # Different rounding of odd sizes than the image encoder: resample onto its grid.
            f = F.adaptive_avg_pool2d(f, grid)
        return f  # (N, C, h', w')


class AttentionBlend(nn.Module):
    """f_fused = alpha * f_learned + (1 - alpha) * f_flow, alpha = sigmoid(W_a [f_learned, f_flow])."""

    def __init__(self, channels: int):
        super().__init__()
        self.attention = nn.Conv2d(2 * channels, channels, 1)

    def forward(self, f_learned: torch.Tensor, f_flow: torch.Tensor) -> torch.Tensor:
        alpha = torch.sigmoid(self.attention(torch.cat([f_learned, f_flow], dim=1)))  # (N, C, h', w')
        return alpha * f_learned + (1 - alpha) * f_flow
