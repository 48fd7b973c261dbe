"""Sliding-window prediction over whole scans, chained into a global trajectory.

A scan of N frames is cut into windows of T frames starting every ``stride`` frames (the last
window is moved to end on the last frame, so every pair is covered); window ``"scan"``
(``ultrasodm.core.windows.WHOLE_SCAN``) is one window over the whole scan, for the long-context
rows whose causal temporal module carries its state from the first pair to the last. Each window
predicts the local transforms of its T-1 pairs; a pair covered by several windows gets the mean of their
6-DoF predictions (the angles are small, far from the +-pi wrap, so averaging the parameter
vectors is the same as averaging the rotations to first order). The N-1 local transforms are then
chained: T_{0<-i} = T_{0<-1} T_{1<-2} ... T_{i-1<-i}, identity at frame 0.

Prediction file ``results/predictions/{variant}/seed{seed}/{split}.h5`` (docs/design.md):
``/scans/<key>/global_pred`` float64 [N,4,4] and ``/scans/<key>/local_params_pred`` float64 [N-1,6];
root attrs variant, seed, split, window, stride.
"""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Callable, Iterator, Mapping

import h5py
import numpy as np
import torch

from ultrasodm.core.geometry import chain_local, params_to_matrix
from ultrasodm.core.utils import atomic_path, resolve_device, set_threads
from ultrasodm.core.windows import parse_window, window_length
from ultrasodm.models.registry import load_model
from ultrasodm.training.data import Scan, SplitFiles, load_split, scan_window


def window_starts(n_frames: int, window: int, stride: int) -> list[int]:
    """Starts of the windows covering frames 0..N-1; the last ends exactly on frame N-1.
    A scan shorter than the window is one window of the whole scan (the caller shortens T). A
    stride longer than a window's T-1 pairs would leave pairs between windows: it is capped there
    (each pair then in exactly one window)."""
    if n_frames < 2:
        raise ValueError(f"a scan needs at least 2 frames, got {n_frames}")
    if n_frames <= window:
        return [0]
    starts = list(range(0, n_frames - window + 1, min(int(stride), window - 1)))
    if starts[-1] != n_frames - window:
        starts.append(n_frames - window)
    return starts


def iter_window_batches(
    scan: Scan, has: Mapping[str, bool], window: int | str, stride: int, batch_size: int
) -> Iterator[tuple[list[int], dict[str, torch.Tensor]]]:
    """(starts, batch) over the sliding windows of one scan; batch tensors are [b, T, ...]."""
    T = window_length(window, scan.n_frames)
    starts = window_starts(scan.n_frames, T, stride)
    for i in range(0, len(starts), batch_size):
        chunk = starts[i : i + batch_size]
        items = [scan_window(scan, s, T, has) for s in chunk]
        yield chunk, torch.utils.data.default_collate(items)


def average_over_windows(n_pairs: int, starts: list[int], values: np.ndarray) -> np.ndarray:
    """Mean over the windows covering each pair. values (W, T-1, ...) per window -> (n_pairs, ...)."""
    values = np.asarray(values, dtype=np.float64)
    total = np.zeros((n_pairs, *values.shape[2:]))
    count = np.zeros(n_pairs)
    for s, v in zip(starts, values):
        total[s : s + v.shape[0]] += v
        count[s : s + v.shape[0]] += 1
    if (count == 0).any():
        raise ValueError(f"pairs {np.flatnonzero(count == 0).tolist()} are covered by no window")
    return total / count.reshape(-1, *([1] * (total.ndim - 1)))


@torch.no_grad()
def predict_scan_params(
    predict: Callable[[dict], torch.Tensor],
    scan: Scan,
    has: Mapping[str, bool],
    window: int | str,
    stride: int,
    batch_size: int,
    device: torch.device | str = "cpu",
) -> np.ndarray:
    """Local 6-DoF of every pair of a scan, (N-1, 6) float64; ``predict(batch) -> (b, T-1, 6)``."""
    starts_all, values = [], []
    for starts, batch in iter_window_batches(scan, has, window, stride, batch_size):
        batch = {k: v.to(device) for k, v in batch.items()}
        values.append(predict(batch).float().cpu().numpy())
        starts_all += starts
    return average_over_windows(scan.n_frames - 1, starts_all, np.concatenate(values, axis=0))


def params_to_global(local_params: np.ndarray) -> np.ndarray:
    """(N-1, 6) local 6-DoF -> (N, 4, 4) global T_{0<-i}, identity at frame 0."""
    return chain_local(params_to_matrix(local_params))


def predict_scans(
    model_path: str | Path,
    files: SplitFiles,
    out_path: str | Path,
    *,
    window: int | str | None = None,
    stride: int = 1,
    batch_size: int = 16,
    device: str = "cpu",
    threads: int = 1,
    split: str = "",
    seed: int | None = None,
) -> dict:
    """Predict every scan of a split with a trained model; write the prediction file. Returns a
    summary {"scans", "frames", "window", "stride"}."""
    set_threads(threads)
    dev = resolve_device(device)
    model, record = load_model(model_path, map_location=dev)
    model.to(dev).eval()
    spec = record["spec"]
    files = files.for_spec(spec)
    # opened lazily, then read scan by scan: a TUS-REC split (~240 scans, tens of GB of frames and
    # flow at 240 x 320) is never in memory at once
    data = load_split(files, in_memory=False)
    T = parse_window(window or record.get("window", 7))  # frames, or the whole scan
    predict = lambda batch: model(batch)["params"]  # noqa: E731
    n_frames = 0
    with atomic_path(out_path) as tmp, h5py.File(tmp, "w") as f:
        f.attrs.update(
            variant=record["variant"],
            split=split,
            window=T,
            stride=int(stride),
            model=str(model_path),
            seed=-1 if seed is None else int(seed),
        )
        for scan in data.scans:
            # its arrays read once and freed when the call returns, before the next scan is read
            params = predict_scan_params(predict, scan.loaded(), data.has, T, stride, batch_size, dev)
            g = f.create_group(f"scans/{scan.key}")
            g["local_params_pred"] = params
            g["global_pred"] = params_to_global(params)
            n_frames += scan.n_frames
    print(f"predicted {len(data.scans)} scans ({n_frames} frames) of {files.cache}", file=sys.stderr)
    return {"scans": len(data.scans), "frames": n_frames, "window": T, "stride": int(stride)}
