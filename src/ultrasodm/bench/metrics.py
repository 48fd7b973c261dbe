"""Time and peak memory of ``tusrec_metrics`` on a long full-size synthetic scan.

The measurement runs in a fresh Python subprocess so that its peak resident set size (``core.utils.peak_rss_mb``: VmHWM, reset at exec)
is that of the metric computation alone (imports included), not of whatever ran before. The issue's
target: a 1600-frame 480 x 640 scan with 100 landmarks under 1.5 GB peak.

``python -m ultrasodm.bench.metrics --out benchmarks/metrics_tusrec.json`` (or the workflow
script ``workflow/scripts/benchmark_metrics.py``) writes the JSON.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
import tracemalloc
from typing import Sequence

import numpy as np
from scipy.ndimage import uniform_filter1d

from ultrasodm.bench.child import run_child
from ultrasodm.core.errors import DataError
from ultrasodm.core.geometry import chain_local, params_to_matrix
from ultrasodm.core.utils import peak_rss_mb, write_json
from ultrasodm.metrics.ddf import DEFAULT_CHUNK_FRAMES
from ultrasodm.metrics.tusrec import tusrec_metrics

# The public TUS-REC pixel -> mm scaling (tusrec_format.md) for a 480 x 640 image.
TUSREC_S = np.diag([0.229389190673828, 0.220979690551758, 1.0, 1.0])
PEAK_BUDGET_MB = 1536.0


def _smooth(x: np.ndarray, width: int) -> np.ndarray:
    """Moving average along axis 0 (same length, any length): white noise -> smooth motion."""
    return uniform_filter1d(x, size=width, axis=0, mode="nearest")


def synthetic_scan(
    n_frames: int, image_size: Sequence[int], n_landmarks: int, seed: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """A random smooth ground-truth sweep and a drifting prediction of it.

    Returns ``(T_gt, T_pred, S, landmarks)``: global transforms (N, 4, 4) each, S (4, 4) scaled to
    ``image_size`` from 480 x 640, landmarks (L, 3) rows (frame in 1..N-1, x, y). The ground truth
    moves ~0.5 mm per frame out of plane with smooth wobble; the prediction adds small smooth
    errors to each local step, so its error grows along the scan like a real chained estimate.
    """
    rng = np.random.default_rng(seed)
    H, W = int(image_size[0]), int(image_size[1])
    S = TUSREC_S @ np.diag([640.0 / W, 480.0 / H, 1.0, 1.0])
    steps = n_frames - 1
    wobble = _smooth(rng.normal(size=(steps, 6)), 25) * np.array([0.01, 0.01, 0.01, 0.3, 0.3, 0.3])
    local_gt = wobble + np.array([0.0, 0.0, 0.0, 0.0, 0.0, 0.5])  # (N-1, 6): rad, mm
    error = _smooth(rng.normal(size=(steps, 6)), 9) * np.array([0.002, 0.002, 0.002, 0.05, 0.05, 0.05])
    T_gt = chain_local(params_to_matrix(local_gt))  # (N, 4, 4)
    T_pred = chain_local(params_to_matrix(local_gt + error))
    frames = rng.integers(1, n_frames, n_landmarks)  # never the reference frame 0
    landmarks = np.stack([frames, rng.integers(1, W + 1, n_landmarks), rng.integers(1, H + 1, n_landmarks)], axis=1)
    return T_gt, T_pred, S, landmarks


def measure_in_process(
    n_frames: int, image_size: Sequence[int], n_landmarks: int, chunk_frames: int, seed: int
) -> dict:
    """Run ``tusrec_metrics`` once in this process: wall and CPU time, tracemalloc peak of the
    allocations it makes (numpy reports its buffers to tracemalloc), and the process's peak RSS."""
    T_gt, T_pred, S, landmarks = synthetic_scan(n_frames, image_size, n_landmarks, seed)
    rss_before_mb = peak_rss_mb()
    tracemalloc.start()
    wall, cpu = time.perf_counter(), time.process_time()
    metrics = tusrec_metrics(T_gt, T_pred, S, image_size, landmarks, chunk_frames=chunk_frames)
    wall, cpu = time.perf_counter() - wall, time.process_time() - cpu
    _, traced_peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    return {
        "wall_s": wall,
        "cpu_s": cpu,
        "tracemalloc_peak_mb": traced_peak / 2**20,
        "peak_rss_before_mb": rss_before_mb,
        "peak_rss_mb": peak_rss_mb(),
        "metrics": metrics,
    }


