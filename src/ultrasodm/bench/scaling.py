"""Sequence scaling of the temporal module: Mamba against a transformer encoder of the same width
and depth, for sequence lengths 64 ... 4096 frames (TUS-REC2025 scans have ~1600 frames).

Three ways to run a sequence of L frame tokens (batch 1, (1, L, D)):

- ``mamba`` / ``forward`` and ``forward_backward``: the parallel selective scan over the whole
  sequence (what training and the window predictor use);
- ``mamba`` / ``step``: the recurrent form, one frame at a time with a constant-size state (O(1)
  per frame: what a stream carrying Mamba's state over the whole scan would run; the project's
  streaming predictor re-runs its T-frame window instead, because the trained model restarts its
  Mamba at every window - see ``ultrasodm.predict.streaming``); its time is for all L frames;
- ``transformer`` / ``forward`` and ``forward_backward``: ``torch.nn.TransformerEncoder`` (pre-norm,
  ``d_model`` = Mamba's width, ``n_layers`` = Mamba's depth, feed-forward = ``expand_factor`` x width).
  Attention runs through ``scaled_dot_product_attention`` in both modes (memory ~ L, time ~ L^2):
  the encoder's fused inference fast path, which PyTorch would otherwise take without gradients, is
  switched off while measuring, because on CPU it holds the L x L attention weights and is slower.

For each curve the exponent k of ``cost ~ L^k`` is the least-squares slope in log-log space, over
all lengths and over the long lengths only (short sequences are dominated by per-call overhead).
"""

from __future__ import annotations

import contextlib
import os
import platform
import statistics
import sys
import time
from dataclasses import asdict, dataclass, field

import matplotlib.pyplot as plt  # Agg: set by ultrasodm.reporting.figures before any figure
import numpy as np
import pandas as pd
import torch
from torch import nn

from ultrasodm.bench.measure import peak_memory_bytes, time_call
from ultrasodm.core.utils import atomic_path, seed_everything, set_threads, write_json
from ultrasodm.models.mamba import SelectiveSSM
from ultrasodm.reporting.figures import save_figure

MODES = ("forward", "forward_backward", "step")


@dataclass(frozen=True)
class ScalingSettings:
    lengths: tuple[int, ...] = (64, 128, 256, 512, 1024, 2048, 4096)
    d_model: int = 128  # width of both modules
    n_layers: int = 2  # depth of both modules
    d_state: int = 16  # Mamba state size N
    expand_factor: int = 2  # Mamba inner width E*D; the transformer's feed-forward width
    n_heads: int = 4  # transformer attention heads
    repeats: int = 3  # at least; more for fast calls, until min_total_s of timed calls
    min_total_s: float = 0.3
    warmup: int = 1
    max_backward_length: int = 4096  # forward+backward only up to this length (time budget)
    fit_min_length: int = 512  # "long" fit: lengths >= this
    seed: int = 0
    modules: tuple[str, ...] = ("mamba", "transformer")
    modes: tuple[str, ...] = MODES

    @classmethod
    def from_dict(cls, values: dict) -> "ScalingSettings":
        """Settings from a plain dict (rule params / YAML: lists become tuples, unknown keys fail)."""
        unknown = set(values) - set(cls.__dataclass_fields__)
        if unknown:
            raise ValueError(f"unknown scaling settings: {sorted(unknown)}")
        return cls(**{k: tuple(v) if isinstance(v, list) else v for k, v in values.items()})


def build_mamba(settings: ScalingSettings) -> nn.Module:
    """The project's temporal Mamba (``ultrasodm.models.mamba.SelectiveSSM``: mambapy blocks, the
    parallel scan on CPU, the fused kernel on CUDA when ``mamba_ssm`` is installed); the same
    module the Inner and Dual Mamba of the full model are made of."""
    return SelectiveSSM(settings.d_model, settings.n_layers, settings.d_state, settings.expand_factor)


def build_transformer(settings: ScalingSettings) -> nn.Module:
    layer = nn.TransformerEncoderLayer(
        d_model=settings.d_model,
        nhead=settings.n_heads,
        dim_feedforward=settings.expand_factor * settings.d_model,
        dropout=0.0,  # timing the computation, not a regulariser
        batch_first=True,
        norm_first=True,  # pre-norm, like Mamba's residual blocks
    )
    return nn.TransformerEncoder(layer, num_layers=settings.n_layers, enable_nested_tensor=False)


def build_module(kind: str, settings: ScalingSettings) -> nn.Module:
    if kind == "mamba":
        return build_mamba(settings)
    if kind == "transformer":
        return build_transformer(settings)
    raise ValueError(f"unknown temporal module {kind!r} (expected 'mamba' or 'transformer')")


def count_parameters(module: nn.Module) -> int:
    return sum(p.numel() for p in module.parameters())


def _forward_fn(module: nn.Module, x: torch.Tensor):
    def run():
        with torch.no_grad():
            module(x)

    return run


def _forward_backward_fn(module: nn.Module, x: torch.Tensor):
    def run():
        module.zero_grad(set_to_none=True)
        module(x).sum().backward()

    return run


