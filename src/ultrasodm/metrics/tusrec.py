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

Memory: the DDFs come from ``ultrasodm.metrics.ddf.ddf_chunks`` a few frames at a time, so a
1600-frame 480 x 640 scan is scored in well under 1.5 GB (the full DDFs would be ~24 GB).
"""

from __future__ import annotations

from typing import Sequence

import numpy as np

from ultrasodm.core.geometry import global_to_local
from ultrasodm.metrics._inputs import as_image_size, as_landmarks, as_pair, as_scale
from ultrasodm.metrics.ddf import DEFAULT_CHUNK_FRAMES, ddf_chunks, landmark_ddf

SCORED = ("GPE", "GLE", "LPE", "LLE")


def _pixel_errors(T_gt, T_pred, S, image_size, chunk_frames, kind) -> tuple[float, float]:
    """(mean ||D_gt - D_pred||, mean ||D_gt||) over all DDF frames and pixels."""
    err_sum = 0.0
    identity_sum = 0.0
    count = 0
    gt_chunks = ddf_chunks(T_gt, S, image_size, chunk_frames, kind=kind, dtype=np.float64)
    pred_chunks = ddf_chunks(T_pred, S, image_size, chunk_frames, kind=kind, dtype=np.float64)
    for (rows, d_gt), (_, d_pred) in zip(gt_chunks, pred_chunks):  # each (n, 3, P)
        # Sums of squares over the 3 components with einsum: no (n, 3, P) temporary of squares.
        identity_sum += np.sqrt(np.einsum("nkp,nkp->np", d_gt, d_gt)).sum()
        diff = np.subtract(d_gt, d_pred, out=d_pred)  # reuse the prediction's buffer
        err_sum += np.sqrt(np.einsum("nkp,nkp->np", diff, diff)).sum()
        count += diff.shape[0] * diff.shape[2]
    return err_sum / count, identity_sum / count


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
