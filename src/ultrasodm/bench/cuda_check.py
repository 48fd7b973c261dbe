"""A short check of a GPU node for the paper-scale run: a few training steps of the full model with
the configured mixed precision and gradient checkpointing (and the same steps without
checkpointing, to show the memory it saves), then one streaming benchmark (K MC-dropout passes per
frame against re-running the window). Random inputs at the configured resolution: no data needed.

    python workflow/scripts/cuda_check.py --device cuda --out cuda_check.json
    python workflow/scripts/cuda_check.py --device cpu --configfile config/config.yaml --steps 2 \\
        --stream-frames 12 --out /tmp/cuda_check.json      # a CPU smoke run of the same code

The configuration is ``config/config.yaml`` with ``--configfile`` on top (as ``snakemake
--configfile`` merges them), defaults from the schema: by default ``config/tusrec2024.yaml``, the
paper-scale model.
"""

from __future__ import annotations

import argparse
import sys
import time
from typing import Any, Mapping

import numpy as np
import torch

from ultrasodm.core.config import REPO, load_config
from ultrasodm.core.errors import ConfigError, DataError
from ultrasodm.core.geometry import params_to_matrix_torch
from ultrasodm.core.utils import resolve_device, seed_everything, set_threads, write_json
from ultrasodm.models.mamba import selective_scan_backend
from ultrasodm.models.registry import build_from_spec
from ultrasodm.models.variants import full_variant, needs_priors, variant_spec
from ultrasodm.predict.streaming import StreamingPredictor
from ultrasodm.priors.flow import window_flow
from ultrasodm.training.data import scan_positions
from ultrasodm.training.losses import PoseLoss, lever_arm_mm, loss_points_mm
from ultrasodm.uncertainty.mc_dropout import mc_dropout_predict


def random_batch(
    B: int, T: int, image_size, embedding_dim: int | None, device, seed: int = 0, flow_channels: int = 2
) -> dict:
    """A training batch of the model contract with random content: frames (B, T, h, w) in [0, 1],
    flow (B, T-1, flow_channels, h, w) (4: with the flow context), embedding (B, T, E), group (B, T),
    targets local / local_params."""
    g = torch.Generator().manual_seed(seed)
    h, w = image_size
    params = torch.randn(B, T - 1, 6, generator=g) * torch.tensor([0.01, 0.01, 0.01, 0.5, 0.5, 0.5])
    batch = {
        "frames": torch.rand(B, T, h, w, generator=g),
        "flow": torch.randn(B, T - 1, flow_channels, h, w, generator=g),
        "local_params": params,
        "local": params_to_matrix_torch(params.double()).float(),
    }
    if embedding_dim:
        batch["embedding"] = torch.nn.functional.normalize(torch.randn(B, T, embedding_dim, generator=g), dim=-1)
        batch["group"] = torch.randint(-1, 3, (B, T), generator=g)
    return {k: v.to(device) for k, v in batch.items()}


def training_inputs(cfg: Mapping[str, Any], variant: str, batch_size: int, window: int, device, seed: int = 0):
    """(model in train mode, its pose loss, a random batch of ``batch_size`` windows of ``window``
    frames at ``preprocess.image_size``) of ``variant``: what one training step needs, without data.
    A row that times pairs by their place in the scan gets each window's start."""
    spec = variant_spec(cfg, variant)
    E = cfg["contrastive"].get("embedding_dim", 16) if needs_priors(spec) else None
    seed_everything(seed)
    model = build_from_spec(spec, E).to(device).train()
    size = cfg["preprocess"]["image_size"]
    S = np.diag([0.2, 0.2, 1.0, 1.0])  # loss points need a pixel -> mm scale; its value is irrelevant here
    criterion = PoseLoss(spec["loss"], loss_points_mm(S, size), lever_arm_mm(S, size)).to(device)
    batch = random_batch(batch_size, window, size, E, device, seed, getattr(model, "flow_channels", 2))
    if scan_positions(spec):
        batch["start"] = torch.zeros(batch_size, dtype=torch.int64, device=device)
    return model, criterion, batch