def mamba_initial_caches(ssm: nn.Module, batch: int) -> list:
    """mambapy's empty recurrent state of a SelectiveSSM: per layer (h=None, last d_conv-1 inputs = 0)."""
    return ssm.initial_state(batch)


def _run_steps(ssm: nn.Module, x: torch.Tensor, caches: list) -> tuple[list, list[float]]:
    """Feed the frames of x (B, L, D) one at a time through the recurrent form; per-step seconds."""
    times = []
    with torch.no_grad():
        for t in range(x.shape[1]):
            start = time.perf_counter()
            _, caches = ssm.mamba.step(x[:, t], caches)  # (B, D)
            times.append(time.perf_counter() - start)
    return caches, times


def state_bytes(caches: list) -> int:
    """Bytes of the recurrent state carried from frame to frame (h and the conv inputs, every layer)."""
    return sum(t.numel() * t.element_size() for cache in caches for t in cache if t is not None)


def _measure_step(ssm: nn.Module, length: int, settings: ScalingSettings) -> dict:
    """Recurrent form over L frames. Time: L x the median per-frame step (one pass; robust to the
    odd descheduled step on a shared machine); the measured total is kept too. Memory: the state
    held after L frames plus the transient peak of one more step (profiled)."""
    ssm.eval()
    x = torch.randn(1, length + 1, settings.d_model)  # (1, L+1, D)
    _run_steps(ssm, x[:, :16], mamba_initial_caches(ssm, 1))  # warm-up
    caches, times = _run_steps(ssm, x[:, :length], mamba_initial_caches(ssm, 1))
    held = state_bytes(caches)
    with torch.no_grad():
        transient = peak_memory_bytes(lambda: ssm.mamba.step(x[:, length], [tuple(c) for c in caches]))
    per_frame = statistics.median(times)
    return {
        "seconds": per_frame * length,
        "seconds_pass": sum(times),  # the measured pass, descheduled steps included
        "seconds_per_frame": per_frame,
        "peak_mb": (held + transient) / 2**20,
        "repeats": 1,
    }


@contextlib.contextmanager
def _attention_through_sdpa():
    """Switch off ``nn.TransformerEncoder``'s fused inference fast path while measuring: on CPU it
    materialises the L x L attention weights and was measured 3x slower than scaled-dot-product
    attention at L = 2048 (35 vs 11 ms, 65 vs 2 MB), so the transformer is compared at its best."""
    before = torch.backends.mha.get_fastpath_enabled()
    torch.backends.mha.set_fastpath_enabled(False)
    try:
        yield
    finally:
        torch.backends.mha.set_fastpath_enabled(before)


def measure_one(module: nn.Module, kind: str, mode: str, length: int, settings: ScalingSettings) -> dict:
    """Time and peak memory of one (module, mode, length); batch 1."""
    row = {"module": kind, "mode": mode, "length": length}
    if mode == "step":
        if kind != "mamba":
            raise ValueError("only Mamba has a recurrent step")
        return row | _measure_step(module, length, settings)
    x = torch.randn(1, length, settings.d_model)  # (1, L, D)
    if mode == "forward":
        module.eval()
        fn = _forward_fn(module, x)
    elif mode == "forward_backward":
        module.train()
        fn = _forward_backward_fn(module, x)
    else:
        raise ValueError(f"unknown mode {mode!r} (expected one of {MODES})")
    with _attention_through_sdpa():
        timing = time_call(fn, repeats=settings.repeats, warmup=settings.warmup, min_total_s=settings.min_total_s)
        peak = peak_memory_bytes(fn)
    # The minimum over repeats is the cost estimate (as timeit does): on a shared machine a slow
    # call measures the neighbours, not the code; the median is kept for reference.
    return row | {
        "seconds": timing.min_s,
        "seconds_median": timing.median_s,
        "seconds_per_frame": timing.min_s / length,
        "peak_mb": peak / 2**20,
        "repeats": timing.repeats,
    }


def fit_power_law(lengths, values) -> tuple[float, float]:
    """Least-squares fit of ``log v = k log L + c``; returns ``(k, exp(c))``. Needs >= 2 points."""
    lengths = np.asarray(lengths, dtype=float)
    values = np.asarray(values, dtype=float)
    if lengths.size < 2 or np.any(lengths <= 0) or np.any(values <= 0):
        raise ValueError("a power-law fit needs >= 2 points with positive lengths and values")
    k, c = np.polyfit(np.log(lengths), np.log(values), 1)
    return float(k), float(np.exp(c))


def fit_all(rows: list[dict], fit_min_length: int) -> list[dict]:
    """Exponents of time and peak memory for every (module, mode) curve."""
    fits = []
    for key in dict.fromkeys((r["module"], r["mode"]) for r in rows):
        curve = sorted((r for r in rows if (r["module"], r["mode"]) == key), key=lambda r: r["length"])
        lengths = [r["length"] for r in curve]
        long = [r for r in curve if r["length"] >= fit_min_length]
        entry = {"module": key[0], "mode": key[1], "lengths": lengths}
        for quantity in ("seconds", "peak_mb"):
            if len(curve) >= 2 and all(r[quantity] > 0 for r in curve):
                entry[f"exponent_{quantity}_all"] = fit_power_law(lengths, [r[quantity] for r in curve])[0]
            if len(long) >= 2 and all(r[quantity] > 0 for r in long):
                entry[f"exponent_{quantity}_long"] = fit_power_law(
                    [r["length"] for r in long], [r[quantity] for r in long]
                )[0]
        fits.append(entry)
    return fits


