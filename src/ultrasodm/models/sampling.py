"""Dual-stream token sampling: Farthest Point Sampling (global) and Nearest Point Sampling (local).

Candidates are the tokens of one frame pair, i.e. the cells of its feature grid, at their grid
positions (i, j). Each token carries a score: the mean image-gradient magnitude |grad I| (Sobel) of
the two frames of the pair inside that cell. Both samplers are deterministic (no random start);
ties are broken by the lower token index.

FPS (global coverage): start at the highest-gradient token, then

    p_{i+1} = argmax_{p in P \\ S_i} min_{q in S_i} ||p - q||_2

NPS (local detail): high-gradient region R_high = {p : score(p) > tau_grad}, with tau_grad =
``tau`` x the frame's mean score (relative, so a gain change does not empty the region); its local
maxima (score >= all 8 grid neighbours) are visited by decreasing score, and from each the k
nearest tokens of R_high (itself first) are taken, nearest first. If that yields fewer than m
tokens, the rest are filled by decreasing score.
"""

from __future__ import annotations

import functools

import numpy as np
import torch
import torch.nn.functional as F

_SOBEL_X = torch.tensor([[-1.0, 0.0, 1.0], [-2.0, 0.0, 2.0], [-1.0, 0.0, 1.0]]) / 8.0


def gradient_magnitude(frames: torch.Tensor) -> torch.Tensor:
    """|grad I| by Sobel filters (replicate border). (..., h, w) -> (..., h, w)"""
    shape = frames.shape
    x = frames.reshape(-1, 1, *shape[-2:]).float()
    x = F.pad(x, (1, 1, 1, 1), mode="replicate")
    kx = _SOBEL_X.to(x.device)[None, None]
    gx = F.conv2d(x, kx)
    gy = F.conv2d(x, kx.transpose(-1, -2))
    return torch.sqrt(gx**2 + gy**2).reshape(shape)


def token_scores(frames: torch.Tensor, grid: tuple[int, int]) -> torch.Tensor:
    """Gradient score of every token of every pair: frames (B, T, h, w) -> (B, T-1, H*W)."""
    g = gradient_magnitude(frames)  # (B, T, h, w)
    g = 0.5 * (g[:, :-1] + g[:, 1:])  # (B, T-1, h, w): both frames of the pair
    B, Tp = g.shape[:2]
    pooled = F.adaptive_avg_pool2d(g.flatten(0, 1)[:, None], grid)  # (B*T', 1, H, W)
    return pooled.reshape(B, Tp, grid[0] * grid[1])


def grid_points(grid: tuple[int, int]) -> torch.Tensor:
    """Token positions (i, j) of a row-major (H, W) grid: (H*W, 2) float."""
    ii, jj = torch.meshgrid(torch.arange(grid[0]), torch.arange(grid[1]), indexing="ij")
    return torch.stack([ii.reshape(-1), jj.reshape(-1)], dim=-1).float()


def farthest_point_sampling(points: torch.Tensor, m: int, start: torch.Tensor) -> torch.Tensor:
    """FPS of ``m`` of the N ``points`` (N, d), one run per start index: start (K,) -> (K, m) int64."""
    N = points.shape[0]
    if not 1 <= m <= N:
        raise ValueError(f"cannot sample {m} of {N} points")
    K = start.shape[0]
    rows = torch.arange(K)
    chosen = [start.long()]
    taken = torch.zeros(K, N, dtype=torch.bool)
    taken[rows, chosen[0]] = True
    min_dist = torch.full((K, N), float("inf"))
    for _ in range(m - 1):
        d = torch.linalg.vector_norm(points[None, :, :] - points[chosen[-1]][:, None, :], dim=-1)  # (K, N)
        min_dist = torch.minimum(min_dist, d)  # min over q in S_i of ||p - q||
        nxt = torch.argmax(min_dist.masked_fill(taken, -1.0), dim=1)  # first maximum on ties
        taken[rows, nxt] = True
        chosen.append(nxt)
    return torch.stack(chosen, dim=1)


@functools.lru_cache(maxsize=16)
def _fps_table(grid: tuple[int, int], m: int) -> torch.Tensor:
    """FPS of m tokens from every start token of a grid: (N, m). The grid's points are fixed, so
    FPS depends on its start only; looking the run up costs one index instead of m - 1 steps."""
    points = grid_points(grid)
    return farthest_point_sampling(points, m, start=torch.arange(points.shape[0]))


def _local_maxima(scores: np.ndarray, grid: tuple[int, int]) -> np.ndarray:
    """Boolean (K, N): score >= every 8-neighbour on the grid."""
    H, W = grid
    s = scores.reshape(-1, H, W)
    padded = np.pad(s, ((0, 0), (1, 1), (1, 1)), constant_values=-np.inf)
    neigh = np.stack(
        [padded[:, 1 + di : 1 + di + H, 1 + dj : 1 + dj + W] for di in (-1, 0, 1) for dj in (-1, 0, 1)],
        axis=0,
    ).max(axis=0)
    return (s >= neigh).reshape(scores.shape)


def nearest_point_sampling(
    scores: torch.Tensor, grid: tuple[int, int], m: int, k: int, tau: float = 1.0
) -> torch.Tensor:
    """NPS of ``m`` tokens per row of ``scores`` (K, N) on a row-major grid -> (K, m) int64."""
    s = scores.detach().float().cpu().numpy()
    K, N = s.shape
    if not 1 <= m <= N:
        raise ValueError(f"cannot sample {m} of {N} tokens")
    pts = grid_points(grid).numpy()
    dist = np.linalg.norm(pts[:, None, :] - pts[None, :, :], axis=-1)  # (N, N)
    # Stable sorts: equal distances / scores keep the lower token index first.
    by_distance = np.argsort(dist, axis=1, kind="stable")  # row p: tokens nearest p first
    high = s > tau * s.mean(axis=1, keepdims=True)  # R_high
    maxima = _local_maxima(s, grid) & high
    out = np.empty((K, m), dtype=np.int64)
    for r in range(K):
        order = np.argsort(-s[r], kind="stable")  # decreasing score
        picked: list[int] = []
        seen = np.zeros(N, dtype=bool)
        for p in order[maxima[r][order]]:
            near = by_distance[p][high[r][by_distance[p]]][:k]  # k nearest of R_high, p first
            for q in near:
                if not seen[q]:
                    seen[q] = True
                    picked.append(int(q))
            if len(picked) >= m:
                break
        for q in order:  # fill by decreasing score
            if len(picked) >= m:
                break
            if not seen[q]:
                seen[q] = True
                picked.append(int(q))
        out[r] = picked[:m]
    return torch.from_numpy(out).to(scores.device)


def sample_orderings(
    frames: torch.Tensor, grid: tuple[int, int], m: int, k: int, tau: float
) -> dict[str, torch.Tensor]:
    """FPS and NPS orderings of the tokens of every pair: frames (B, T, h, w) -> {"fps","nps"}: (B, T-1, m)."""
    with torch.no_grad():
        scores = token_scores(frames, grid)  # (B, T', N)
        B, Tp, N = scores.shape
        flat = scores.reshape(B * Tp, N).cpu()
        fps = _fps_table(tuple(grid), m)[torch.argmax(flat, dim=1)]  # = farthest_point_sampling(...)
        nps = nearest_point_sampling(flat, grid, m, k, tau)
    return {"fps": fps.reshape(B, Tp, m).to(frames.device), "nps": nps.reshape(B, Tp, m).to(frames.device)}
