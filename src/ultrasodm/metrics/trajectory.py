"""Trajectory drift metrics of the paper's Table 2, exactly as defined in metrics.md.

Frames are i = 0..N-1, frame 0 is the reference (both trajectories start there), so every mean,
max and sum below runs over i = 1..N-1. g_i, q_i are ground-truth and predicted positions (mm,
frame-0 coordinates) of one pixel of frame i: g_i = T_gt[i] S p, q_i = T_pred[i] S p.
d_i = ||g_i - q_i||; L_i = sum_{j=1..i} ||g_j - g_{j-1}|| (ground-truth path length of that point).

- DE  = mean over i >= 1 and the 4 corners of ||g_i - q_i||
- for each reference point k in {centre, (1,1), (W,1)}:
  FD_k = d_{N-1}; FDR_k = 100 FD_k / L_{N-1}; ADR_k = mean over i >= 1 with L_i >= 0.1 mm of
  100 d_i / L_i; MD_k = max d_i; SD_k = sum d_i; HD_k = symmetric Hausdorff distance between the
  sets {g_i} and {q_i}, i = 0..N-1 (no correspondence). FD, FDR, ADR, MD, SD, HD: means over k.
- MEA = mean over i >= 1 and three axes of the angle (degrees) between ground-truth and predicted
  frame axes x = unit(P(W,1) - P(1,1)), y = unit(P(centre) - mid(P(1,1), P(W,1))), z = unit(x cross y).

Options (documented variants): ``drift_points="centre"`` uses the centre only for FD..HD;
``rate_denominator="straight"`` uses ||g_i - g_0|| instead of L_i in FDR and ADR.
Undefined rates are NaN, never infinite: FDR_k when its denominator at the last frame is < 0.1 mm
(the same guard as ADR's), ADR_k when no frame passes the guard; the mean over k then uses the
points where the rate is defined (NaN if none).
"""

from __future__ import annotations

from typing import Sequence

import numpy as np
from scipy.spatial.distance import directed_hausdorff

from ultrasodm.core.geometry import image_points, transform_points
from ultrasodm.metrics._inputs import as_image_size, as_pair, as_scale

DRIFT_POINTS = ("reference", "centre")
RATE_DENOMINATORS = ("path", "straight")
MIN_PATH_MM = 0.1  # rates at frames whose denominator is shorter are skipped (metrics.md, ADR)
TRAJECTORY_KEYS = ("DE", "FD", "FDR", "ADR", "MD", "SD", "HD", "MEA")


def frame_points_mm(T: np.ndarray, S: np.ndarray, image_size: Sequence[int], which: str) -> np.ndarray:
    """Positions in frame-0 mm of the point set ``which`` of every frame: (N, 3, P)."""
    points_mm = S @ image_points(image_size, which)  # (4, P), image mm
    return transform_points(T, points_mm)[:, :3, :]  # (N, 3, P)


def hausdorff(a: np.ndarray, b: np.ndarray) -> float:
    """Symmetric Hausdorff distance between point sets a (n, 3) and b (m, 3): the larger of the
    two directed distances (scipy's exact early-break algorithm)."""
    return float(max(directed_hausdorff(a, b)[0], directed_hausdorff(b, a)[0]))


def point_drift(g: np.ndarray, q: np.ndarray, rate_denominator: str = "path") -> tuple[np.ndarray, np.ndarray]:
    """Per-frame drift and rate denominator of each point.

    g, q: (N, 3, K) ground-truth and predicted positions. Returns d (N, K) = ||g_i - q_i|| and
    L (N, K): the ground-truth path length up to frame i (``"path"``) or the straight-line
    distance ||g_i - g_0|| (``"straight"``); both are 0 at frame 0.
    """
    if rate_denominator not in RATE_DENOMINATORS:
        raise ValueError(f"rate_denominator must be one of {RATE_DENOMINATORS}, got {rate_denominator!r}")
    d = np.linalg.norm(g - q, axis=1)  # (N, K)
    if rate_denominator == "path":
        steps = np.linalg.norm(np.diff(g, axis=0), axis=1)  # (N-1, K)
        L = np.concatenate([np.zeros((1, g.shape[2])), np.cumsum(steps, axis=0)])  # (N, K)
    else:
        L = np.linalg.norm(g - g[:1], axis=1)  # (N, K)
    return d, L


