"""Streaming benchmark: frames per second and per-frame latency of the full model with K MC-dropout
passes, streamed one frame at a time (``ultrasodm.predict.streaming``) against re-running the network on
the trailing window for every new frame, in one run, against the acquisition rate (20 fps; goal:
2x real time = 40 fps).

Per frame t >= 1 of one test scan, three latencies are recorded (seconds), in turn for each frame
(so that a burst of load from elsewhere on a shared machine hits all three alike):

- ``stream``: ``StreamingPredictor.push`` (new pair's features, window head, K regressor passes,
  gate level) with the configured engine (``engine``: ONNX Runtime by default), and
  ``stream[<engine>]`` the same with each engine of ``compare_engines`` (eager torch by default:
  what streaming was before), so the speed-up is measured in the same run;
- ``window``: what a non-streaming system does when a frame arrives: ``mc_dropout_predict`` on the
  trailing window of T frames (the network on all T-1 pairs; K passes sharing the trunk, as the
  project's window predictor does);
- ``inputs``: the per-frame inputs a live system must also compute: the optical flow of the new
  pair (OpenCV, the pipeline's flow settings) and the contrastive embedding of the new frame (by
  the same engine, TorchScript for ONNX Runtime; ``inputs[<engine>]`` by the compared ones). DBSCAN group labels are whole-scan
  and are taken from the pipeline (not timed).

``stream+inputs`` is the end-to-end live latency. The per-frame work runs on one intra-op thread
(``threads``): its operators are small, and a second thread only adds synchronisation (on the
shared machine two threads were many times slower, docs/streaming_options.md); the rule still
holds two cores, so that nothing else of the workflow runs beside it. The streamed and re-run outputs are compared
(max |difference| in the JSON): the speed-up is for the same numbers.
"""

from __future__ import annotations

import sys
import time
from dataclasses import asdict, dataclass

import matplotlib.pyplot as plt  # Agg: set by ultrasodm.reporting.figures before any figure
import numpy as np
import pandas as pd
import torch
from matplotlib.ticker import ScalarFormatter

from ultrasodm.bench.scaling import machine_info
from ultrasodm.core.errors import DataError
from ultrasodm.core.utils import atomic_path, set_threads, write_json
from ultrasodm.models.registry import load_model
from ultrasodm.models.variants import needs_flow, needs_priors
from ultrasodm.predict.engines import engine_part
from ultrasodm.reporting.figures import save_figure
from ultrasodm.uncertainty.gate import load_thresholds
from ultrasodm.uncertainty.mc_dropout import mc_dropout_predict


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
    engine: str = "onnxruntime"  # what runs the streamed network's parts (predict.engines.ENGINES)
    compare_engines: tuple[str, ...] = ("torch",)  # measured beside it in the same run
    threads: int = 1  # intra-op threads of the per-frame work

    @classmethod
    def from_dict(cls, values: dict) -> "StreamingSettings":
        unknown = set(values) - set(cls.__dataclass_fields__)
        if unknown:
            raise ValueError(f"unknown streaming benchmark settings: {sorted(unknown)}")
        values = dict(values)
        if "compare_engines" in values:
            values["compare_engines"] = tuple(values["compare_engines"] or ())
        return cls(**values)

    @property
    def engines(self) -> tuple[str, ...]:
        """The configured engine first, then the compared ones (each once)."""
        return tuple(dict.fromkeys((self.engine, *self.compare_engines)))


def method_names(settings: StreamingSettings, engine: str) -> tuple[str, str]:
    """(stream, inputs) method names of ``engine``: plain for the configured one."""
    return ("stream", "inputs") if engine == settings.engine else (f"stream[{engine}]", f"inputs[{engine}]")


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
    # here, not at the top: it loads OpenCV, which importing this module does not
    from ultrasodm.training.data import Scan, scan_window

    s = max(0, t - T + 1)
    item = scan_window(Scan("bench", len(arrays["frames"]), arrays), s, t + 1 - s, has)
    return {k: v[None] for k, v in item.items() if k not in ("local", "local_params")}