def _sync(device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def training_steps(
    cfg: Mapping[str, Any],
    variant: str,
    device,
    steps: int,
    batch_size: int,
    window: int,
    checkpointing: bool,
    seed: int = 0,
) -> tuple[dict, torch.nn.Module]:
    """``steps`` optimiser steps of the trainer's step (AdamW, bfloat16 autocast on CUDA when
    ``training.mixed_precision``, the encoder recomputed in backward when ``checkpointing``, global
    gradient clipping); seconds per step after the first, peak CUDA memory, losses."""
    tc = cfg["training"]
    model, criterion, batch = training_inputs(cfg, variant, batch_size, window, device, seed)
    model.gradient_checkpointing = bool(checkpointing)
    size = cfg["preprocess"]["image_size"]
    optimizer = torch.optim.AdamW(model.parameters(), lr=tc["lr"], weight_decay=tc["weight_decay"])
    amp = device.type == "cuda" and tc["mixed_precision"]
    if device.type == "cuda":
        torch.cuda.reset_peak_memory_stats(device)
    times, losses = [], []
    for _ in range(steps):
        _sync(device)
        start = time.perf_counter()
        with torch.autocast(device_type=device.type, dtype=torch.bfloat16, enabled=amp):
            out = model(batch)
        loss = criterion(out, batch)["total"]
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(model.parameters(), tc["grad_clip"])
        optimizer.step()
        _sync(device)
        times.append(time.perf_counter() - start)
        losses.append(float(loss.detach()))
    return {
        "variant": variant,
        "batch_size": batch_size,
        "window": window,
        "image_size": list(size),
        "mixed_precision": bool(amp),
        "gradient_checkpointing": bool(checkpointing),
        "steps": steps,
        "first_step_s": times[0],
        "step_s": float(np.median(times[1:])) if len(times) > 1 else times[0],
        "windows_per_s": batch_size / (float(np.median(times[1:])) if len(times) > 1 else times[0]),
        "peak_cuda_mb": torch.cuda.max_memory_allocated(device) / 2**20 if device.type == "cuda" else None,
        "losses": losses,
        "losses_finite": bool(np.all(np.isfinite(losses))),
        "n_parameters": int(sum(p.numel() for p in model.parameters())),
    }, model


def streaming_check(model, cfg: Mapping[str, Any], device, n_frames: int, k: int, window: int, seed: int = 0) -> dict:
    """Stream ``n_frames`` random frames through the full model with K MC passes; the same frames
    with the window re-run per frame; fps, latency percentiles and the largest difference."""
    # here, not at the top: it loads matplotlib and scikit-learn, which importing this module does not
    from ultrasodm.bench.streaming import latency_summary

    model.eval()
    model.gradient_checkpointing = False
    # An untrained head predicts the mean motion for every input, which would make the comparison
    # below trivially exact: random last-layer weights make the outputs depend on the frames.
    with torch.no_grad():
        gen = torch.Generator().manual_seed(seed)
        last = model.regressor.net[-1]
        last.weight.copy_(0.1 * torch.randn(last.weight.shape, generator=gen))
    E = model.prior.linear.in_features // 3 if hasattr(model, "prior") else None
    b = random_batch(1, n_frames, cfg["preprocess"]["image_size"], E, device, seed + 1)
    frames = (b["frames"][0] * 255).to(torch.uint8).cpu().numpy()  # as the cache holds them
    flows = b["flow"][0].cpu().numpy()
    emb = b["embedding"][0].cpu().numpy() if E else None
    grp = b["group"][0].cpu().numpy() if E else None
    predictor = StreamingPredictor(model, window, k=k, seed=seed)

    def push(t):
        return predictor.push(
            frames[t], flow=flows[t - 1] if t else None, embedding=emb[t] if E else None, group=grp[t] if E else None
        )

    stream_s, window_s, diffs = [], [], []
    for t in range(n_frames):
        _sync(device)
        start = time.perf_counter()
        res = push(t)
        _sync(device)
        if res is None:
            continue
        stream_s.append(time.perf_counter() - start)
        s = max(0, t - window + 1)
        batch = {
            "frames": torch.from_numpy(frames[s : t + 1].astype(np.float32) / 255.0)[None].to(device),
            "flow": torch.from_numpy(window_flow(flows, s, t, getattr(model, "flow_context", 0)))[None].to(device),
        }
        if E:
            batch["embedding"] = torch.from_numpy(emb[s : t + 1])[None].to(device)
            batch["group"] = torch.from_numpy(grp[s : t + 1])[None].to(device)
        _sync(device)
        start = time.perf_counter()
        mu, _ = mc_dropout_predict(model, batch, k, seed)
        _sync(device)
        window_s.append(time.perf_counter() - start)
        diffs.append(float(np.abs(mu[0, -1].float().cpu().numpy() - res.immediate.params).max()))
    warm = min(3, len(stream_s) - 1)  # the first frames pay for kernel selection
    return {
        "frames": n_frames,
        "k": k,
        "window": window,
        "stream": latency_summary(stream_s[warm:], 20.0, 2.0),
        "window_rerun": latency_summary(window_s[warm:], 20.0, 2.0),
        "max_abs_difference_stream_vs_window": max(diffs),
    }


def run_cuda_check(
    configfile,
    device_name: str = "auto",
    variant: str | None = None,
    steps: int = 5,
    batch_size: int | None = None,
    window: int | None = None,
    stream_frames: int = 64,
    k: int | None = None,
    threads: int = 2,
    seed: int = 0,
) -> dict:

    set_threads(threads)
    cfg = load_config(configfile)
    variant = variant or full_variant(cfg)  # default: the method itself (role: full)
    if variant is None:
        raise ConfigError(f"{configfile}: no variant has role: full; name one with --variant")
    if variant not in (cfg.get("variants") or {}):
        raise ConfigError(f"variants.{variant}: not configured in {configfile}")
    device = resolve_device(device_name)
    tc = cfg["training"]
    T = int(window or tc["curriculum"]["end"])
    B = int(batch_size or tc["batch_size"])
    K = int(k if k is not None else cfg["uncertainty"]["k"])
    info = {
        "configfile": str(configfile),
        "device": str(device),
        "device_name": torch.cuda.get_device_name(device) if device.type == "cuda" else "cpu",
        "torch": torch.__version__,
        "cuda": torch.version.cuda,
        "bf16_supported": bool(torch.cuda.is_bf16_supported()) if device.type == "cuda" else None,
    }

    info["selective_scan_backend"] = selective_scan_backend(torch.zeros(1, device=device))
    print(f"cuda check on {info['device_name']}: {variant}, B={B}, T={T}, {steps} steps", file=sys.stderr)
    configured = bool(tc["gradient_checkpointing"]) and device.type == "cuda"
    runs = []
    for checkpointing in dict.fromkeys([configured, False]):
        result, model = training_steps(cfg, variant, device, steps, B, T, checkpointing, seed)
        runs.append(result)
        print(
            f"  checkpointing={checkpointing}: {result['step_s'] * 1e3:.0f} ms/step, "
            f"peak {result['peak_cuda_mb']} MB, losses {result['losses']}",
            file=sys.stderr,
        )
        if device.type == "cuda":
            del model
            torch.cuda.empty_cache()
    _, model = training_steps(cfg, variant, device, 1, 1, T, False, seed)  # weights for streaming
    stream = streaming_check(model, cfg, device, stream_frames, K, T, seed)
    print(
        f"  streaming {stream['stream']['fps']:.1f} fps (p99 {stream['stream']['p99_ms']:.1f} ms), window re-run "
        f"{stream['window_rerun']['fps']:.1f} fps",
        file=sys.stderr,
    )
    return {**info, "training": runs, "streaming": stream}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--configfile", default=str(REPO / "config" / "tusrec2024.yaml"))
    p.add_argument("--device", default="auto", choices=["auto", "cuda", "cpu"])
    p.add_argument("--variant", default=None, help="default: the config's variant with role: full")
    p.add_argument("--steps", type=int, default=5)
    p.add_argument("--batch-size", type=int, default=None, help="windows per step (default: training.batch_size)")
    p.add_argument("--window", type=int, default=None, help="frames per window (default: curriculum.end)")
    p.add_argument("--stream-frames", type=int, default=64)
    p.add_argument("--k", type=int, default=None, help="MC-dropout passes (default: uncertainty.k)")
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--out", required=True, help="JSON file to write")
    a = p.parse_args(argv)
    if a.steps < 1 or a.stream_frames < 5:
        print("cuda_check: need --steps >= 1 and --stream-frames >= 5", file=sys.stderr)
        return 2
    try:
        result = run_cuda_check(
            a.configfile, a.device, a.variant, a.steps, a.batch_size, a.window, a.stream_frames, a.k, a.threads
        )
    except (ConfigError, DataError) as exc:
        print(f"cuda_check: {exc}", file=sys.stderr)
        return 1
    write_json(a.out, result)
    print(f"wrote {a.out}", file=sys.stderr)
    return 0
