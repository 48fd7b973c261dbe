"""Dense optical flow between consecutive frames, precomputed once so training never recomputes it.

Flow convention (docs/design.md, ``results/flow/{split}.h5``): ``flow[k]`` is the flow from frame
``k`` to frame ``k + 1`` (i.e. "from frame i-1 to frame i" with i = k + 1), shape ``(2, h, w)``,
channel 0 = dx (columns, +x to the right), channel 1 = dy (rows, +y down), in pixels of the model
resolution. It satisfies ``frame_k(y, x) ~= frame_{k+1}(y + dy, x + dx)``: content moving right by
2 px gives dx = +2.

Estimators are OpenCV's DIS (default) and Farneback; both are classical, deterministic and need no
weights. Stored as float16 (about 0.01 px resolution at 10 px, ample for a prior).
"""

from __future__ import annotations

import os
import sys
import time
from typing import Any, Callable, Mapping

import cv2
import h5py
import numpy as np

from ultrasodm.core.errors import DataError
from ultrasodm.core.utils import atomic_path, write_json
from ultrasodm.data.preprocess import open_cache

FLOW_METHODS = ("dis", "farneback")
DIS_PRESETS = {
    "ultrafast": cv2.DISOPTICAL_FLOW_PRESET_ULTRAFAST,
    "fast": cv2.DISOPTICAL_FLOW_PRESET_FAST,
    "medium": cv2.DISOPTICAL_FLOW_PRESET_MEDIUM,
}
# Farneback parameters: the values of OpenCV's own dense-flow sample (pyr_scale, levels, winsize,
# iterations, poly_n, poly_sigma, flags); they suit images of 64-640 px.
FARNEBACK_PARAMS = (0.5, 3, 15, 3, 5, 1.2, 0)

FlowFn = Callable[[np.ndarray, np.ndarray], np.ndarray]


def flow_estimator(method: str = "dis", dis_preset: str = "medium", dis_finest_scale: int | None = 0) -> FlowFn:
    """Return ``estimate(prev, next) -> flow`` with uint8 ``(h, w)`` frames and flow ``(2, h, w)`` float32.

    ``dis_finest_scale``: the pyramid level DIS stops at (0 = full resolution). The presets stop at
    level 1 (half resolution), which at a model resolution of 64 x 80 px blurs sub-pixel motion
    (mean error 0.05-0.09 px on a shifted speckle image, against 0.01-0.03 px at level 0, for
    ~2 ms per pair). ``None`` keeps the preset's own value.
    """
    if method == "dis":
        if dis_preset not in DIS_PRESETS:
            raise ValueError(f"flow.dis_preset: {dis_preset!r} is not one of {sorted(DIS_PRESETS)}")
        dis = cv2.DISOpticalFlow_create(DIS_PRESETS[dis_preset])
        if dis_finest_scale is not None:
            dis.setFinestScale(int(dis_finest_scale))

        def estimate(prev: np.ndarray, nxt: np.ndarray) -> np.ndarray:
            # DIS asserts contiguous single-channel 8-bit inputs.
            f = dis.calc(np.ascontiguousarray(prev), np.ascontiguousarray(nxt), None)  # (h, w, 2)
            return np.moveaxis(f, -1, 0)  # (2, h, w)

    elif method == "farneback":

        def estimate(prev: np.ndarray, nxt: np.ndarray) -> np.ndarray:
            f = cv2.calcOpticalFlowFarneback(prev, nxt, None, *FARNEBACK_PARAMS)  # (h, w, 2)
            return np.moveaxis(f, -1, 0)  # (2, h, w)

    else:
        raise ValueError(f"flow.method: {method!r} is not one of {list(FLOW_METHODS)}")
    return estimate


