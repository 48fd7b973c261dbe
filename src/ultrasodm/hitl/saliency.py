"""Visual explanations for caution / critical frames (the paper's "Saliency-Based Visual Explanations").

Two maps per frame t of a window (both on frame t, the incoming frame of the local pose T_{t-1<-t}):

- ``pose_saliency``: integrated gradients (Sundararajan et al. 2017; right Riemann sum, so one step
  is plain gradient x input) of the predicted pose's size ||p_t||_2 with respect to the input
  frames, dropout off. The gradient is taken through the whole network, i.e. through the Dual-Mamba
  temporal encoder (a forward pre-hook checks that the model's ``dual_mamba`` module is on the path).
  Pixels with large attribution are the image structures the estimate leans on. Baseline: a black
  frame; the optical flow is an input of its own and is held fixed, so the map is the image
  stream's share. The same hook gives the attribution *over* the temporal encoder: gradient x
  activation of the ``dual_mamba`` input, summed per window pair ("temporal"), i.e. which pairs
  of the window the pose of frame t relies on.
- ``uncertainty_heatmap``: where the pose *variance* comes from: gradient x input of
  sigma_t^2 = 1/K sum_k ||p_t^(k) - mu_t||^2 under K fixed MC-dropout masks (one seeded batched pass,
  so the map is deterministic). Large values mark pixels whose change would most change the spread
  of the K pose samples.

The FPS / NPS token orderings of the model are chosen under no_grad from the frames; along the IG
path (scaled frames) they may change, which is part of the model's response to the scaled input.

Written by hand (about 40 lines) rather than taken from Captum, which is not a project dependency;
the formulas are the standard ones.
"""

from __future__ import annotations

import contextlib
from typing import Mapping

import cv2
import numpy as np
import torch
from torch import nn

from ultrasodm.training.data import scan_window
from ultrasodm.uncertainty.mc_dropout import mc_dropout_samples, predictive_moments

TEMPORAL_MODULE = "dual_mamba"


@contextlib.contextmanager
def _eval_mode(model: nn.Module):
    previous = {m: m.training for m in model.modules()}
    model.eval()
    try:
        yield model
    finally:
        for m, mode in previous.items():
            m.training = mode


def _find_module(model: nn.Module, name: str) -> nn.Module | None:
    for full, module in model.named_modules():
        if full == name or full.endswith("." + name):
            return module
    return None


@contextlib.contextmanager
def _capture_input(module: nn.Module | None):
    """Collect the first tensor input of each call of ``module`` while the block runs."""
    store: dict = {}
    if module is None:
        yield store
        return

    def hook(_mod, args):
        x = args[0] if args else None
        if isinstance(x, torch.Tensor) and x.requires_grad:
            store.setdefault("inputs", []).append(x)

    handle = module.register_forward_pre_hook(hook)
    try:
        yield store
    finally:
        handle.remove()


def _single(batch: Mapping[str, torch.Tensor]) -> dict:
    return {k: (v[:1] if isinstance(v, torch.Tensor) else v) for k, v in batch.items()}


def integrated_gradients(model: nn.Module, batch: Mapping[str, torch.Tensor], t: int, steps: int = 16) -> dict:
    """Signed integrated gradients of ||p_t|| (pair t-1 -> t of the first window) for every input
    frame, dropout off, black baseline: {"attribution": (T, h, w), "temporal": (T-1,), "pose_norm"}.

    Completeness: the attributions sum to ||p_t(x)|| - ||p_t(0)|| up to the Riemann-sum error.
    """
    batch = _single(batch)
    frames = batch["frames"].detach()  # (1, T, h, w)
    T = frames.shape[1]
    if not 1 <= t < T:
        raise ValueError(f"t must be in 1..{T - 1} (frame 0 of a window has no local pose), got {t}")
    if steps < 1:
        raise ValueError(f"steps must be >= 1, got {steps}")
    temporal_module = _find_module(model, TEMPORAL_MODULE)
    if temporal_module is None:
        raise ValueError(f"model has no '{TEMPORAL_MODULE}' module: nothing to attribute over")
    total = torch.zeros_like(frames)
    temporal = None
    with _eval_mode(model):
        # Right Riemann sum: the last point is the input itself, and steps=1 is gradient x input.
        for i in range(steps):
            alpha = (i + 1) / steps
            x = (alpha * frames).requires_grad_(True)
            with _capture_input(temporal_module) as store:
                params = model({**batch, "frames": x})["params"]  # (1, T-1, 6)
            if not store.get("inputs"):
                raise ValueError(f"the '{TEMPORAL_MODULE}' module is not on the gradient path of the pose")
            z = store["inputs"][0]  # input of the temporal encoder, (1, T', ...) with time in dim 1
            target = params[0, t - 1].norm()
            # autograd.grad, not backward(): the model's parameter gradients stay untouched.
            gx, gz = torch.autograd.grad(target, [x, z])
            total += gx
            if i == steps - 1:
                # At the real input: grad x activation of the temporal encoder, summed over its
                # tokens and features per window pair: (1, T', ...) -> (T',).
                temporal = (gz * z).detach()[0].flatten(1).sum(-1).abs()
        with torch.no_grad():
            pose_norm = float(model(batch)["params"][0, t - 1].norm())
    return {
        "attribution": (frames * total / steps)[0].numpy().astype(np.float64),  # (T, h, w)
        "temporal": temporal.numpy().astype(np.float64),
        "pose_norm": pose_norm,
    }