def run_benchmark(
    out: str | os.PathLike,
    *,
    n_frames: int = 1600,
    image_size: Sequence[int] = (480, 640),
    n_landmarks: int = 100,
    chunk_frames: int = DEFAULT_CHUNK_FRAMES,
    seed: int = 0,
    threads: int = 1,
) -> dict:
    """Measure in a fresh subprocess limited to ``threads`` BLAS threads and write the JSON."""
    if n_frames < 2 or min(image_size) < 1 or n_landmarks < 0 or chunk_frames < 1 or threads < 1:
        raise ValueError(
            "benchmark needs n_frames >= 2, a positive image size, n_landmarks >= 0, "
            f"chunk_frames >= 1 and threads >= 1; got {n_frames}, {list(image_size)}, {n_landmarks}, "
            f"{chunk_frames}, {threads}"
        )
    args = {
        "n_frames": int(n_frames),
        "image_size": [int(v) for v in image_size],
        "n_landmarks": int(n_landmarks),
        "chunk_frames": int(chunk_frames),
        "seed": int(seed),
    }
    result = run_child("ultrasodm.bench.metrics", json.dumps(args), threads=threads)
    H, W = args["image_size"]
    # What holding the four DDF arrays (global/local, ground truth/prediction) at once would take.
    full_ddfs_gb = {f"float{8 * b}": 4 * (n_frames - 1) * 3 * H * W * b / 1e9 for b in (4, 8)}
    doc = {
        "function": "ultrasodm.metrics.tusrec_metrics",
        "scan": {"n_frames": n_frames, "image_size": [H, W], "n_landmarks": n_landmarks, "seed": seed},
        "chunk_frames": args["chunk_frames"],
        "threads": int(threads),
        "unchunked_ddfs_gb": full_ddfs_gb,
        "peak_budget_mb": PEAK_BUDGET_MB,
        "within_budget": result["peak_rss_mb"] < PEAK_BUDGET_MB,
        "machine": {"python": platform.python_version(), "numpy": np.__version__, "cpus": os.cpu_count(),
                    "processor": platform.processor() or platform.machine()},
        **result,
    }  # fmt: skip
    write_json(out, doc)
    return doc


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default="benchmarks/metrics_tusrec.json")
    parser.add_argument("--n-frames", type=int, default=1600)
    parser.add_argument("--image-size", type=int, nargs=2, default=[480, 640], metavar=("H", "W"))
    parser.add_argument("--landmarks", type=int, default=100)
    parser.add_argument("--chunk-frames", type=int, default=DEFAULT_CHUNK_FRAMES)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--child", help=argparse.SUPPRESS)  # internal: measure and print JSON
    a = parser.parse_args(argv)
    if a.child:
        kw = json.loads(a.child)
        print(json.dumps(measure_in_process(**kw)))
        return 0
    try:
        doc = run_benchmark(
            a.out, n_frames=a.n_frames, image_size=a.image_size, n_landmarks=a.landmarks,
            chunk_frames=a.chunk_frames, seed=a.seed, threads=a.threads,
        )  # fmt: skip
    except (DataError, ValueError, RuntimeError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    print(f"tusrec_metrics: {doc['wall_s']:.1f} s, peak RSS {doc['peak_rss_mb']:.0f} MB -> {a.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
