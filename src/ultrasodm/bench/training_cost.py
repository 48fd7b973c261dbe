"""Floating-point operations of one training step: what the GPU-hours estimate of a paper-scale
run (docs/cluster.md) is built on, counted on the CPU without a GPU.

The forward pass of a variant and its pose loss on a random batch of the configured resolution
(``bench.cuda_check.random_batch``) run under PyTorch's ``torch.utils.flop_counter.FlopCounterMode``,
which counts the matrix products and convolutions (the FLOPs that set a GPU's time; element-wise
operations are not counted). A step is taken as three forward passes: the backward pass computes
the gradients of the inputs and of the weights, each about one forward (the usual estimate; the
counter's own backward formula counts EfficientNet's depthwise convolutions about ten times over,
so it is not used). The count is linear in the batch, so a few windows give the step of
``training.batch_frames`` by scaling.

    python -m ultrasodm.bench.training_cost --configfile config/tusrec2024.yaml --windows 2 \\
        --out benchmarks/performance/training_flops.json
"""

from __future__ import annotations

import argparse
import sys
from typing import Any, Mapping

import numpy as np
import torch
from torch.utils.flop_counter import FlopCounterMode

from ultrasodm.bench.cuda_check import random_batch
from ultrasodm.core.config import load_config
from ultrasodm.core.errors import ConfigError
from ultrasodm.core.utils import seed_everything, set_threads, write_json
from ultrasodm.models.registry import build_from_spec
from ultrasodm.models.variants import needs_priors, variant_spec
from ultrasodm.training.losses import PoseLoss, lever_arm_mm, loss_points_mm


def training_step_flops(cfg: Mapping[str, Any], variant: str, windows: int, window: int, seed: int = 0) -> dict:
    """FLOPs of one training step of ``variant`` on ``windows`` windows of ``window`` frames at
    ``preprocess.image_size``: ``{"forward_flops", "flops" (the step: 3 forwards), "flops_per_window", ...}``."""
    spec = variant_spec(cfg, variant)
    if spec["model"] != "network":
        raise ConfigError(f"variant {variant} has no network to train")
    E = cfg["contrastive"]["embedding_dim"] if needs_priors(spec) else None
    seed_everything(seed)
    model = build_from_spec(spec, E).train()
    size = cfg["preprocess"]["image_size"]
    S = np.diag([0.2, 0.2, 1.0, 1.0])  # the loss points' scale: no FLOPs depend on it
    criterion = PoseLoss(spec["loss"], loss_points_mm(S, size), lever_arm_mm(S, size))
    batch = random_batch(windows, window, size, E, "cpu", seed, getattr(model, "flow_channels", 2))
    with torch.no_grad(), FlopCounterMode(display=False) as counter:
        criterion(model(batch), batch)
    forward = int(counter.get_total_flops())
    return {
        "variant": variant,
        "windows": int(windows),
        "window": int(window),
        "image_size": list(size),
        "forward_flops": forward,
        "flops": 3 * forward,  # forward + backward (inputs' and weights' gradients)
        "flops_per_window": 3 * forward / windows,
        "n_parameters": int(sum(p.numel() for p in model.parameters())),
    }


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--configfile", nargs="*", default=[], help="config files merged on config/config.yaml")
    parser.add_argument("--variants", nargs="*", default=None, help="default: every variant with a network")
    parser.add_argument("--windows", type=int, default=2, help="windows counted (the count is linear in them)")
    parser.add_argument("--window", type=int, default=None, help="frames per window (default: curriculum end)")
    parser.add_argument("--out", required=True)
    args = parser.parse_args(argv)
    try:
        set_threads(2)
        cfg = load_config(args.configfile)
        window = args.window or int(cfg["training"]["curriculum"]["end"])
        names = args.variants or [v for v in cfg["variants"] if variant_spec(cfg, v)["model"] == "network"]
        rows = [training_step_flops(cfg, v, args.windows, window) for v in names]
    except ConfigError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    write_json(args.out, {"configfiles": args.configfile, "torch": torch.__version__, "steps": rows})
    for r in rows:
        print(f"{r['variant']}: {r['flops_per_window'] / 1e9:.1f} GFLOP per window of {window} frames", file=sys.stderr)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
