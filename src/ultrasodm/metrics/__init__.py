"""Evaluation metrics (docs: ../shared/docs/metrics.md), pure functions over numpy arrays.

- ``trajectory``: the paper's drift metrics DE, FD, FDR, ADR, MD, SD, HD, MEA;
- ``tusrec``: the challenge metrics GPE, LPE, GLE, LLE and their TUS-REC2025 normalised scores;
- ``ddf``: dense displacement fields in chunks, shared by the metrics and the DDF export;
- ``tables``: per-scan CSV tables and per-run JSON summaries.

All take global transforms T_{0<-i} (N, 4, 4), the ORIGINAL pixel -> mm matrix S and the ORIGINAL
image size (H, W), and report millimetres (rates in %, angles in degrees).
"""

from __future__ import annotations

from typing import Sequence

from ultrasodm.metrics.ddf import DEFAULT_CHUNK_FRAMES, ddf_chunks, landmark_ddf, n_ddf_frames
from ultrasodm.metrics.tables import (
    read_per_scan_table,
    summarise,
    write_per_scan_table,
    write_summary,
)
from ultrasodm.metrics.trajectory import TRAJECTORY_KEYS, hausdorff, point_drift, trajectory_metrics
from ultrasodm.metrics.tusrec import tusrec_metrics


def scan_metrics(
    T_gt,
    T_pred,
    S,
    image_size: Sequence[int],
    landmarks=None,
    *,
    drift_points: str = "reference",
    rate_denominator: str = "path",
    chunk_frames: int = DEFAULT_CHUNK_FRAMES,
) -> dict:
    """Every metric of one scan: ``trajectory_metrics`` and ``tusrec_metrics`` in one dict
    (their keys do not overlap), ready to be a row of the per-scan table."""
    out = trajectory_metrics(T_gt, T_pred, S, image_size, drift_points=drift_points, rate_denominator=rate_denominator)
    out.update(tusrec_metrics(T_gt, T_pred, S, image_size, landmarks, chunk_frames=chunk_frames))
    return out


__all__ = [
    "DEFAULT_CHUNK_FRAMES",
    "TRAJECTORY_KEYS",
    "ddf_chunks",
    "hausdorff",
    "landmark_ddf",
    "n_ddf_frames",
    "point_drift",
    "read_per_scan_table",
    "scan_metrics",
    "summarise",
    "trajectory_metrics",
    "tusrec_metrics",
    "write_per_scan_table",
    "write_summary",
]
