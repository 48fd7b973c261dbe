"""Streaming benchmark: frames per second and per-frame latency of the full model with K MC-dropout
passes, streamed one frame at a time (``ultrasodm.predict.streaming``) against re-running the network on
the trailing window for every new frame, in one run, against the acquisition rate (20 fps; goal:
2x real time = 40 fps).

Per frame t >= 1 of one test scan, three latencies are recorded (seconds), in turn for each frame
(so that a burst of load from elsewhere on a shared machine hits all three alike):

- ``stream``: ``StreamingPredictor.push`` (new pair's features, window head, K regressor passes,
  gate level);
- ``window``: what a non-streaming system does when a frame arrives: ``mc_dropout_predict`` on the
  trailing window of T frames (the network on all T-1 pairs; K passes sharing the trunk, as the
  project's window predictor does);
- ``inputs``: the per-frame inputs a live system must also compute: the optical flow of the new
  pair (OpenCV, the pipeline's flow settings) and the contrastive embedding of the new frame.
  DBSCAN group labels are whole-scan and are taken from the pipeline (not timed).

``stream+inputs`` is the end-to-end live latency. The streamed and re-run outputs are compared
(max |difference| in the JSON): the speed-up is for the same numbers.
"""

from __future__ import annotations

import sys
import time
from dataclasses import asdict, dataclass

import numpy as np
import torch

from ultrasodm.bench.scaling import machine_info
from ultrasodm.core.errors import DataError
from ultrasodm.core.utils import atomic_path, set_threads, write_json
from ultrasodm.reporting.figures import save_figure


@dataclass(frozen=True)
class StreamingSettings:
    k: int = 10  # MC-dropout passes (the paper's K)
    seed: int = 0  # MC seed (uncertainty.seed)
    passes_per_call: int | None = None
    window: int | None = None  # frames per window (None: what the checkpoint records)
    max_frames: int = 200  # frames streamed (from the first test scans, in key order)
    warmup_frames: int = 8  # streamed and discarded first (allocator, kernel selection)
    acquisition_fps: float = 20.0
    goal_factor: float = 2.0  # goal: goal_factor x real time
    flow: dict | None = None  # the config's flow section (method, dis_preset, ...)

    @classmethod
    def from_dict(cls, values: dict) -> "StreamingSettings":
        unknown = set(values) - set(cls.__dataclass_fields__)
        if unknown:
            raise ValueError(f"unknown streaming benchmark settings: {sorted(unknown)}")
        return cls(**values)


def latency_summary(seconds, acquisition_fps: float, goal_factor: float) -> dict:
    """fps (frames / total time), latency percentiles in ms, real-time factor, goal met."""
    s = np.asarray(seconds, dtype=float)
    if s.size == 0:
        raise ValueError("no latencies to summarise")
    fps = s.size / s.sum()
    p50, p95, p99 = np.percentile(s, [50, 95, 99]) * 1e3
    return {
        "frames": int(s.size),
        "fps": float(fps),
        "mean_ms": float(s.mean() * 1e3),
        "p50_ms": float(p50),
        "p95_ms": float(p95),
        "p99_ms": float(p99),
        "max_ms": float(s.max() * 1e3),
        "realtime_factor": float(fps / acquisition_fps),
        "meets_realtime": bool(fps >= acquisition_fps),
        "meets_goal": bool(fps >= goal_factor * acquisition_fps),
        "p99_within_frame_interval": bool(p99 <= 1e3 / acquisition_fps),
    }


def _scan_arrays(data, max_frames: int) -> tuple[str, dict]:
    """The first scan of the split (key order), cut to ``max_frames`` frames."""
    scan = sorted(data.scans, key=lambda s: s.key)[0]
    n = min(scan.n_frames, max_frames)
    arrays = {
        name: scan.read(name, 0, n if name not in ("flow", "local", "local_params") else n - 1) for name in scan.arrays
    }
    return scan.key, arrays


def _window_batch(arrays, has, t: int, T: int) -> dict:
    """The trailing window of frame t (frames max(0, t-T+1) .. t) as a batch of one."""
    from ultrasodm.training.data import Scan, scan_window

    s = max(0, t - T + 1)
    item = scan_window(Scan("bench", len(arrays["frames"]), arrays), s, t + 1 - s, has)
    return {k: v[None] for k, v in item.items() if k not in ("local", "local_params")}


def _rerun_window(model, batch, settings) -> torch.Tensor:
    """What a non-streaming system does per new frame: the network on the whole trailing window."""
    from ultrasodm.uncertainty.mc_dropout import mc_dropout_predict

    if settings.k > 0:
        return mc_dropout_predict(model, batch, settings.k, settings.seed, settings.passes_per_call)[0]
    with torch.no_grad():
        return model(batch)["params"]


