"""Scoring of prediction files against the ground truth: step ``evaluate_predictions`` of rule ``evaluate_model``.

Kept apart from ``ultrasodm.predict.window`` on purpose: scoring needs only h5py, numpy and the metrics,
not torch, so each of the workflow's many evaluation jobs starts ~2 s (one torch import) faster.
A test checks that importing this module does not import torch.

Prediction file format: docs/design.md (``/scans/<key>/global_pred`` float64 [N,4,4]).
"""

from __future__ import annotations

from pathlib import Path
from typing import Mapping

import h5py
import numpy as np
import pandas as pd

from ultrasodm.core.errors import DataError
from ultrasodm.core.tracking import log_model_run_metrics
from ultrasodm.core.utils import set_threads
from ultrasodm.metrics import scan_metrics, summarise, write_per_scan_table, write_summary
from ultrasodm.metrics.figures import model_trajectory_figure


def read_predictions(path: str | Path) -> dict[str, np.ndarray]:
    """``{scan key: global_pred (N, 4, 4)}`` of a prediction file."""
    if not Path(path).exists():
        raise DataError(f"{path}: prediction file not found")
    with h5py.File(path, "r") as f:
        if "scans" not in f:
            raise DataError(f"{path}: no /scans group")
        return {k: f["scans"][k]["global_pred"][()] for k in f["scans"]}


def evaluate_predictions(
    pred_path: str | Path,
    cache_path: str | Path,
    table_out: str | Path,
    summary_out: str | Path,
    evaluation: Mapping | None = None,
    **meta,
) -> dict:
    """Score a prediction file against the cache's ground truth, scan by scan, in ORIGINAL image
    mm (``S_orig``, ``orig_size``; landmarks when present): ``ultrasodm.metrics.scan_metrics``.
    Writes the per-scan CSV and the summary JSON (mean / SD over scans, plus ``meta`` such as
    variant, seed, split); returns the summary."""
    # here, not at the top: it loads OpenCV, which importing this module does not
    from ultrasodm.data.preprocess import open_cache

    ev = dict(evaluation or {})
    options = {k: ev[k] for k in ("drift_points", "rate_denominator", "chunk_frames") if k in ev}
    predicted = read_predictions(pred_path)
    rows = []
    with open_cache(cache_path) as cache:
        missing = [k for k in cache.keys if k not in predicted]
        if missing:
            raise DataError(f"{pred_path}: no prediction for scan(s) {', '.join(missing[:5])} of {cache_path}")
        for key in cache.keys:
            scan = cache.read(key, ("global", "landmarks"))
            T_gt, T_pred = scan["global"], predicted[key]
            if T_pred.shape != T_gt.shape:
                raise DataError(
                    f"{pred_path}: scan {key} has {T_pred.shape[0]} predicted frames, the cache {T_gt.shape[0]}"
                )
            row = {"key": key, "subject": scan["subject"], "scan": scan["scan"], "n_frames": scan["n_frames"]}
            row.update(scan_metrics(T_gt, T_pred, cache.S_orig, cache.orig_size, scan["landmarks"], **options))
            rows.append(row)
    table = write_per_scan_table(rows, table_out)
    return write_summary(summary_out, summarise(table.drop(columns=["n_frames"])), **meta)


def evaluate_predictions_job(
    cfg: Mapping,
    variant: str,
    seed: int,
    pred_path,
    cache_path,
    table_out,
    summary_out,
    split: str = "test",
    threads: int = 1,
) -> dict:
    """Step ``evaluate_predictions`` (rule ``evaluate_model``): score, then add the scores to the model's MLflow run
    (``log_model_run_metrics``): the mean of each metric as ``{split}_<metric>``, the per-scan
    table and the summary as artifacts, and (test split) the trajectory figure of its scans."""
    set_threads(threads)
    summary = evaluate_predictions(
        pred_path,
        cache_path,
        table_out,
        summary_out,
        cfg.get("evaluation"),
        variant=variant,
        seed=int(seed),
        split=split,
    )
    log_model_run_metrics(
        cfg,
        variant,
        int(seed),
        split,
        summary,
        artifacts=[table_out, summary_out],
        # the figure of the test split only: ~1 s of matplotlib per job, and the test scans are what
        # the run's test_* columns score
        figure=(
            (
                lambda: model_trajectory_figure(
                    cache_path,
                    read_predictions(pred_path),
                    pd.read_csv(table_out),
                    title=f"{variant} seed{seed}, {split} split",
                )
            )
            if split == "test"
            else None
        ),
    )
    return summary
