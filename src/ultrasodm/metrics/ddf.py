"""Dense displacement fields (DDFs) of TUS-REC, computed in chunks of frames.

For frame i and pixel p = (x, y, 0, 1) (1-based, x = column), the DDF is (tusrec_format.md)

    D(i, p) = T . S . p - S . p        (mm, 3 components)

with T = T_{0<-i} (global DDF) or T_{i-1<-i} (local DDF). It is evaluated here as (T - I) . (S p),
which is the same number but avoids subtracting two large coordinates from each other.

A whole global DDF of a 1600-frame 480 x 640 scan is about 5.9 GB in float32, so nothing here
holds more than ``chunk_frames`` frames of it. The export of DDF files consumes these generators;
the metrics (``ultrasodm.metrics.tusrec``) reach the same pixel errors in closed form, and the
submission scorer (``ultrasodm.submission.score``) reads them back from the exported arrays, so the
tests hold the export, the closed form and these DDFs against each other.
"""

from __future__ import annotations

from typing import Iterator, Sequence

import numpy as np

from ultrasodm.core.geometry import image_points, transform_points
from ultrasodm.metrics._inputs import as_image_size, as_landmarks, as_scale, as_transforms

DDF_KINDS = ("global", "local")

# Frames per chunk: a 480 x 640 frame's DDF is 7.4 MB in float64. On the 2-core machine chunks of
# 1-4 frames ran at least as fast as larger ones (numpy is memory-bound here) and keep the peak low.
DEFAULT_CHUNK_FRAMES = 2

_EYE = np.eye(4)


def first_ddf_row(kind: str) -> int:
    # A global array (N, 4, 4) holds the identity at frame 0, which has no DDF; a local array
    # (N-1, 4, 4) holds T_{i-1<-i} for i = 1..N-1, one DDF each.
    if kind not in DDF_KINDS:
        raise ValueError(f"kind must be one of {DDF_KINDS}, got {kind!r}")
    return 1 if kind == "global" else 0


def n_ddf_frames(T, kind: str = "global") -> int:
    """Number of DDF rows of ``T``: N-1 for global (N, 4, 4) and for local (N-1, 4, 4)."""
    return int(np.shape(T)[0]) - first_ddf_row(kind)


def ddf_chunks(
    T,
    S,
    image_size: Sequence[int],
    chunk_frames: int = DEFAULT_CHUNK_FRAMES,
    *,
    kind: str = "global",
    dtype=np.float32,
) -> Iterator[tuple[slice, np.ndarray]]:
    """Yield the DDF of every frame i >= 1, ``chunk_frames`` frames at a time.

    T: global transforms T_{0<-i} (N, 4, 4) with ``kind="global"`` (frame 0 is skipped), or local
    transforms T_{i-1<-i} (N-1, 4, 4) with ``kind="local"``. S: 4x4 pixel -> mm; image_size (H, W).

    Yields ``(rows, ddf)``: ``rows`` is the slice of the full DDF array [N-1, 3, H*W] that the
    chunk fills (row r is frame r + 1), ``ddf`` is (n, 3, H*W) in ``dtype`` (float32 is the
    export format; the metrics ask for float64). Pixels run row by row (y slow, x fast).
    """
    first = first_ddf_row(kind)
    T = as_transforms(T, f"{kind} transforms", first + 1)
    S = as_scale(S)
    chunk_frames = int(chunk_frames)
    if chunk_frames < 1:
        raise ValueError(f"chunk_frames must be >= 1, got {chunk_frames}")
    points_mm = S @ image_points(as_image_size(image_size), "all")  # (4, P), image mm of frame i
    n_rows = T.shape[0] - first
    for start in range(0, n_rows, chunk_frames):
        stop = min(start + chunk_frames, n_rows)
        offset = T[first + start : first + stop] - _EYE  # (n, 4, 4): T - I
        ddf = transform_points(offset, points_mm)[:, :3, :]  # (n, 3, P); homogeneous row is 0
        yield slice(start, stop), ddf.astype(dtype, copy=False)


def landmark_ddf(
    T,
    S,
    landmarks,
    *,
    kind: str = "global",
    image_size: Sequence[int] | None = None,
    dtype=np.float32,
) -> np.ndarray:
    """DDF at the landmarks: (3, L) in mm.

    landmarks: (L, 3) rows (frame, x, y), frame counted from 0 (in 1..N-1), x and y 1-based pixels.
    Landmark l of frame f is moved by T[f] (``kind="global"``, T = T_{0<-i} of shape (N, 4, 4)) or
    by T[f-1] = T_{f-1<-f} (``kind="local"``, shape (N-1, 4, 4)). With ``image_size`` the pixels
    are also checked to lie inside the image.
    """
    first = first_ddf_row(kind)
    T = as_transforms(T, f"{kind} transforms", first + 1)
    S = as_scale(S)
    n_frames = T.shape[0] + 1 - first  # frames of the scan
    lm = as_landmarks(landmarks, n_frames, image_size)
    L = lm.shape[0]
    pixels = np.stack([lm[:, 1], lm[:, 2], np.zeros(L), np.ones(L)]).astype(np.float64)  # (4, L)
    points_mm = S @ pixels  # (4, L)
    offset = T[lm[:, 0] - 1 + first] - _EYE  # (L, 4, 4): the transform of each landmark's frame
    ddf = np.einsum("lij,jl->il", offset[:, :3, :], points_mm)  # (3, L)
    return ddf.astype(dtype, copy=False)