def _new_frame_inputs(frames, t: int, flow_fn, encoder) -> None:
    """What a live system computes for frame t before the model: the flow of the new pair and the
    embedding of the new frame."""
    from ultrasodm.priors.contrastive import embed_frames

    if flow_fn is not None:
        flow_fn(frames[t - 1], frames[t])
    if encoder is not None:
        embed_frames(encoder, frames[t : t + 1])


def _interleaved(predictor, model, arrays, has, T, settings, flow_fn, encoder) -> dict[str, np.ndarray]:
    """Per new frame, in turn: the streaming push, the window re-run, the inputs (so that a burst of
    load from elsewhere hits all three alike). Seconds (N-1,) each, and the largest difference of
    the two predictions of the newest pair."""
    predictor.reset()
    frames = arrays["frames"]
    n = len(frames)
    out = {name: np.zeros(n - 1) for name in ("stream", "window", "inputs")}
    diff = 0.0
    for t in range(n):
        start = time.perf_counter()
        res = predictor.push_from(arrays, t)
        if t == 0:
            continue
        out["stream"][t - 1] = time.perf_counter() - start
        start = time.perf_counter()
        mu = _rerun_window(model, _window_batch(arrays, has, t, T), settings)
        out["window"][t - 1] = time.perf_counter() - start
        start = time.perf_counter()
        _new_frame_inputs(frames, t, flow_fn, encoder)
        out["inputs"][t - 1] = time.perf_counter() - start
        diff = max(diff, float(np.abs(mu[0, -1].float().cpu().numpy() - res.immediate.params).max()))
    out["max_abs_difference"] = np.float64(diff)
    return out


def run_streaming_benchmark(
    model_path, split_files, settings: StreamingSettings, thresholds_path=None, encoder_path=None, log=print
) -> dict:
    """Stream one test scan and re-run its windows; returns the JSON-ready result (with a
    ``per_frame`` table)."""
    from ultrasodm.models.registry import load_model
    from ultrasodm.models.variants import needs_flow, needs_priors
    from ultrasodm.predict.streaming import StreamingPredictor
    from ultrasodm.training.data import SplitFiles, load_split
    from ultrasodm.uncertainty.gate import load_thresholds

    model, record = load_model(model_path)
    spec = record["spec"]
    has = {"flow": needs_flow(spec), "embedding": needs_priors(spec), "group": needs_priors(spec)}
    files = SplitFiles(
        split_files["cache"],
        split_files.get("flow") if has["flow"] else None,
        split_files.get("embedding") if has["embedding"] else None,
        split_files.get("group") if has["group"] else None,
    )
    key, arrays = _scan_arrays(load_split(files), settings.max_frames)
    n = len(arrays["frames"])
    if n < 3:
        raise DataError(f"{split_files['cache']}: scan {key} has {n} frames; the benchmark needs >= 3")
    T = int(settings.window or record.get("window") or 7)
    thresholds = load_thresholds(thresholds_path) if thresholds_path and settings.k > 0 else None
    predictor = StreamingPredictor(model, T, settings.k, settings.seed, settings.passes_per_call, thresholds)

    flow_fn = encoder = None
    if has["flow"]:
        from ultrasodm.priors.flow import flow_estimator

        fc = dict(settings.flow or {})
        flow_fn = flow_estimator(fc.get("method", "dis"), fc.get("dis_preset", "medium"), fc.get("dis_finest_scale", 0))
    if has["embedding"] and encoder_path is not None:
        from ultrasodm.priors.contrastive import load_encoder

        encoder, _ = load_encoder(encoder_path)

    if settings.warmup_frames > 0:
        warm = {
            name: v[: settings.warmup_frames + (0 if name in ("flow", "local", "local_params") else 1)]
            for name, v in arrays.items()
        }
        _interleaved(predictor, model, warm, has, T, settings, flow_fn, encoder)
    log(f"{n} frames of {key} (T={T}, K={settings.k}): streaming, window re-run and inputs, frame by frame")
    timed = _interleaved(predictor, model, arrays, has, T, settings, flow_fn, encoder)
    stream_s, window_s, inputs_s = timed["stream"], timed["window"], timed["inputs"]

    methods = {
        "stream": stream_s,
        "window": window_s,
        "inputs": inputs_s,
        "stream+inputs": stream_s + inputs_s,
        "window+inputs": window_s + inputs_s,
    }
    summary = {m: latency_summary(s, settings.acquisition_fps, settings.goal_factor) for m, s in methods.items()}
    diff = float(timed["max_abs_difference"])
    per_frame = [
        {"frame": t + 1, "method": m, "seconds": float(s[t])} for m, s in methods.items() for t in range(n - 1)
    ]
    return {
        "settings": asdict(settings) | {"window": T},
        "model": str(model_path),
        "variant": record.get("variant"),
        "scan": key,
        "image_size": list(arrays["frames"].shape[1:]),
        "embedding_timed": encoder is not None,
        "gate_levels": thresholds is not None,
        "summary": summary,
        "speedup_p50": summary["window"]["p50_ms"] / summary["stream"]["p50_ms"],
        "speedup_fps": summary["stream"]["fps"] / summary["window"]["fps"],
        "max_abs_difference_stream_vs_window": diff,
        "machine": machine_info(),
        "per_frame": per_frame,
    }