def scan_flow(frames: np.ndarray, estimate: FlowFn) -> np.ndarray:
    """Flow between consecutive frames of one scan: ``(N, h, w)`` uint8 -> ``(N-1, 2, h, w)`` float16."""
    if frames.ndim != 3 or frames.dtype != np.uint8:
        raise ValueError(f"frames must be uint8 (N, h, w), got {frames.dtype} {frames.shape}")
    n, h, w = frames.shape
    out = np.empty((max(n - 1, 0), 2, h, w), dtype=np.float16)
    for k in range(n - 1):
        out[k] = estimate(frames[k], frames[k + 1])
    return out


def warp_to_previous(frame: np.ndarray, flow: np.ndarray) -> np.ndarray:
    """Frame k+1 sampled at x + flow(x), flow = ``flow[k]`` (2, h, w) px: aligned with frame k where
    the flow is right (in-plane motion compensated). float32 (h, w)."""
    h, w = frame.shape
    gx, gy = np.meshgrid(np.arange(w, dtype=np.float32), np.arange(h, dtype=np.float32))
    flow = np.asarray(flow, dtype=np.float32)
    return cv2.remap(
        frame.astype(np.float32), gx + flow[0], gy + flow[1], cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE
    )


def ncc(a: np.ndarray, b: np.ndarray) -> float:
    """Normalised cross-correlation of two equal-size pixel sets (1 = identical up to gain/offset)."""
    a = a.astype(np.float64) - a.mean()
    b = b.astype(np.float64) - b.mean()
    den = np.sqrt((a * a).sum() * (b * b).sum())
    return float((a * b).sum() / den) if den > 0 else 1.0


