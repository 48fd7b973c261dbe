"""The paper's trajectory comparison: ground truth (green, dashed) against prediction (red, dashed)
in 3-D, one row per test scan, one column per method (by default baseline / + optical flow /
UltrasODM).

A trajectory is the path of the frame centre ((W+1)/2, (H+1)/2) of the ORIGINAL image in frame-0
millimetres: p_i = T_{0<-i} S (cx, cy, 0, 1)^T for the ground-truth and the predicted global
transforms (``ultrasodm.metrics.trajectory.frame_points_mm``). Each panel's title gives that scan's
DE and FD (metrics.md definitions, ``trajectory_metrics``), so the picture and the tables agree.
"""

from __future__ import annotations

import os
from typing import Mapping, Sequence

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import matplotlib.ticker  # noqa: E402
import numpy as np  # noqa: E402

from ultrasodm.core.errors import DataError  # noqa: E402
from ultrasodm.data.preprocess import open_cache  # noqa: E402
from ultrasodm.metrics import trajectory_metrics  # noqa: E402
from ultrasodm.metrics.evaluation import read_predictions  # noqa: E402
from ultrasodm.metrics.trajectory import frame_points_mm  # noqa: E402
from ultrasodm.reporting.variants import Display, variant_label  # noqa: E402

GT_STYLE = {"color": "#2ca02c", "ls": "--", "lw": 1.6}
PRED_STYLE = {"color": "#d62728", "ls": "--", "lw": 1.6}


def centre_trajectory(T: np.ndarray, S: np.ndarray, image_size: Sequence[int]) -> np.ndarray:
    """Frame-centre positions (N, 3) in frame-0 mm of global transforms T (N, 4, 4)."""
    return frame_points_mm(np.asarray(T, dtype=np.float64), S, image_size, "centre")[:, :, 0]


def choose_scans(keys: Sequence[str], n: int, explicit: Sequence[str] | None = None) -> list[str]:
    """``explicit`` if given (each must exist), else ``n`` keys evenly spread over the sorted keys
    (deterministic, and not just the first subject's scans)."""
    keys = sorted(keys)
    if explicit:
        unknown = [k for k in explicit if k not in keys]
        if unknown:
            raise DataError(
                f"report.trajectory.scans: no test scan(s) {', '.join(unknown)} "
                f"(test scans: {', '.join(keys[:6])}{' ...' if len(keys) > 6 else ''})"
            )
        return list(explicit)
    if not keys:
        raise DataError("no test scans to draw")
    n = min(int(n), len(keys))
    idx = np.unique(np.round(np.linspace(0, len(keys) - 1, n)).astype(int))
    return [keys[i] for i in idx]


def load_trajectories(
    cache_path: str | os.PathLike,
    predictions: Mapping[str, str | os.PathLike],
    keys: Sequence[str] | None = None,
    n_scans: int = 3,
) -> dict:
    """Ground truth and every method's prediction for the chosen test scans.

    ``predictions``: ``{variant: prediction .h5}`` (one seed). Returns
    ``{"scans": [key, ...], "gt": {key: (N, 3)}, "pred": {variant: {key: (N, 3)}},
    "metrics": {variant: {key: {"DE": mm, "FD": mm}}}}``.
    """
    preds = {v: read_predictions(p) for v, p in predictions.items()}
    out: dict = {"gt": {}, "pred": {v: {} for v in preds}, "metrics": {v: {} for v in preds}}
    with open_cache(cache_path) as cache:
        out["scans"] = choose_scans(cache.keys, n_scans, keys)
        S, size = cache.S_orig, cache.orig_size
        for key in out["scans"]:
            T_gt = cache.read(key, ("global",))["global"]
            out["gt"][key] = centre_trajectory(T_gt, S, size)
            for v, scans in preds.items():
                if key not in scans:
                    raise DataError(f"{predictions[v]}: no prediction for test scan {key}")
                T_pred = scans[key]
                if T_pred.shape != T_gt.shape:
                    raise DataError(
                        f"{predictions[v]}: scan {key} has {T_pred.shape[0]} frames, the cache {T_gt.shape[0]}"
                    )
                out["pred"][v][key] = centre_trajectory(T_pred, S, size)
                m = trajectory_metrics(T_gt, T_pred, S, size)
                out["metrics"][v][key] = {"DE": float(m["DE"]), "FD": float(m["FD"])}
    return out


