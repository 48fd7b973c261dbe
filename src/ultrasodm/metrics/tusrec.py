"""The TUS-REC challenge metrics (metrics.md, "Official TUS-REC metrics"), in millimetres.

    GPE = mean over i = 1..N-1 and all H*W pixels p of || D_G^gt(i, p) - D_G^pred(i, p) ||
    LPE = the same with local DDFs (T_{i-1<-i})
    GLE, LLE = the same over the scan's landmarks (global / local)

TUS-REC2025 normalisation, per scan: ``X_score = 1 - X / X_identity`` where ``X_identity`` is the
error of predicting identity transforms (all-zero DDFs), i.e. the mean length of the ground-truth
DDF. A perfect prediction scores 1, predicting "no motion" scores 0. ``final_score`` is the mean of
the four scores; for a scan without landmarks it is the mean of ``GPE_score`` and ``LPE_score``
(the landmark keys are then absent). A score is NaN when the ground truth does not move at all
(``X_identity = 0``), and so is ``final_score``.

Memory: the pixel errors are formed ``chunk_frames`` frames at a time (``_pixel_errors``), so a
1600-frame 480 x 640 scan is scored in well under 1.5 GB (its full DDFs would be ~24 GB).
"""

from __future__ import annotations

from typing import Sequence

import numpy as np

from ultrasodm.core.geometry import global_to_local, image_points
from ultrasodm.metrics._inputs import as_image_size, as_landmarks, as_pair, as_scale
from ultrasodm.metrics.ddf import DEFAULT_CHUNK_FRAMES, first_ddf_row, landmark_ddf

SCORED = ("GPE", "GLE", "LPE", "LLE")

_EYE = np.eye(4)


def _pixel_errors(T_gt, T_pred, S, image_size, chunk_frames, kind) -> tuple[float, float]:
    """(mean ||D_gt - D_pred||, mean ||D_gt||) over all DDF frames and pixels.

    Both are means of ||A (S p)|| with A = (T_gt - T_pred)[:3] or (T_gt - I)[:3] (ddf.py: D = (T - I) S p),
    and a pixel p = (x, y, 0, 1) lies in the image plane, so S p = S_xy1 z with z = (x, y, 1) and
    ||A S p||^2 = z^T M z, M = (A S_xy1)^T (A S_xy1): six coefficients per frame against six fixed
    pixel grids (x^2, y^2, 1, 2xy, 2x, 2y) instead of two 3 x H*W DDFs per frame. ~4x faster than
    differencing the DDFs of ``ddf_chunks``, which a test compares it with (the quadratic form's
    rounding near a zero-error pixel is ~1e-8 of the mean error, far below the printed digits)."""
    first = first_ddf_row(kind)  # a global array holds the identity at frame 0
    T_gt = np.asarray(T_gt, dtype=np.float64)[first:, :3, :]
    T_pred = np.asarray(T_pred, dtype=np.float64)[first:, :3, :]
    S_xy1 = as_scale(S)[:, [0, 1, 3]]  # (4, 3): the z = 0 plane's columns
    grids = _quadratic_grids(as_image_size(image_size))  # (6, P)
    error_sum = _sum_of_norms(T_gt - T_pred, S_xy1, grids, chunk_frames)
    identity_sum = _sum_of_norms(T_gt - _EYE[:3], S_xy1, grids, chunk_frames)
    count = T_gt.shape[0] * grids.shape[1]
    return error_sum / count, identity_sum / count


def _quadratic_grids(image_size: tuple[int, int]) -> np.ndarray:
    """(6, H*W): x^2, y^2, 1, 2xy, 2x, 2y of every 1-based pixel, in ``image_points`` order."""
    x, y = image_points(image_size, "all")[:2]
    return np.stack([x * x, y * y, np.ones_like(x), 2 * x * y, 2 * x, 2 * y])