def _rerun_window(model, batch, settings) -> torch.Tensor:
    """What a non-streaming system does per new frame: the network on the whole trailing window."""
    if settings.k > 0:
        return mc_dropout_predict(model, batch, settings.k, settings.seed, settings.passes_per_call)[0]
    with torch.no_grad():
        return model(batch)["params"]


def _embedder(encoder, engine: str):
    """frames uint8 (n, h, w) -> embeddings, the frame encoder run by ``engine``; by TorchScript
    for ``onnxruntime``: the encoder's adaptive pooling onto 4 x 4 (from 4 x 5 at 64 x 80 px) has
    no ONNX form."""
    # here, not at the top: it loads OpenCV, which importing this module does not
    from ultrasodm.priors.contrastive import frames_to_tensor

    part = engine_part("torchscript" if engine == "onnxruntime" else engine, encoder.eval())

    def embed(frames):
        with torch.inference_mode():
            return part(frames_to_tensor(frames, "cpu"))

    return embed


def _new_frame_inputs(frames, t: int, flow_fn, embed) -> None:
    """What a live system computes for frame t before the model: the flow of the new pair and the
    embedding of the new frame."""
    if flow_fn is not None:
        flow_fn(frames[t - 1], frames[t])
    if embed is not None:
        embed(frames[t : t + 1])


def _interleaved(predictors, model, arrays, has, T, settings, flow_fn, embedders) -> dict[str, np.ndarray]:
    """Per new frame, in turn: the streaming push and the inputs of each engine, and the window
    re-run (so that a burst of load from elsewhere hits all alike). Seconds (N-1,) per method, and
    the largest difference between the streamed and the re-run prediction of the newest pair."""
    frames = arrays["frames"]
    n = len(frames)
    for predictor in predictors.values():
        predictor.reset()
    names = {e: method_names(settings, e) for e in predictors}
    out = {name: np.zeros(n - 1) for pair in names.values() for name in pair} | {"window": np.zeros(n - 1)}
    diff = 0.0
    for t in range(n):
        results = {}
        for engine, predictor in predictors.items():
            start = time.perf_counter()
            results[engine] = predictor.push_from(arrays, t)
            if t > 0:
                out[names[engine][0]][t - 1] = time.perf_counter() - start
        if t == 0:
            continue
        start = time.perf_counter()
        mu = _rerun_window(model, _window_batch(arrays, has, t, T), settings)
        out["window"][t - 1] = time.perf_counter() - start
        for engine in predictors:
            start = time.perf_counter()
            _new_frame_inputs(frames, t, flow_fn, embedders.get(engine))
            out[names[engine][1]][t - 1] = time.perf_counter() - start
        window_mu = mu[0, -1].float().cpu().numpy()
        diff = max(diff, *(float(np.abs(window_mu - r.immediate.params).max()) for r in results.values()))
    out["max_abs_difference"] = np.float64(diff)
    return out