def write_streaming(result: dict, json_path, csv_path) -> None:
    import pandas as pd

    write_json(json_path, {k: v for k, v in result.items() if k != "per_frame"})
    with atomic_path(csv_path) as tmp:
        pd.DataFrame(result["per_frame"]).to_csv(tmp, index=False, float_format="%.6g")


_COLORS = {
    "stream": "tab:blue",
    "window": "tab:red",
    "stream+inputs": "tab:cyan",
    "window+inputs": "tab:orange",
    "inputs": "tab:gray",
}


def plot_streaming(result: dict, png_path, pdf_path) -> None:
    """Left: latency per frame; right: frames per second against 1x and the goal."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    s = result["settings"]
    budget_ms = 1e3 / s["acquisition_fps"]
    fig, (ax_l, ax_r) = plt.subplots(1, 2, figsize=(11, 4.2), gridspec_kw={"width_ratios": [1.6, 1]})
    frames: dict[str, list] = {}
    for row in result["per_frame"]:
        frames.setdefault(row["method"], []).append((row["frame"], row["seconds"] * 1e3))
    for method in ("window", "stream", "stream+inputs"):
        pts = np.array(frames[method])
        ax_l.plot(pts[:, 0], pts[:, 1], lw=0.9, color=_COLORS[method], label=method)
    ax_l.axhline(budget_ms, color="k", ls="--", lw=0.8, label=f"frame interval at {s['acquisition_fps']:g} fps")
    ax_l.axhline(budget_ms / s["goal_factor"], color="k", ls=":", lw=0.8, label=f"{s['goal_factor']:g}x real time")
    ax_l.set_yscale("log")
    ax_l.set_xlabel("frame")
    ax_l.set_ylabel("latency per new frame (ms)")
    ax_l.legend(fontsize=7)
    ax_l.grid(True, which="both", alpha=0.3)

    names = ["window", "window+inputs", "stream", "stream+inputs"]
    summ = result["summary"]
    fps = [summ[m]["fps"] for m in names]
    bars = ax_r.bar(range(len(names)), fps, color=[_COLORS[m] for m in names])
    for b, m in zip(bars, names):
        ax_r.text(
            b.get_x() + b.get_width() / 2,
            b.get_height(),
            f"{summ[m]['fps']:.3g}\np99 {summ[m]['p99_ms']:.0f} ms",
            ha="center",
            va="bottom",
            fontsize=7,
        )
    ax_r.axhline(s["acquisition_fps"], color="k", ls="--", lw=0.8, label="real time")
    ax_r.axhline(s["goal_factor"] * s["acquisition_fps"], color="k", ls=":", lw=0.8, label="goal")
    ax_r.set_xticks(range(len(names)), names, rotation=20, fontsize=8)
    ax_r.set_ylabel("frames per second")
    ax_r.set_yscale("log")
    ax_r.legend(fontsize=7)
    ax_r.grid(True, axis="y", which="both", alpha=0.3)
    fig.suptitle(
        f"Streaming inference, {result['variant']}, K={s['k']}, T={s['window']}, "
        f"{result['image_size'][0]}x{result['image_size'][1]} px, {result['machine']['torch_threads']} CPU threads",
        fontsize=9,
    )
    fig.tight_layout()
    save_figure(fig, [png_path, pdf_path])


def benchmark_streaming(
    model_path,
    split_files: dict,
    settings: StreamingSettings,
    json_path,
    csv_path,
    png_path,
    pdf_path,
    thresholds_path=None,
    encoder_path=None,
    threads: int = 1,
) -> dict:
    """The rule ``benchmark_streaming``: run, write JSON + per-frame CSV, draw the figure."""
    set_threads(threads)
    result = run_streaming_benchmark(
        model_path,
        split_files,
        settings,
        thresholds_path,
        encoder_path,
        log=lambda line: print(line, file=sys.stderr, flush=True),
    )
    write_streaming(result, json_path, csv_path)
    plot_streaming(result, png_path, pdf_path)
    summ = result["summary"]
    print(
        f"stream {summ['stream']['fps']:.1f} fps (p99 {summ['stream']['p99_ms']:.1f} ms), window re-run "
        f"{summ['window']['fps']:.1f} fps; max |stream - window| {result['max_abs_difference_stream_vs_window']:.2g}",
        file=sys.stderr,
    )
    return result