def pose_saliency(model: nn.Module, batch: Mapping[str, torch.Tensor], t: int, steps: int = 16) -> dict:
    """Saliency map of window frame t (1..T-1): |integrated gradients| of ||p_t|| on frame t.

    Returns {"saliency": (h, w) >= 0, "temporal": (T-1,) per window pair, "pose_norm": float}.
    """
    ig = integrated_gradients(model, batch, t, steps)
    return {"saliency": np.abs(ig["attribution"][t]), "temporal": ig["temporal"], "pose_norm": ig["pose_norm"]}


def uncertainty_heatmap(model: nn.Module, batch: Mapping[str, torch.Tensor], t: int, k: int, seed: int) -> dict:
    """Gradient x input of sigma_t^2 (K seeded MC-dropout passes) on window frame t (1..T-1).

    Returns {"heatmap": (h, w) float array >= 0, "sigma2": float}.
    """
    batch = _single(batch)
    frames = batch["frames"].detach().clone().requires_grad_(True)  # (1, T, h, w)
    T = frames.shape[1]
    if not 1 <= t < T:
        raise ValueError(f"t must be in 1..{T - 1}, got {t}")
    samples = mc_dropout_samples(model, {**batch, "frames": frames}, k, seed, grad=True)  # (K, 1, T-1, 6)
    _, sigma2 = predictive_moments(samples)  # (1, T-1)
    (grad,) = torch.autograd.grad(sigma2[0, t - 1], [frames])
    heat = (grad * frames.detach())[0, t].abs()
    return {"heatmap": heat.numpy().astype(np.float64), "sigma2": float(sigma2[0, t - 1].detach())}


def smooth_map(m: np.ndarray, sigma_px: float = 1.5) -> np.ndarray:
    """Gaussian-smoothed copy scaled to [0, 1] for display (pixel-level gradients are speckly)."""
    m = cv2.GaussianBlur(np.asarray(m, dtype=np.float32), (0, 0), sigma_px)
    top = float(m.max())
    return (m / top if top > 0 else m).astype(np.float64)


def explain_frame(
    model: nn.Module, scan, has: Mapping[str, bool], t: int, window: int, ig_steps: int, k: int, seed: int
) -> dict:
    """Frame t (>= 1) of a ``training.data.Scan`` explained on the trailing window of ``window``
    frames ending at t: {"frame" (h, w) uint8, "saliency" and "heatmap" (display-smoothed, [0, 1]),
    "sigma2" of the window's MC passes}."""
    T = min(window, scan.n_frames)
    start = max(0, min(t - T + 1, scan.n_frames - T))  # the trailing window ending at frame t
    batch = torch.utils.data.default_collate([scan_window(scan, start, T, has)])
    batch = {name: v for name, v in batch.items() if name not in ("local", "local_params")}
    sal = pose_saliency(model, batch, t - start, steps=ig_steps)
    heat = uncertainty_heatmap(model, batch, t - start, k=k, seed=seed)
    return {
        "frame": scan.read("frames", t, t + 1)[0],
        "saliency": smooth_map(sal["saliency"]),
        "heatmap": smooth_map(heat["heatmap"]),
        "sigma2": heat["sigma2"],
    }