def compensated_decorrelation(f0: np.ndarray, f1: np.ndarray, flow: np.ndarray, n_bands: int = 3) -> np.ndarray:
    """sqrt(1 - NCC) between frame f0 and frame f1 warped back by the flow f0 -> f1, over the pixels
    imaged in both (non-zero), in ``n_bands`` depth bands x 2 lateral halves: (2 n_bands,), band-major,
    left before right; 0 for a region of fewer than 16 pixels. In-plane motion is compensated, so
    what is left is the speckle decorrelation of out-of-plane (elevational) motion; the root is
    roughly linear in the elevational displacement (for a Gaussian correlation 1 - rho ~ d^2 / 2
    sigma^2). Regions, not the whole fan: each region's NCC removes its own mean, so the brightness
    differences between depths do not pass for correlation."""
    h, w = f0.shape
    mask = (f0 > 0) & (f1 > 0)
    ys, xs = np.nonzero(mask)
    a, c = f0[ys, xs], warp_to_previous(f1, flow)[ys, xs]
    band = np.minimum((ys * n_bands) // h, n_bands - 1)
    left = xs < w / 2
    out = []
    for b in range(n_bands):
        for side in (left, ~left):
            sel = (band == b) & side
            out.append(np.sqrt(max(0.0, 1.0 - ncc(a[sel], c[sel]))) if sel.sum() >= 16 else 0.0)
    return np.asarray(out, dtype=np.float64)


def flow_context_mean(flows: np.ndarray) -> np.ndarray:
    """The flow context of the last pair of ``flows`` (m, 2, h, w): the mean of the m flows
    (float32). The direction of an elevational sweep is an axial drift of ~0.05 px/frame that the
    hand's slow wobble hides over a few pairs but not over ~1.5 s (docs/simulator.md, "Direction
    needs context"); this mean of the recent flows carries it into the model. One function for the
    window loader and the streaming predictor, so both give the same numbers."""
    return np.asarray(flows, dtype=np.float32).mean(axis=0, dtype=np.float32)


def with_flow_context(flows: np.ndarray, context: int, first: int = 0) -> np.ndarray:
    """Pairs ``first..`` of ``flows`` (n, 2, h, w), each with its causal flow context appended:
    (n - first, 4, h, w), channels 2-3 the mean over the ``context`` pairs ending at that pair
    (fewer at the start of the scan). ``flows`` must begin at least ``context - 1`` pairs before
    ``first`` (or at the scan's first pair)."""
    flows = np.asarray(flows, dtype=np.float32)
    rows = [
        np.concatenate([flows[k], flow_context_mean(flows[max(0, k - context + 1) : k + 1])])
        for k in range(first, len(flows))
    ]
    return np.stack(rows) if rows else np.zeros((0, 4, *flows.shape[2:]), np.float32)


def window_flow(flows, start: int, stop: int, context: int = 0) -> np.ndarray:
    """Pairs ``start..stop-1`` of a scan's flows (an array or an h5py dataset, (n, 2, h, w)) as a
    model reads them, float32: the pairs' flow alone (``context`` 0) or with its causal context
    (``with_flow_context``), for which the ``context - 1`` pairs before ``start`` are read too."""
    if not context:
        return np.asarray(flows[start:stop], dtype=np.float32)
    lo = max(0, start - context + 1)
    return with_flow_context(flows[lo:stop], context, first=start - lo)


def precompute_flow(
    cache_path: str | os.PathLike,
    out_path: str | os.PathLike,
    flow_cfg: Mapping[str, Any],
    throughput_path: str | os.PathLike | None = None,
) -> dict:
    """Flow of every scan of a preprocess cache -> ``results/flow/{split}.h5``; returns a summary.

    Output: ``/scans/<key>/flow`` float16 ``[N-1, 2, h, w]`` (chunks of one pair, uncompressed: it
    is read in random windows during training), root attrs ``method, dis_preset, dis_finest_scale,
    image_size, split``. Summary ``{"n_scans", "n_pairs", "seconds", "pairs_per_s", "method",
    "dis_preset", "dis_finest_scale", "image_size", "threads"}``, also written to
    ``throughput_path`` (JSON, e.g. ``benchmarks/flow/{split}.json``) when given.
    """
    estimate = flow_estimator(
        flow_cfg.get("method", "dis"),
        flow_cfg.get("dis_preset", "medium"),
        flow_cfg.get("dis_finest_scale", 0),
    )
    finest = flow_cfg.get("dis_finest_scale", 0)
    n_scans = n_pairs = 0
    t0 = time.perf_counter()
    with open_cache(cache_path) as cache, atomic_path(out_path) as tmp, h5py.File(tmp, "w") as dst:
        dst.attrs.update(
            image_size=np.asarray(cache.image_size, dtype=np.int64),
            split=cache.split,
            method=flow_cfg.get("method", "dis"),
            dis_preset=flow_cfg.get("dis_preset", "medium"),
            dis_finest_scale=-1 if finest is None else int(finest),  # -1: the preset's own
        )
        image_size = cache.image_size
        scans = dst.create_group("scans")
        for key in cache.keys:
            frames = cache.read(key, ["frames"])["frames"]
            if frames is None or frames.ndim != 3 or frames.dtype != np.uint8:
                what = "no frames" if frames is None else f"frames {frames.dtype} {list(frames.shape)}"
                raise DataError(f"{cache_path}: scan {key} has {what}, expected uint8 [N,h,w]")
            flow = scan_flow(frames, estimate)  # (N-1, 2, h, w)
            grp = scans.create_group(key)
            chunks = (1, *flow.shape[1:]) if len(flow) else None
            grp.create_dataset("flow", data=flow, chunks=chunks, track_times=False)
            grp.attrs["n_frames"] = len(frames)
            n_scans += 1
            n_pairs += len(flow)
    seconds = time.perf_counter() - t0
    summary = {
        "n_scans": n_scans,
        "n_pairs": n_pairs,
        "seconds": round(seconds, 3),
        "pairs_per_s": round(n_pairs / seconds, 1) if seconds > 0 else None,
        "method": flow_cfg.get("method", "dis"),
        "dis_preset": flow_cfg.get("dis_preset", "medium"),
        "dis_finest_scale": finest,
        "image_size": list(image_size),
        "threads": cv2.getNumThreads(),
    }
    if throughput_path is not None:
        write_json(throughput_path, summary)
    print(f"precompute_flow: {summary}", file=sys.stderr)
    return summary
