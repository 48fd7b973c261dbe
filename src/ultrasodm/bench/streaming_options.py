"""The options for fast CPU streaming, side by side in one run (the table of docs/streaming_options.md).

Every option is a :class:`ultrasodm.predict.streaming.StreamingPredictor` of the same trained model
(K MC-dropout passes, gate levels) pushed the same frames of one test scan; the options take turns
frame by frame, so that load from elsewhere on a shared machine hits all alike. Each is warmed up
on the first frames (the growing window, one graph per shape) before its frames are timed; the
per-frame inputs (DIS flow, contrastive embedding eager / TorchScript) are timed the same way.

Options (the two-thread ones in a second pass over the same frames, see ``run_options``): eager
torch on 1 and 2 intra-op threads; TorchScript (trace + freeze); ONNX Runtime on 1
and 2 threads; ONNX Runtime with the K regressor passes one call each (``passes_per_call = 1``,
against one batch of K); ``torch.compile`` (inductor) of the same two parts, compiled for the full
window after the warm-up (its compile time is reported).

    python -m ultrasodm.bench.streaming_options --model model.pt --cache test.h5 --flow flow.h5 \\
        --embedding emb.h5 --group groups.h5 --encoder encoder.pt --out options.json [--no-compile]
"""

from __future__ import annotations

import argparse
import time
from contextlib import contextmanager

import torch

from ultrasodm.bench.scaling import machine_info
from ultrasodm.bench.streaming import _embedder, _scan_arrays, latency_summary
from ultrasodm.core.utils import set_threads, write_json
from ultrasodm.models.registry import load_model
from ultrasodm.uncertainty.gate import Thresholds


@contextmanager
def _threads(n: int):
    before = torch.get_num_threads()
    torch.set_num_threads(n)
    try:
        yield
    finally:
        torch.set_num_threads(before)


def _compiled(predictor):
    """The predictor's two parts by torch.compile (inductor, static shapes)."""
    predictor._trunk = torch.compile(predictor._trunk, dynamic=False)
    predictor._window_part = torch.compile(predictor._window_part, dynamic=False)
    return predictor


def run_options(model_path, files: dict, encoder_path, k=10, window=7, max_frames=120, warmup=10, compile=True):
    # here, not at the top: it loads OpenCV, which importing this module does not
    from ultrasodm.predict.streaming import StreamingPredictor
    from ultrasodm.priors.contrastive import load_encoder
    from ultrasodm.priors.flow import flow_estimator
    from ultrasodm.training.data import SplitFiles, load_split

    set_threads(1)
    model, record = load_model(model_path)
    data = load_split(SplitFiles(files["cache"], files["flow"], files["embedding"], files["group"]), in_memory=False)
    key, arrays = _scan_arrays(data, max_frames)
    n = len(arrays["frames"])
    thresholds = Thresholds(1e-4, 1e-3)  # gate levels are a lookup; their values do not change the time

    def make(engine, **kw):
        return StreamingPredictor(model, window, k, 0, kw.pop("passes_per_call", None), thresholds, engine=engine, **kw)

    options = {  # name -> (predictor, torch threads)
        "torch eager, 1 thread": (make("torch"), 1),
        "torch eager, 2 threads": (make("torch"), 2),
        "TorchScript trace + freeze, 1 thread": (make("torchscript"), 1),
        "ONNX Runtime, 1 thread": (make("onnxruntime"), 1),
        "ONNX Runtime, 2 threads": (make("onnxruntime", threads=2), 1),
        "ONNX Runtime, K head passes one call each": (make("onnxruntime", passes_per_call=1), 1),
    }
    if compile:
        options["torch.compile (inductor), 1 thread"] = (make("torch"), 1)
    flow_fn = flow_estimator("dis", "medium", 0)
    encoder, _ = load_encoder(encoder_path)
    inputs = {"eager": _embedder(encoder, "torch"), "TorchScript": _embedder(encoder, "torchscript")}

    extra = {}
    for name, (p, threads) in options.items():
        with _threads(threads):
            for t in range(warmup):
                p.push_from(arrays, t)
        if name.startswith("torch.compile"):
            start = time.perf_counter()
            _compiled(p).push_from(arrays, warmup)  # compiles the full-window graphs
            extra[name] = {"compile_seconds": time.perf_counter() - start}
    seconds = {name: [] for name in options} | {f"inputs ({e} embedding)": [] for e in inputs}
    first = warmup + (1 if compile else 0)
    # Two passes over the same frames: the one-thread options (and the inputs) in turn, then the
    # two-thread ones in turn: a second OpenMP thread keeps spinning after its call and would slow
    # down whatever runs next on a two-core machine.
    single = [name for name, (p, threads) in options.items() if threads == 1 and p.threads == 1]
    passes = [single + list(inputs), [name for name in options if name not in single]]
    for names in passes:
        for t in range(first, n):
            for name in names:
                start = time.perf_counter()
                if name in options:
                    p, threads = options[name]
                    with _threads(threads):
                        start = time.perf_counter()
                        p.push_from(arrays, t)
                else:
                    flow_fn(arrays["frames"][t - 1], arrays["frames"][t])
                    inputs[name](arrays["frames"][t : t + 1])
                seconds[name if name in options else f"inputs ({name} embedding)"].append(time.perf_counter() - start)
    rows = {name: latency_summary(s, 20.0, 2.0) | extra.get(name, {}) for name, s in seconds.items()}
    return {
        "model": str(model_path),
        "variant": record.get("variant"),
        "scan": key,
        "k": k,
        "window": window,
        "frames_timed": n - first,
        "image_size": list(arrays["frames"].shape[1:]),
        "machine": machine_info(),
        "options": rows,
    }


def markdown_table(result: dict) -> str:
    lines = ["| option | fps | mean ms | p50 ms | p95 ms | p99 ms | note |", "|---|---:|---:|---:|---:|---:|---|"]
    for name, r in result["options"].items():
        note = f"compile {r['compile_seconds']:.0f} s" if "compile_seconds" in r else ""
        lines.append(
            f"| {name} | {r['fps']:.1f} | {r['mean_ms']:.1f} | {r['p50_ms']:.1f} | {r['p95_ms']:.1f} | "
            f"{r['p99_ms']:.1f} | {note} |"
        )
    return "\n".join(lines)


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    for name in ("model", "cache", "flow", "embedding", "group", "encoder", "out"):
        ap.add_argument(f"--{name}", required=True)
    ap.add_argument("--k", type=int, default=10)
    ap.add_argument("--window", type=int, default=7)
    ap.add_argument("--max-frames", type=int, default=120)
    ap.add_argument("--no-compile", action="store_true")
    a = ap.parse_args(argv)
    files = {"cache": a.cache, "flow": a.flow, "embedding": a.embedding, "group": a.group}
    result = run_options(a.model, files, a.encoder, a.k, a.window, a.max_frames, compile=not a.no_compile)
    write_json(a.out, result)
    print(markdown_table(result))


if __name__ == "__main__":
    main()
