"""Uncertainty-weighted training (the paper's analysis: "frames with high predicted uncertainty
contribute less to gradient updates").

Per training window, a few extra MC-dropout passes (no graph) give each frame's sigma_t^2; the
frame's loss weight is

    w_t = 1 / (1 + sigma_t^2 / s0),   then normalised so the weights of a batch average 1,

detached from the graph, so the weighting only rescales per-frame gradients and never gives the
model a reason to inflate its own uncertainty. ``s0`` is a sigma^2 scale: a configured number, or
(null) the batch median of sigma^2, which makes the weights relative (the median frame gets
1/2 before normalisation) and free of the sigma^2 units. The normalisation keeps the loss scale,
hence the effective learning rate, the same as unweighted training.

The extra passes run under their own seed inside ``seeded_rng``, so the training loop's random
stream (its own dropout, sampling) is the same with and without weighting.
"""

from __future__ import annotations

from typing import Mapping

import torch
from torch import nn

from ultrasodm.uncertainty.mc_dropout import mc_dropout_samples, predictive_moments


def weights_from_sigma2(sigma2: torch.Tensor, s0: float | None = None, eps: float = 1e-12) -> torch.Tensor:
    """(B, T-1) sigma^2 -> (B, T-1) detached weights with mean 1 (formula in the module docstring)."""
    sigma2 = sigma2.detach()
    # torch.median returns the lower of the two middle values; quantile(0.5) is the usual median.
    scale = (
        torch.quantile(sigma2.flatten(), 0.5)
        if s0 is None
        else torch.as_tensor(float(s0), dtype=sigma2.dtype, device=sigma2.device)
    )
    w = 1.0 / (1.0 + sigma2 / scale.clamp_min(eps))
    return w / w.mean().clamp_min(eps)


def uncertainty_weights(
    model: nn.Module,
    batch: Mapping[str, torch.Tensor],
    passes: int,
    seed: int,
    s0: float | None = None,
) -> torch.Tensor:
    """Loss weights (B, T-1) of a training batch from ``passes`` MC-dropout passes (no graph)."""
    if passes < 2:
        raise ValueError(f"uncertainty weighting needs >= 2 MC passes for a variance, got {passes}")
    samples = mc_dropout_samples(model, batch, passes, seed)  # (K, B, T-1, 6)
    _, sigma2 = predictive_moments(samples)  # (B, T-1)
    return weights_from_sigma2(sigma2, s0)


def weighted_frame_mean(per_frame_loss: torch.Tensor, weights: torch.Tensor | None) -> torch.Tensor:
    """Mean of a (B, T-1) per-frame loss, weighted by (B, T-1) weights (None: plain mean)."""
    if weights is None:
        return per_frame_loss.mean()
    if weights.shape != per_frame_loss.shape:
        raise ValueError(
            f"weights {tuple(weights.shape)} do not match the per-frame loss {tuple(per_frame_loss.shape)}"
        )
    return (per_frame_loss * weights).sum() / weights.sum()
