"""Checks shared by the metric functions: turn arrays into float64 and reject bad shapes with a
one-line ``DataError`` (the caller prefixes the file or scan it came from)."""

from __future__ import annotations

from typing import Sequence

import numpy as np

from ultrasodm.core.errors import DataError


def as_transforms(T, name: str, min_frames: int = 1) -> np.ndarray:
    """float64 (N, 4, 4) with N >= min_frames and only finite values."""
    T = np.asarray(T, dtype=np.float64)
    if T.ndim != 3 or T.shape[1:] != (4, 4):
        raise DataError(f"{name}: expected shape [N,4,4], got {tuple(T.shape)}")
    if T.shape[0] < min_frames:
        raise DataError(f"{name}: needs at least {min_frames} transforms, got {T.shape[0]}")
    if not np.isfinite(T).all():
        raise DataError(f"{name}: contains NaN or infinite values")
    return T


def as_pair(T_gt, T_pred, min_frames: int = 2) -> tuple[np.ndarray, np.ndarray]:
    """Ground-truth and predicted global transforms of the same scan: both (N, 4, 4), N >= 2."""
    T_gt = as_transforms(T_gt, "T_gt", min_frames)
    T_pred = as_transforms(T_pred, "T_pred", min_frames)
    if T_gt.shape != T_pred.shape:
        raise DataError(f"T_pred has {T_pred.shape[0]} frames, T_gt has {T_gt.shape[0]}")
    return T_gt, T_pred


def as_scale(S) -> np.ndarray:
    """The 4x4 pixel -> mm matrix as float64."""
    S = np.asarray(S, dtype=np.float64)
    if S.shape != (4, 4) or not np.isfinite(S).all():
        raise DataError(f"S: expected a finite 4x4 matrix, got shape {tuple(S.shape)}")
    return S


def as_image_size(image_size: Sequence[int]) -> tuple[int, int]:
    """``(H, W)`` as two positive ints."""
    size = tuple(int(v) for v in np.asarray(image_size).ravel())
    if len(size) != 2 or min(size) < 1:
        raise DataError(f"image_size: expected (H, W) with positive entries, got {image_size!r}")
    return size  # type: ignore[return-value]


def as_landmarks(landmarks, n_frames: int, image_size: Sequence[int] | None = None) -> np.ndarray:
    """Landmark rows ``(frame, x, y)`` as int64 (L, 3): frame counted from 0 and in 1..N-1
    (landmarks never lie on the reference frame 0), x in 1..W, y in 1..H (1-based pixels)."""
    lm = np.asarray(landmarks)
    if lm.ndim != 2 or lm.shape[1] != 3:
        raise DataError(f"landmarks: expected shape [L,3] (frame, x, y), got {tuple(lm.shape)}")
    if not np.isfinite(lm).all() or not np.array_equal(lm, np.round(lm)):
        raise DataError("landmarks: frame, x and y must be whole numbers")
    lm = lm.astype(np.int64)
    frames = lm[:, 0]
    if lm.shape[0] and (frames.min() < 1 or frames.max() > n_frames - 1):
        raise DataError(
            f"landmarks: frame indices must lie in 1..{n_frames - 1} (counted from 0, never the "
            f"reference frame 0), got {frames.min()}..{frames.max()}"
        )
    if image_size is not None and lm.shape[0]:
        H, W = as_image_size(image_size)
        x, y = lm[:, 1], lm[:, 2]
        if x.min() < 1 or x.max() > W or y.min() < 1 or y.max() > H:
            raise DataError(
                f"landmarks: pixels must lie in x 1..{W}, y 1..{H} (1-based), got "
                f"x {x.min()}..{x.max()}, y {y.min()}..{y.max()}"
            )
    return lm
