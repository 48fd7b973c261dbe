"""Streaming cost per frame of each uncertainty estimator (rule ``benchmark_estimators``).

When frame t arrives, each estimator scores the newest pair on the trailing window of T frames
(frames t-T+1 .. t, as ``ultrasodm.bench.streaming``'s re-run baseline does), with the variant's
trained seeds:

- ``mc_dropout``: K dropout passes of one seed, the trunk shared (``mc_dropout_samples``);
- ``ensemble``: one deterministic pass of every seed (S passes);
- ``heteroscedastic``: one deterministic pass of one seed (mean and variance come out together);
- ``combined``: one deterministic pass of every seed (S passes; each gives mean and variance).

The estimators are timed in turn for each frame, so a burst of load elsewhere on a shared machine
hits all of them alike. Reported per estimator: median and 90th percentile ms per frame, and the
forward passes per frame. The per-frame inputs (flow, embedding) are the same for all estimators
and are left out (``ultrasodm.bench.streaming`` measures them).
"""

from __future__ import annotations

import sys
import time
from typing import Callable, Mapping, Sequence

import numpy as np
import torch

from ultrasodm.bench.scaling import machine_info
from ultrasodm.bench.streaming import _scan_arrays, _window_batch
from ultrasodm.core.errors import DataError
from ultrasodm.core.utils import set_threads, write_json
from ultrasodm.models.registry import load_model
from ultrasodm.uncertainty.estimators import available_estimators
from ultrasodm.uncertainty.heteroscedastic import aleatoric_sigma2
from ultrasodm.uncertainty.mc_dropout import mc_dropout_predict


def _estimator_fns(models: Sequence[torch.nn.Module], names: Sequence[str], k: int, seed: int) -> dict[str, Callable]:

    def ensemble(batch):
        return torch.stack([m(batch)["params"] for m in models]).var(0, unbiased=False).sum(-1)

    def combined(batch):
        outs = [m(batch) for m in models]
        mu = torch.stack([o["params"] for o in outs])
        alea = torch.stack([m.scaling.variance(o["log_var"]).sum(-1) for m, o in zip(models, outs)])
        return alea.mean(0) + mu.var(0, unbiased=False).sum(-1)

    fns = {
        "mc_dropout": lambda batch: mc_dropout_predict(models[0], batch, k, seed)[1],
        "ensemble": ensemble,
        "heteroscedastic": lambda batch: aleatoric_sigma2(models[0], batch),
        "combined": combined,
    }
    return {n: fns[n] for n in names}


def passes_per_frame(name: str, k: int, n_seeds: int) -> str:
    return {
        "mc_dropout": f"1 trunk + {k} stochastic",
        "ensemble": f"{n_seeds} full",
        "heteroscedastic": "1 full",
        "combined": f"{n_seeds} full",
    }[name]


@torch.no_grad()
def benchmark_estimators(
    model_paths: Sequence[str],
    split_files: Mapping[str, str | None],
    out_json,
    *,
    variant: str,
    candidates: Sequence[str],
    k: int,
    seed: int = 0,
    window: int | None = None,
    max_frames: int = 60,
    warmup_frames: int = 4,
    threads: int = 1,
) -> dict:
    """Time every available estimator of ``variant`` on the first test scan; write ``out_json``."""
    # here, not at the top: it loads OpenCV, which importing this module does not
    from ultrasodm.training.data import SplitFiles, load_split

    set_threads(threads)
    loaded = [load_model(p) for p in model_paths]
    models = [m.eval() for m, _ in loaded]
    spec = loaded[0][1]["spec"]
    if spec["model"] != "network":
        raise DataError(f"{model_paths[0]}: variant {variant} has no network, hence no uncertainty estimators")
    names = available_estimators(candidates, len(models), bool(spec.get("heteroscedastic", False)))
    files = SplitFiles(
        split_files["cache"], split_files.get("flow"), split_files.get("embedding"), split_files.get("group")
    ).for_spec(spec)
    data = load_split(files, in_memory=False)  # one scan is read
    key, arrays = _scan_arrays(data, max_frames)
    n = len(arrays["frames"])
    T = int(window) if window else int(loaded[0][1].get("window", 7))
    if n < 3:
        raise DataError(f"{split_files['cache']}: scan {key} has {n} frames; the benchmark needs >= 3")
    fns = _estimator_fns(models, names, k, seed)
    times: dict[str, list[float]] = {name: [] for name in names}
    for t in range(1, n):
        batch = _window_batch(arrays, data.has, t, T)
        for name, fn in fns.items():
            t0 = time.perf_counter()
            fn(batch)
            if t > warmup_frames:
                times[name].append(time.perf_counter() - t0)
    rows = []
    for name, secs in times.items():
        ms = 1e3 * np.asarray(secs)
        rows.append(
            {
                "estimator": name,
                "frames": int(ms.size),
                "ms_per_frame_p50": float(np.median(ms)) if ms.size else None,
                "ms_per_frame_p90": float(np.quantile(ms, 0.9)) if ms.size else None,
                "forward_passes": passes_per_frame(name, k, len(models)),
            }
        )
    result = {
        "variant": variant,
        "scan": key,
        "window": T,
        "k": int(k),
        "seeds": len(models),
        "threads": int(threads),
        "machine": machine_info(),
        "note": "trailing-window recomputation per new frame; the machine may be shared: upper bounds",
        "estimators": rows,
    }
    write_json(out_json, result)
    print(
        f"estimator cost {variant}: " + ", ".join(f"{r['estimator']} {r['ms_per_frame_p50']:.1f} ms" for r in rows),
        file=sys.stderr,
    )
    return result