def _set_limits(ax, points: np.ndarray, equal: bool) -> None:
    """Limits from ``points`` (N, 3) with a margin. ``equal``: the same mm per unit on all three
    axes; otherwise each axis spans its own range (at least 2 mm), which magnifies lateral drift of
    a long, nearly straight sweep so the methods can be told apart (the caption says so)."""
    lo, hi = points.min(axis=0), points.max(axis=0)
    centre = (lo + hi) / 2
    half = np.maximum((hi - lo) / 2, 1.0) * 1.08  # (3,)
    if equal:
        half[:] = half.max()
    ax.set_xlim(centre[0] - half[0], centre[0] + half[0])
    ax.set_ylim(centre[1] - half[1], centre[1] + half[1])
    ax.set_zlim(centre[2] - half[2], centre[2] + half[2])
    ax.set_box_aspect((1, 1, 1))


def trajectory_figure(data: Mapping, variants: Sequence[str], display: Display | None = None, equal_axes: bool = False):
    """Grid of 3-D axes: rows = scans, columns = ``variants``; GT green dashed, prediction red dashed.

    All panels of a row share limits (the union of the ground truth and every method's path), so
    the methods of one scan compare at the same scale; ``equal_axes`` makes mm equal on x, y, z.
    """
    scans = list(data["scans"])
    missing = [v for v in variants if v not in data["pred"]]
    if missing:
        raise ValueError(f"no predictions loaded for {missing}")
    n_rows, n_cols = len(scans), len(variants)
    header_in = 1.0  # inches above the panels for the title and the legend, whatever the row count
    height = 3.3 * n_rows + header_in
    fig = plt.figure(figsize=(3.5 * n_cols, height))
    for r, key in enumerate(scans):
        gt = data["gt"][key]
        row_points = np.concatenate([gt] + [data["pred"][v][key] for v in variants])
        for c, v in enumerate(variants):
            ax = fig.add_subplot(n_rows, n_cols, r * n_cols + c + 1, projection="3d")
            pred = data["pred"][v][key]
            ax.plot(*gt.T, **GT_STYLE, label="ground truth")
            ax.plot(*pred.T, **PRED_STYLE, label="prediction")
            ax.scatter(*gt[0], color="black", s=14, depthshade=False, label="frame 0")
            ax.scatter(*gt[-1], color=GT_STYLE["color"], s=14, marker="s", depthshade=False, label="last frame")
            ax.scatter(*pred[-1], color=PRED_STYLE["color"], s=14, marker="s", depthshade=False)
            _set_limits(ax, row_points, equal_axes)
            m = data["metrics"][v][key]
            ax.set_title(f"{variant_label(v, display)}\nDE {m['DE']:.2f} mm, FD {m['FD']:.2f} mm", fontsize=8.5)
            ax.tick_params(labelsize=6, pad=0)
            for axis, name in zip((ax.xaxis, ax.yaxis, ax.zaxis), ("x", "y", "z")):
                axis.set_major_locator(matplotlib.ticker.MaxNLocator(4))  # few ticks: no overlapping labels
                axis.set_label_text(f"{name} (mm)", fontsize=7)
                axis.labelpad = -2
            ax.view_init(elev=22, azim=-55)
            if c == 0:
                ax.text2D(-0.12, 0.5, key, transform=ax.transAxes, rotation=90, va="center", ha="center", fontsize=8)
    handles, names = fig.axes[0].get_legend_handles_labels()
    fig.suptitle("Frame-centre trajectories in frame-0 mm (test scans)", fontsize=10, y=1 - 0.12 / height)
    fig.legend(
        handles, names, loc="upper center", ncol=4, fontsize=8, frameon=False, bbox_to_anchor=(0.5, 1 - 0.38 / height)
    )
    fig.subplots_adjust(left=0.04, right=0.98, bottom=0.03, top=1 - header_in / height, wspace=0.15, hspace=0.25)
    return fig