def _sum_of_norms(A, S_xy1, grids, chunk_frames) -> float:
    """Sum over frames i and pixels p of ||A_i S p|| for A: (n, 3, 4), ``chunk_frames`` frames at a time."""
    B = A @ S_xy1  # (n, 3, 3): pixel (x, y, 1) -> mm offset
    M = np.einsum("nki,nkj->nij", B, B)  # (n, 3, 3), symmetric
    coefficients = np.stack([M[:, 0, 0], M[:, 1, 1], M[:, 2, 2], M[:, 0, 1], M[:, 0, 2], M[:, 1, 2]], axis=1)
    total = 0.0
    for start in range(0, coefficients.shape[0], chunk_frames):
        squared = coefficients[start : start + chunk_frames] @ grids  # (n, P)
        # rounding can leave a zero-error pixel at -1e-16 of the scale
        total += np.sqrt(np.maximum(squared, 0.0, out=squared), out=squared).sum()
    return float(total)


def _landmark_errors(T_gt, T_pred, S, landmarks, kind) -> tuple[float, float]:
    """(mean ||D_gt - D_pred||, mean ||D_gt||) over the landmarks."""
    d_gt = landmark_ddf(T_gt, S, landmarks, kind=kind, dtype=np.float64)  # (3, L)
    d_pred = landmark_ddf(T_pred, S, landmarks, kind=kind, dtype=np.float64)  # (3, L)
    return float(np.linalg.norm(d_gt - d_pred, axis=0).mean()), float(np.linalg.norm(d_gt, axis=0).mean())


def normalised_score(error: float, identity_error: float) -> float:
    """TUS-REC2025 score ``1 - error / identity_error`` (NaN when the ground truth has no motion)."""
    return float(1.0 - error / identity_error) if identity_error > 0 else float("nan")


def tusrec_metrics(
    T_gt,
    T_pred,
    S,
    image_size: Sequence[int],
    landmarks=None,
    *,
    chunk_frames: int = DEFAULT_CHUNK_FRAMES,
) -> dict:
    """GPE, LPE (and GLE, LLE with landmarks) in mm, their identity errors and normalised scores.

    T_gt, T_pred: (N, 4, 4) global transforms T_{0<-i}, N >= 2; S: 4x4 pixel -> mm of the ORIGINAL
    images; image_size: (H, W) of the original images; landmarks: (L, 3) rows (frame, x, y) with
    frame counted from 0 and x, y 1-based, or None. Returns floats under the keys ``GPE, LPE,
    [GLE, LLE,] GPE_identity, ..., GPE_score, ..., final_score``.
    """
    T_gt, T_pred = as_pair(T_gt, T_pred)
    S = as_scale(S)
    image_size = as_image_size(image_size)
    chunk_frames = int(chunk_frames)
    if chunk_frames < 1:
        raise ValueError(f"chunk_frames must be >= 1, got {chunk_frames}")
    # Checked before the costly pixel pass, so a bad landmark file fails at once.
    lm = None if landmarks is None or len(landmarks) == 0 else as_landmarks(landmarks, T_gt.shape[0], image_size)
    local_gt, local_pred = global_to_local(T_gt), global_to_local(T_pred)  # (N-1, 4, 4)

    errors: dict[str, tuple[float, float]] = {
        "GPE": _pixel_errors(T_gt, T_pred, S, image_size, chunk_frames, "global"),
        "LPE": _pixel_errors(local_gt, local_pred, S, image_size, chunk_frames, "local"),
    }
    if lm is not None:
        errors["GLE"] = _landmark_errors(T_gt, T_pred, S, lm, "global")
        errors["LLE"] = _landmark_errors(local_gt, local_pred, S, lm, "local")

    return scores_from_errors(errors)


def scores_from_errors(errors: dict[str, tuple[float, float]]) -> dict[str, float]:
    """``{name: (error, identity error)}`` -> the metric, its identity baseline and normalised score
    for each of SCORED present, plus ``final_score`` (mean of the available scores). Shared with
    ``ultrasodm.submission.score``, which computes the errors from exported arrays instead of transforms."""
    out: dict[str, float] = {}
    for name in SCORED:
        if name in errors:
            err, identity = errors[name]
            out[name] = float(err)
            out[f"{name}_identity"] = float(identity)
            out[f"{name}_score"] = normalised_score(err, identity)
    out["final_score"] = float(np.mean([out[f"{n}_score"] for n in SCORED if n in errors]))
    return out
