"""Each scan's FD and DE beside its conformal interval (``ultrasodm.uncertainty.conformal``): the
per-scan table of a gate file, the calibration on the validation scans and its scoring on test.

``scan_table`` reads a gate file (``ultrasodm.hitl.compare``: its ``gate_score`` holds the chosen
estimator's per-frame score, out-of-fold on validation for the error model) and the split's cache
(ground truth) and gives one row per scan: key, subject, FD and DE of the prediction (the
evaluation's ``drift_points`` / ``rate_denominator``, ``metrics.trajectory``) and the scan's scales
u_FD, u_DE. ``calibrate_scan_intervals`` turns the validation table into q per metric;
``apply_scan_intervals`` gives a table its intervals and whether each holds its scan's error.
"""

from __future__ import annotations

from typing import Any, Mapping

import numpy as np
import pandas as pd

from ultrasodm.core.errors import DataError
from ultrasodm.data.preprocess import open_cache
from ultrasodm.metrics.trajectory import trajectory_metrics
from ultrasodm.predict.mc import read_uncertainty_predictions
from ultrasodm.uncertainty.conformal import (
    INTERVAL_METRICS,
    calibrate_intervals,
    coverage_report,
    frame_error_scale,
    interval_upper,
    scan_scales,
)


def scan_table(pred_path, cache_path, estimator: str, evaluation: Mapping[str, Any]) -> pd.DataFrame:
    """One row per scan of the split: key, subject, FD, DE, FD_scale, DE_scale."""
    preds = read_uncertainty_predictions(pred_path)
    rows = []
    with open_cache(cache_path) as cache:
        for key in cache.keys:
            if key not in preds:
                raise DataError(f"{pred_path}: no prediction for scan {key} of {cache_path}")
            gt = cache.read(key, ("global",))["global"]
            p = preds[key]
            if p["global_pred"].shape != gt.shape:
                raise DataError(f"{pred_path}: scan {key} has {len(p['global_pred'])} frames, the cache {len(gt)}")
            m = trajectory_metrics(
                gt,
                p["global_pred"],
                cache.S_orig,
                cache.orig_size,
                drift_points=evaluation.get("drift_points", "reference"),
                rate_denominator=evaluation.get("rate_denominator", "path"),
            )
            u = scan_scales(frame_error_scale(p["gate_score"][1:], estimator))
            rows.append(
                {
                    "key": key,
                    "subject": str(key).partition("__")[0],
                    "FD": m["FD"],
                    "DE": m["DE"],
                    "FD_scale": u["FD"],
                    "DE_scale": u["DE"],
                }
            )
    return pd.DataFrame(rows)


def calibrate_scan_intervals(val: pd.DataFrame, alpha: float) -> dict[str, dict]:
    """``{metric: {"q", "alpha", "n_calibration", "finite"}}`` from the validation scans' table."""
    return {m: calibrate_intervals(val[m].to_numpy(), val[f"{m}_scale"].to_numpy(), alpha) for m in INTERVAL_METRICS}


def apply_scan_intervals(table: pd.DataFrame, calibration: Mapping[str, Mapping]) -> pd.DataFrame:
    """The table with ``<metric>_upper`` (the interval [0, upper]) and ``<metric>_covered``."""
    out = table.copy()
    for m in INTERVAL_METRICS:
        out[f"{m}_upper"] = interval_upper(out[f"{m}_scale"].to_numpy(), calibration[m]["q"])
        out[f"{m}_covered"] = out[m].to_numpy() <= out[f"{m}_upper"].to_numpy()
    return out


def interval_report(table: pd.DataFrame, large_quantile: float) -> dict[str, dict]:
    """``{metric: coverage_report}`` of a table with its intervals."""
    return {
        m: coverage_report(table[m].to_numpy(), table[f"{m}_upper"].to_numpy(), large_quantile)
        for m in INTERVAL_METRICS
    }


def check_scales(table: pd.DataFrame, path) -> None:
    """Every scan needs a positive scale (an estimator scoring 0 everywhere cannot scale intervals)."""
    bad = table.loc[~(np.asarray(table[[f"{m}_scale" for m in INTERVAL_METRICS]]) > 0).all(axis=1), "key"]
    if len(bad):
        raise DataError(f"{path}: scan(s) {', '.join(map(str, bad[:5]))} have a zero error scale")
