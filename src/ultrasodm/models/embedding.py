"""Video patch embedding with 3-D positional encoding, and the contrastive motion prior.

    e_{t,i,j} = Linear(Patch(f_{t,i,j})) + PE(t, i, j)

``Patch`` cuts the feature map of pair t into p x p patches; ``Linear`` maps each flattened patch to
the model width D. A Conv2d with kernel = stride = p is exactly that linear map applied to every
non-overlapping patch, and is how it is computed. PE is a fixed sinusoidal encoding of the time
index t and the grid position (i, j) (one third of the channels each), so windows of any length
(the 3 -> 7 frame curriculum) share one encoding. t counts the pairs of the window, or, given the
windows' first pair ``start`` (``architecture.time_positions: scan``), the pairs of the scan: then a
window and the whole scan give a pair the same position, which a row predicting whole scans needs.

The motion prior (contrastive embeddings e_t = f_phi(I_t) and their DBSCAN groups, from the
upstream stages) enters as one vector per pair, added to every token of that pair:

    prior_t = W_e [e_{t-1}, e_t, e_t - e_{t-1}] + G(change_t)

with ``change_t`` = 0 (both frames in the same group), 1 (group changed: a motion-phase
boundary) or 2 (either frame is DBSCAN noise). Group labels are arbitrary per scan, so only the
change is meaningful; this is the paper's "soft prior": nothing is cut or re-ordered.
"""

from __future__ import annotations

import math

import torch
import torch.nn as nn


def sinusoid(positions: torch.Tensor, dim: int) -> torch.Tensor:
    """Standard sin/cos encoding of integer positions: (L,) -> (L, dim), dim even."""
    half = dim // 2
    freq = torch.exp(-math.log(10000.0) * torch.arange(half, dtype=torch.float32) / max(half, 1))
    angle = positions.float()[:, None] * freq[None, :]  # (L, half)
    return torch.cat([torch.sin(angle), torch.cos(angle)], dim=-1)


class PositionalEncoding3D(nn.Module):
    """PE(t, i, j) for a (T, H, W) token grid -> (T, H, W, D): sinusoids of t, i and j concatenated."""

    def __init__(self, dim: int):
        super().__init__()
        part = 2 * (dim // 6)  # even share for t and i; j takes the rest
        if part == 0:
            raise ValueError(f"model width must be >= 6 for a 3-D positional encoding, got {dim}")
        self.dims = (part, part, dim - 2 * part)

    def forward(self, T: int, H: int, W: int, device=None, start: torch.Tensor | None = None) -> torch.Tensor:
        """(T, H, W, D); with ``start`` (B,) the time index of each window's first pair: (B, T, H, W, D)."""
        d_t, d_i, d_j = self.dims
        pe_i = sinusoid(torch.arange(H), d_i)[None, :, None, :].expand(T, H, W, d_i)
        pe_j = _sinusoid_any(torch.arange(W), d_j)[None, None, :, :].expand(T, H, W, d_j)
        if start is None:
            pe_t = sinusoid(torch.arange(T), d_t)[:, None, None, :].expand(T, H, W, d_t)
            return torch.cat([pe_t, pe_i, pe_j], dim=-1).to(device)  # (T, H, W, D)
        B = start.shape[0]
        positions = start.detach().cpu().long()[:, None] + torch.arange(T)[None, :]  # (B, T)
        pe_t = sinusoid(positions.reshape(-1), d_t).view(B, T, 1, 1, d_t).expand(B, T, H, W, d_t)
        rest = torch.cat([pe_i, pe_j], dim=-1)[None].expand(B, T, H, W, d_i + d_j)
        return torch.cat([pe_t, rest], dim=-1).to(device)  # (B, T, H, W, D)


def _sinusoid_any(positions: torch.Tensor, dim: int) -> torch.Tensor:
    """Like :func:`sinusoid` but for any ``dim`` (an odd one gets one extra sine channel)."""
    out = sinusoid(positions, dim - dim % 2)
    if dim % 2:
        out = torch.cat([out, torch.sin(positions.float())[:, None]], dim=-1)
    return out


class VideoPatchEmbedding(nn.Module):
    """Feature maps (B, T', C, h', w') -> tokens e (B, T', N, D), N = (h'/p)(w'/p), plus their grid."""

    def __init__(self, in_channels: int, dim: int, patch: int = 1):
        super().__init__()
        self.patch = patch
        self.linear = nn.Conv2d(in_channels, dim, kernel_size=patch, stride=patch)  # Linear(Patch(f))
        self.pe = PositionalEncoding3D(dim)

    def forward(self, f: torch.Tensor, start: torch.Tensor | None = None) -> tuple[torch.Tensor, tuple[int, int]]:
        B, T, C, h, w = f.shape
        x = self.linear(f.flatten(0, 1))  # (B*T', D, H, W)
        D, H, W = x.shape[1:]
        x = x.view(B, T, D, H, W).permute(0, 1, 3, 4, 2)  # (B, T', H, W, D)
        x = x + self.pe(T, H, W, device=x.device, start=start).to(x.dtype)
        return x.reshape(B, T, H * W, D), (H, W)  # (B, T', N, D), row-major token grid


class PooledEmbedding(nn.Module):
    """One token per pair: global average of the feature map, Linear to D, plus PE(t, 0, 0)."""

    def __init__(self, in_channels: int, dim: int):
        super().__init__()
        self.linear = nn.Linear(in_channels, dim)
        self.pe = PositionalEncoding3D(dim)

    def forward(self, f: torch.Tensor, start: torch.Tensor | None = None) -> tuple[torch.Tensor, tuple[int, int]]:
        B, T = f.shape[:2]
        x = self.linear(f.mean(dim=(-2, -1)))  # (B, T', D)
        x = x + self.pe(T, 1, 1, device=x.device, start=start)[..., 0, 0, :].to(x.dtype)
        return x[:, :, None, :], (1, 1)  # (B, T', 1, D)


def group_change(group: torch.Tensor) -> torch.Tensor:
    """Per pair: 0 same group, 1 group changed, 2 a frame is DBSCAN noise. (B, T) -> (B, T-1) int64"""
    a, b = group[:, :-1], group[:, 1:]
    change = (a != b).long()
    return torch.where((a < 0) | (b < 0), torch.full_like(change, 2), change)


class MotionPrior(nn.Module):
    """prior_t = W_e [e_{t-1}, e_t, e_t - e_{t-1}] + G(change_t): (B, T, E), (B, T) -> (B, T-1, D)."""

    def __init__(self, embedding_dim: int, dim: int):
        super().__init__()
        self.linear = nn.Linear(3 * embedding_dim, dim)
        self.group = nn.Embedding(3, dim)

    def forward(self, embedding: torch.Tensor, group: torch.Tensor) -> torch.Tensor:
        e0, e1 = embedding[:, :-1], embedding[:, 1:]  # (B, T-1, E)
        return self.linear(torch.cat([e0, e1, e1 - e0], dim=-1)) + self.group(group_change(group))