def run_streaming_benchmark(
    model_path, split_files, settings: StreamingSettings, thresholds_path=None, encoder_path=None, log=print
) -> dict:
    """Stream one test scan and re-run its windows; returns the JSON-ready result (with a
    ``per_frame`` table)."""
    # here, not at the top: it loads OpenCV, which importing this module does not
    from ultrasodm.predict.streaming import StreamingPredictor
    from ultrasodm.training.data import SplitFiles, flow_context_pairs, load_split

    model, record = load_model(model_path)
    spec = record["spec"]
    has = {"flow": needs_flow(spec), "embedding": needs_priors(spec), "group": needs_priors(spec)}
    has["flow_context"] = flow_context_pairs(spec)
    files = SplitFiles(
        split_files["cache"],
        split_files.get("flow") if has["flow"] else None,
        split_files.get("embedding") if has["embedding"] else None,
        split_files.get("group") if has["group"] else None,
    )
    key, arrays = _scan_arrays(load_split(files, in_memory=False), settings.max_frames)  # one scan is read
    n = len(arrays["frames"])
    if n < 3:
        raise DataError(f"{split_files['cache']}: scan {key} has {n} frames; the benchmark needs >= 3")
    T = int(settings.window or record.get("window") or 7)
    thresholds = load_thresholds(thresholds_path) if thresholds_path and settings.k > 0 else None
    predictors = {
        engine: StreamingPredictor(
            model, T, settings.k, settings.seed, settings.passes_per_call, thresholds, engine=engine
        )
        for engine in settings.engines
    }

    flow_fn = encoder = None
    if has["flow"]:
        # here, not at the top: it loads OpenCV, which importing this module does not
        from ultrasodm.priors.flow import flow_estimator

        fc = dict(settings.flow or {})
        flow_fn = flow_estimator(fc.get("method", "dis"), fc.get("dis_preset", "medium"), fc.get("dis_finest_scale", 0))
    if has["embedding"] and encoder_path is not None:
        # here, not at the top: it loads OpenCV, which importing this module does not
        from ultrasodm.priors.contrastive import load_encoder

        encoder, _ = load_encoder(encoder_path)
    embedders = {} if encoder is None else {engine: _embedder(encoder, engine) for engine in settings.engines}

    # Warm-up: allocator, kernel selection, and one engine graph per window length (the growing
    # window of the first T-1 frames), so that no export is timed.
    if settings.warmup_frames > 0:
        warm = {
            name: v[: settings.warmup_frames + (0 if name in ("flow", "local", "local_params") else 1)]
            for name, v in arrays.items()
        }
        _interleaved(predictors, model, warm, has, T, settings, flow_fn, embedders)
    log(
        f"{n} frames of {key} (T={T}, K={settings.k}): streaming ({', '.join(settings.engines)}), window "
        "re-run and inputs, frame by frame"
    )
    timed = _interleaved(predictors, model, arrays, has, T, settings, flow_fn, embedders)
    methods = {"stream": timed["stream"], "window": timed["window"], "inputs": timed["inputs"]}
    methods["stream+inputs"] = timed["stream"] + timed["inputs"]
    methods["window+inputs"] = timed["window"] + timed["inputs"]
    for engine in settings.engines[1:]:
        stream, inputs = method_names(settings, engine)
        methods |= {stream: timed[stream], inputs: timed[inputs], f"{stream}+{inputs}": timed[stream] + timed[inputs]}
    summary = {m: latency_summary(s, settings.acquisition_fps, settings.goal_factor) for m, s in methods.items()}
    diff = float(timed["max_abs_difference"])
    per_frame = [
        {"frame": t + 1, "method": m, "seconds": float(s[t])} for m, s in methods.items() for t in range(n - 1)
    ]
    return {
        "settings": asdict(settings) | {"window": T, "compare_engines": list(settings.compare_engines)},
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
_OTHER_COLORS = ["tab:purple", "tab:brown", "tab:olive", "tab:pink"]


def _figure_methods(result: dict) -> list[str]:
    """Methods drawn: the window re-run, the configured engine's stream, each compared engine's
    stream + inputs, and the configured engine's stream + inputs (the live latency) last."""
    names = [m for m in result["summary"] if m.startswith("stream[") and "+" in m]
    return ["window+inputs", *names, "stream", "stream+inputs"]


def _color(method: str, names: list[str]) -> str:
    if method in _COLORS:
        return _COLORS[method]
    others = [m for m in names if m not in _COLORS]
    return _OTHER_COLORS[others.index(method) % len(_OTHER_COLORS)]


def plot_streaming(result: dict, png_path, pdf_path) -> None:
    """Left: latency per frame; middle: latency percentiles against the frame interval; right:
    frames per second against the acquisition rate and the goal."""
    s = result["settings"]
    budget_ms = 1e3 / s["acquisition_fps"]
    goal_fps = s["goal_factor"] * s["acquisition_fps"]
    names = _figure_methods(result)
    summ = result["summary"]
    fig, (ax_l, ax_m, ax_r) = plt.subplots(1, 3, figsize=(15, 4.4), gridspec_kw={"width_ratios": [1.5, 1.2, 1]})
    frames: dict[str, list] = {}
    for row in result["per_frame"]:
        frames.setdefault(row["method"], []).append((row["frame"], row["seconds"] * 1e3))
    for method in names:
        pts = np.array(frames[method])
        ax_l.plot(pts[:, 0], pts[:, 1], lw=0.9, color=_color(method, names), label=method)
    for ax in (ax_l, ax_m):
        ax.axhline(budget_ms, color="k", ls="--", lw=0.8, label=f"frame interval ({s['acquisition_fps']:g} fps)")
        ax.axhline(1e3 / goal_fps, color="k", ls=":", lw=0.8, label=f"goal ({goal_fps:g} fps)")
        ax.set_yscale("log")
        ax.grid(True, which="both", alpha=0.3)
    ax_l.set_xlabel("frame")
    ax_l.set_ylabel("latency per new frame (ms)")
    ax_l.legend(fontsize=6)

    width = 0.8 / 3
    x = np.arange(len(names))
    for j, (pct, shade) in enumerate((("p50", 0.45), ("p95", 0.7), ("p99", 1.0))):
        values = [summ[m][f"{pct}_ms"] for m in names]
        ax_m.bar(x + (j - 1) * width, values, width, color=[_color(m, names) for m in names], alpha=shade, label=pct)
    ax_m.set_xticks(x, names, rotation=25, ha="right", fontsize=7)
    ax_m.set_ylabel("latency percentile (ms): p50, p95, p99")
    ax_m.legend(fontsize=6)

    fps = [summ[m]["fps"] for m in names]
    bars = ax_r.bar(x, fps, color=[_color(m, names) for m in names])
    for b, m in zip(bars, names):
        ax_r.text(
            b.get_x() + b.get_width() / 2,
            b.get_height(),
            f"{summ[m]['fps']:.3g}\np99 {summ[m]['p99_ms']:.0f} ms",
            ha="center",
            va="bottom",
            fontsize=6,
        )
    ax_r.axhline(s["acquisition_fps"], color="k", ls="--", lw=0.8, label=f"acquisition ({s['acquisition_fps']:g} fps)")
    ax_r.axhline(goal_fps, color="k", ls=":", lw=0.8, label=f"goal ({goal_fps:g} fps)")
    ax_r.set_xticks(x, names, rotation=25, ha="right", fontsize=7)
    ax_r.set_ylabel("frames per second")
    ax_r.set_yscale("log")
    ax_r.legend(fontsize=6)
    ax_r.grid(True, axis="y", which="both", alpha=0.3)
    for ax in (ax_l, ax_m, ax_r):  # plain numbers on the log axes (not 6 x 10^1)
        ax.yaxis.set_major_formatter(ScalarFormatter())
        ax.yaxis.set_minor_formatter(ScalarFormatter())
        ax.tick_params(axis="y", which="minor", labelsize=6)
    fig.suptitle(
        f"Streaming inference, {result['variant']}, K={s['k']}, T={s['window']}, "
        f"{result['image_size'][0]}x{result['image_size'][1]} px, engine {s['engine']}, "
        f"{result['machine']['torch_threads']} intra-op thread(s)",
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
    # The rule holds ``threads`` cores so that nothing else runs beside it; the per-frame work runs
    # on settings.threads of them (see the module docstring).
    set_threads(settings.threads)
    result = run_streaming_benchmark(
        model_path,
        split_files,
        settings,
        thresholds_path,
        encoder_path,
        log=lambda line: print(line, file=sys.stderr, flush=True),
    )
    result["cores_reserved"] = int(threads)
    write_streaming(result, json_path, csv_path)
    plot_streaming(result, png_path, pdf_path)
    summ = result["summary"]
    print(
        f"stream+inputs {summ['stream+inputs']['fps']:.1f} fps (p99 {summ['stream+inputs']['p99_ms']:.1f} ms), "
        f"stream {summ['stream']['fps']:.1f} fps (p99 {summ['stream']['p99_ms']:.1f} ms), window re-run "
        f"{summ['window']['fps']:.1f} fps; max |stream - window| {result['max_abs_difference_stream_vs_window']:.2g}",
        file=sys.stderr,
    )
    return result
