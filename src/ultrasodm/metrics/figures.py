"""One model's trajectory figure: the artifact of its MLflow run next to its per-scan metrics.

For up to ``n_scans`` scans of a split (evenly spread over the sorted keys), the path of the frame
centre of the ORIGINAL image in frame-0 millimetres, ground truth (green, dashed) against the
model's prediction (red), in 3-D, each panel titled with that scan's DE and FD from the per-scan
table (so the picture and the numbers agree). The report's figure that puts several methods side
by side is ``ultrasodm.reporting.trajectories``; this one needs only the metrics stage's inputs,
so the job that scores a model can draw it.

matplotlib is imported inside the function: the scoring jobs import this module, and draw only
when tracking is on (``ultrasodm.core.tracking.log_model_run_metrics`` calls the figure lazily).
"""

from __future__ import annotations

import os
from typing import Mapping

import numpy as np
import pandas as pd

from ultrasodm.metrics.trajectory import frame_points_mm

GT_COLOUR, PRED_COLOUR = "#2ca02c", "#d62728"


def spread_keys(keys, n: int) -> list[str]:
    """``n`` keys evenly spread over the sorted ``keys`` (all of them when fewer)."""
    keys = sorted(keys)
    if not keys:
        return []
    idx = np.unique(np.round(np.linspace(0, len(keys) - 1, min(int(n), len(keys)))).astype(int))
    return [keys[i] for i in idx]


def model_trajectory_figure(
    cache_path: str | os.PathLike,
    predictions: Mapping[str, np.ndarray],
    per_scan: pd.DataFrame | None = None,
    n_scans: int = 3,
    title: str = "",
):
    """The figure (a matplotlib Figure, Agg) of ``predictions`` ``{key: global_pred (N, 4, 4)}``
    against the cache's ground truth; ``per_scan`` (columns key, DE, FD) titles the panels."""
    # here, not at the top: matplotlib loads only for the callers that need it
    import matplotlib

    matplotlib.use("Agg")
    # here, not at the top: matplotlib loads only for the callers that need it
    import matplotlib.pyplot as plt

    # here, not at the top: it loads OpenCV, which importing this module does not
    from ultrasodm.data.preprocess import open_cache

    metrics = per_scan.set_index("key") if per_scan is not None and "key" in per_scan else None
    with open_cache(cache_path) as cache:
        keys = spread_keys([k for k in cache.keys if k in predictions], n_scans)
        # centre of the original image, (N, 3) per scan: ground truth, prediction
        paths = {
            key: [
                frame_points_mm(T, cache.S_orig, cache.orig_size, "centre")[:, :, 0]
                for T in (cache.read(key, ("global",))["global"], np.asarray(predictions[key], dtype=np.float64))
            ]
            for key in keys
        }
    fig = plt.figure(figsize=(3.4 * max(len(keys), 1), 3.6))
    for i, key in enumerate(keys):
        ax = fig.add_subplot(1, len(keys), i + 1, projection="3d")
        gt, pred = paths[key]
        ax.plot(*gt.T, color=GT_COLOUR, ls="--", lw=1.5, label="ground truth")
        ax.plot(*pred.T, color=PRED_COLOUR, lw=1.5, label="prediction")
        name = key
        if metrics is not None and key in metrics.index:
            name += f"\nDE {metrics.loc[key, 'DE']:.2f} mm, FD {metrics.loc[key, 'FD']:.2f} mm"
        ax.set_title(name, fontsize=8)
        ax.tick_params(labelsize=6, pad=0)
        ax.set_xlabel("x (mm)", fontsize=7)
        ax.set_ylabel("y (mm)", fontsize=7)
        ax.set_zlabel("z (mm)", fontsize=7)
    if keys:
        fig.axes[0].legend(fontsize=7, loc="upper left")
    if title:
        fig.suptitle(title, fontsize=9)
    return fig