def machine_info() -> dict:
    return {
        "platform": platform.platform(),
        "processor": platform.processor() or platform.machine(),
        "cpu_count": os.cpu_count(),
        "torch": torch.__version__,
        "torch_threads": torch.get_num_threads(),
    }


@dataclass
class ScalingResult:
    settings: ScalingSettings
    rows: list[dict]
    fits: list[dict]
    parameters: dict = field(default_factory=dict)
    machine: dict = field(default_factory=dict)

    def to_json(self) -> dict:
        return {
            "settings": asdict(self.settings),
            "parameters": self.parameters,
            "machine": self.machine,
            "rows": self.rows,
            "fits": self.fits,
        }


def run_scaling(settings: ScalingSettings = ScalingSettings(), log=print) -> ScalingResult:
    """Measure every (module, mode, length) of ``settings``; the modules are built once (seeded)."""
    rows, parameters = [], {}
    for kind in settings.modules:
        seed_everything(settings.seed)
        module = build_module(kind, settings)
        parameters[kind] = count_parameters(module)
        for mode in settings.modes:
            if mode == "step" and kind != "mamba":
                continue
            for length in settings.lengths:
                if mode == "forward_backward" and length > settings.max_backward_length:
                    continue
                row = measure_one(module, kind, mode, length, settings)
                log(f"{kind:12s} {mode:17s} L={length:5d} {row['seconds'] * 1e3:9.2f} ms {row['peak_mb']:9.2f} MB")
                rows.append(row)
    return ScalingResult(settings, rows, fit_all(rows, settings.fit_min_length), parameters, machine_info())


def write_scaling(result: ScalingResult, json_path, csv_path) -> None:

    write_json(json_path, result.to_json())
    with atomic_path(csv_path) as tmp:
        pd.DataFrame(result.rows).to_csv(tmp, index=False, float_format="%.6g")


_LABELS = {
    ("mamba", "forward"): "Mamba, parallel scan, forward",
    ("mamba", "forward_backward"): "Mamba, parallel scan, forward+backward",
    ("mamba", "step"): "Mamba, recurrent step (all L frames)",
    ("transformer", "forward"): "Transformer, forward",
    ("transformer", "forward_backward"): "Transformer, forward+backward",
}


def plot_scaling(result: ScalingResult, png_path, pdf_path) -> None:
    """Log-log time and peak memory against sequence length, exponent of each curve in its label."""
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.2))
    colors = {"mamba": "tab:blue", "transformer": "tab:red"}
    styles = {"forward": "-", "forward_backward": "--", "step": ":"}
    for fit in result.fits:
        curve = sorted(
            (r for r in result.rows if (r["module"], r["mode"]) == (fit["module"], fit["mode"])),
            key=lambda r: r["length"],
        )
        lengths = [r["length"] for r in curve]
        for ax, quantity, scale in ((axes[0], "seconds", 1e3), (axes[1], "peak_mb", 1.0)):
            k = fit.get(f"exponent_{quantity}_long", fit.get(f"exponent_{quantity}_all"))
            label = _LABELS.get((fit["module"], fit["mode"]), f"{fit['module']} {fit['mode']}")
            label += f" (k={k:.2f})" if k is not None else ""
            ax.loglog(
                lengths,
                [r[quantity] * scale for r in curve],
                linestyle=styles.get(fit["mode"], "-"),
                marker="o",
                ms=3,
                color=colors.get(fit["module"], "k"),
                label=label,
            )
    s = result.settings
    axes[0].set_ylabel("time per sequence (ms)")
    axes[1].set_ylabel("peak tensor memory (MB)")
    for ax in axes:
        ax.set_xlabel("sequence length L (frames)")
        ax.set_xscale("log", base=2)
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=7)
    fig.suptitle(
        f"Temporal module scaling, batch 1, width {s.d_model}, depth {s.n_layers} "
        f"({result.machine.get('torch_threads', '?')} CPU threads); k = log-log slope for L >= {s.fit_min_length}",
        fontsize=9,
    )
    fig.tight_layout()
    save_figure(fig, [png_path, pdf_path])


def benchmark_sequence_scaling(
    settings: ScalingSettings, json_path, csv_path, png_path, pdf_path, threads=1
) -> ScalingResult:
    """The whole benchmark, as the rule runs it: measure, write JSON + CSV, draw the figure."""
    set_threads(threads)
    result = run_scaling(settings, log=lambda line: print(line, file=sys.stderr, flush=True))
    write_scaling(result, json_path, csv_path)
    plot_scaling(result, png_path, pdf_path)
    return result
