"""Floating-point operations of one training step: what the GPU-hours estimate of a paper-scale
run (docs/cluster.md) is built on, counted on the CPU without a GPU.

The forward pass of a variant and its pose loss on a random batch of the configured resolution
(``bench.cuda_check.training_inputs``) run under PyTorch's ``torch.utils.flop_counter.FlopCounterMode``,
which counts the matrix products and convolutions (the FLOPs that set a GPU's time; element-wise
operations are not counted). A step is taken as three forward passes: the backward pass computes
the gradients of the inputs and of the weights, each about one forward (the usual estimate; the
counter's own backward formula counts EfficientNet's depthwise convolutions about ten times over,
so it is not used). The count is linear in the batch, so a few windows give the step of
``training.batch_frames`` by scaling. Rule ``count_training_flops`` writes
``benchmarks/performance/training_flops.json`` for the run's config.
"""

from __future__ import annotations

import sys
from typing import Any, Mapping

import torch
from torch.utils.flop_counter import FlopCounterMode

from ultrasodm.bench.cuda_check import training_inputs
from ultrasodm.core.errors import ConfigError
from ultrasodm.core.utils import set_threads, write_json
from ultrasodm.models.variants import variant_spec, variant_training
from ultrasodm.training.trainer import windows_per_step


def training_step_flops(cfg: Mapping[str, Any], variant: str, windows: int, window: int, seed: int = 0) -> dict:
    """FLOPs of one training step of ``variant`` on ``windows`` windows of ``window`` frames at
    ``preprocess.image_size``: ``{"forward_flops", "flops" (the step: 3 forwards), "flops_per_window", ...}``."""
    if variant_spec(cfg, variant)["model"] != "network":
        raise ConfigError(f"variant {variant} has no network to train")
    model, criterion, batch = training_inputs(cfg, variant, windows, window, torch.device("cpu"), seed)
    with torch.no_grad(), FlopCounterMode(display=False) as counter:
        criterion(model(batch), batch)
    forward = int(counter.get_total_flops())
    return {
        "variant": variant,
        "windows": int(windows),
        "window": int(window),
        "image_size": list(cfg["preprocess"]["image_size"]),
        "forward_flops": forward,
        "flops": 3 * forward,  # forward + backward (inputs' and weights' gradients)
        "flops_per_window": 3 * forward / windows,
        "n_parameters": int(sum(p.numel() for p in model.parameters())),
    }


def variant_training_flops(cfg: Mapping[str, Any], variant: str, windows: int = 2) -> dict:
    """``training_step_flops`` of ``variant`` at its last curriculum window, scaled to its step
    (``windows_per_step``: ``batch_frames // T`` or ``batch_size`` windows) and its whole training
    (``epochs * steps_per_epoch`` steps). With a growing curriculum and a fixed ``batch_size`` the
    early steps are cheaper: the total is then an upper bound; under ``batch_frames`` it is about exact."""
    tc = variant_training(cfg, variant)
    window = int(tc["curriculum"]["end"])
    row = training_step_flops(cfg, variant, windows, window)
    per_step = windows_per_step(tc, window)
    steps = int(tc["epochs"]) * int(tc["steps_per_epoch"])
    row.update(
        windows_per_step=per_step,
        step_flops=row["flops_per_window"] * per_step,
        steps=steps,
        training_flops=row["flops_per_window"] * per_step * steps,
    )
    return row


def training_flops_job(cfg: Mapping[str, Any], out, windows: int = 2) -> list[dict]:
    """Rule ``count_training_flops``: ``variant_training_flops`` of every variant with a network,
    written to ``out`` (JSON: one row per variant, with the torch version)."""
    set_threads(1)
    names = [v for v in cfg["variants"] if variant_spec(cfg, v)["model"] == "network"]
    rows = [variant_training_flops(cfg, v, windows) for v in names]
    write_json(out, {"torch": torch.__version__, "counted_windows": int(windows), "variants": rows})
    for r in rows:
        print(
            f"{r['variant']}: {r['step_flops'] / 1e12:.3f} TFLOP per step, "
            f"{r['training_flops'] / 1e15:.3f} PFLOP over {r['steps']} steps",
            file=sys.stderr,
        )
    return rows