def _rate_means(d: np.ndarray, L: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """FDR_k and ADR_k in % for each point k; NaN where undefined (denominator < MIN_PATH_MM)."""
    d, L = d[1:], L[1:]  # frames i >= 1, (N-1, K)
    fdr = np.where(L[-1] >= MIN_PATH_MM, 100.0 * d[-1] / np.maximum(L[-1], MIN_PATH_MM), np.nan)
    valid = L >= MIN_PATH_MM  # (N-1, K)
    rates = 100.0 * d / np.maximum(L, MIN_PATH_MM)  # the maximum only keeps skipped entries finite
    n_valid = valid.sum(axis=0)
    adr = np.where(n_valid > 0, (rates * valid).sum(axis=0) / np.maximum(n_valid, 1), np.nan)
    return fdr, adr


def _mean_defined(values: np.ndarray) -> float:
    """Mean over the defined (finite) entries; NaN when there are none."""
    values = values[np.isfinite(values)]
    return float(values.mean()) if values.size else float("nan")


def frame_axes(T: np.ndarray, S: np.ndarray, image_size: Sequence[int]) -> np.ndarray:
    """Unit axes x, y, z of every frame in frame-0 coordinates: (N, 3, 3), [:, a, :] = axis a.

    As metrics.md defines them for MEA; y is not re-orthogonalised against x, so a predicted
    matrix that is not orthonormal shows up in the angles."""
    centre, top_left, top_right = np.moveaxis(frame_points_mm(T, S, image_size, "reference"), 2, 0)  # (N, 3) each
    x = top_right - top_left
    y = centre - 0.5 * (top_left + top_right)
    z = np.cross(x, y)
    axes = np.stack([x, y, z], axis=1)  # (N, 3, 3)
    return axes / np.linalg.norm(axes, axis=2, keepdims=True)


def angle_deg(u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Angle between vectors along the last axis, in degrees. atan2(|u x v|, u . v) rather than
    arccos(u . v): arccos loses all precision for nearly parallel axes, the common case."""
    return np.degrees(np.arctan2(np.linalg.norm(np.cross(u, v), axis=-1), np.sum(u * v, axis=-1)))


def drift_curve(T_gt, T_pred, S, image_size: Sequence[int], drift_points: str = "reference") -> np.ndarray:
    """d_i, the drift of frame i averaged over the reference points (N,): the curve whose last value
    is FD; 0 at frame 0. How drift accumulates along a scan (the long-context rows' question)."""
    T_gt, T_pred = as_pair(T_gt, T_pred)
    S, image_size = as_scale(S), as_image_size(image_size)
    g = frame_points_mm(T_gt, S, image_size, drift_points)
    q = frame_points_mm(T_pred, S, image_size, drift_points)
    return np.linalg.norm(g - q, axis=1).mean(axis=1)


def trajectory_metrics(
    T_gt,
    T_pred,
    S,
    image_size: Sequence[int],
    *,
    drift_points: str = "reference",
    rate_denominator: str = "path",
) -> dict:
    """DE, FD, FDR, ADR, MD, SD, HD (mm, rates in %) and MEA (degrees) of one scan.

    T_gt, T_pred: (N, 4, 4) global transforms T_{0<-i} (image mm of frame i -> frame 0), N >= 2;
    S: 4x4 pixel -> mm matrix of the original images; image_size: (H, W) of the original images.
    ``drift_points``: "reference" (centre, (1,1), (W,1); default) or "centre".
    ``rate_denominator``: "path" (ground-truth path length; default) or "straight" (||g_i - g_0||).
    """
    if drift_points not in DRIFT_POINTS:
        raise ValueError(f"drift_points must be one of {DRIFT_POINTS}, got {drift_points!r}")
    T_gt, T_pred = as_pair(T_gt, T_pred)
    S = as_scale(S)
    image_size = as_image_size(image_size)

    # DE: the 4 corners, frames i >= 1.
    g = frame_points_mm(T_gt, S, image_size, "corners")  # (N, 3, 4)
    q = frame_points_mm(T_pred, S, image_size, "corners")
    de = float(np.linalg.norm(g[1:] - q[1:], axis=1).mean())

    # Drift of each reference point k; (N, 3, K).
    g = frame_points_mm(T_gt, S, image_size, drift_points)
    q = frame_points_mm(T_pred, S, image_size, drift_points)
    d, L = point_drift(g, q, rate_denominator)  # (N, K) each
    fdr, adr = _rate_means(d, L)
    hd = np.array([hausdorff(g[:, :, k], q[:, :, k]) for k in range(g.shape[2])])

    # MEA: frames i >= 1, three axes.
    mea = float(angle_deg(frame_axes(T_gt, S, image_size)[1:], frame_axes(T_pred, S, image_size)[1:]).mean())

    return {
        "DE": de,
        "FD": float(d[-1].mean()),
        "FDR": _mean_defined(fdr),
        "ADR": _mean_defined(adr),
        "MD": float(d[1:].max(axis=0).mean()),
        "SD": float(d[1:].sum(axis=0).mean()),
        "HD": float(hd.mean()),
        "MEA": mea,
    }
