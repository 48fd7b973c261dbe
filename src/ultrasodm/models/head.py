"""Regression head: per-pair features -> the local 6-DoF transform T_{t-1<-t} of every pair.

    [t_{1<-2}, ..., t_{T-1<-T}] = f_regressor(F_fused)

The head predicts standardised parameters z; ``params = mean + scale * z`` with the training set's
per-component mean and standard deviation (buffers, saved with the weights). Its last layer starts
at zero, so an untrained network predicts the training-set mean motion (the constant-motion prior
of the ``linear`` row) and learns the residual. The ``nn.Dropout`` layers are where MC-dropout
samples at inference (``ultrasodm.models.enable_mc_dropout``).

Heteroscedastic option (a variant's ``heteroscedastic: true``): the last layer has 12 outputs, the
six z and a log-variance per DoF of the standardised residual, log s_z^2; the variance in the
parameters' own units is ``scale^2 * exp(log s_z^2)`` (``TargetScaling.variance``). It starts at
zero too: an untrained head predicts the training-set variance of every DoF.
"""

from __future__ import annotations

import torch
import torch.nn as nn


class TargetScaling(nn.Module):
    """``params = mean + scale * z`` with per-component training-set statistics. (..., 6) -> (..., 6)"""

    def __init__(self):
        super().__init__()
        self.register_buffer("mean", torch.zeros(6))
        self.register_buffer("scale", torch.ones(6))

    def set_stats(self, mean, scale) -> None:
        mean = torch.as_tensor(mean, dtype=torch.float32).reshape(6)
        scale = torch.as_tensor(scale, dtype=torch.float32).reshape(6).clamp_min(1e-6)
        self.mean.copy_(mean)
        self.scale.copy_(scale)

    def forward(self, z: torch.Tensor) -> torch.Tensor:
        return self.mean + self.scale * z

    def variance(self, log_var_z: torch.Tensor) -> torch.Tensor:
        """Per-DoF variance in parameter units (rad^2, mm^2) from log s_z^2. (..., 6) -> (..., 6)"""
        return self.scale**2 * torch.exp(log_var_z)


class Regressor(nn.Module):
    """(B, T', D) -> standardised 6-DoF z (B, T', 6), or with ``heteroscedastic`` z and log s_z^2
    (B, T', 12); dropout before each linear layer."""

    def __init__(self, dim: int, hidden: int, dropout: float, heteroscedastic: bool = False):
        super().__init__()
        self.heteroscedastic = bool(heteroscedastic)
        self.net = nn.Sequential(
            nn.LayerNorm(dim),
            nn.Dropout(dropout),
            nn.Linear(dim, hidden),
            nn.GELU(),
            nn.Dropout(dropout),
            nn.Linear(hidden, 12 if self.heteroscedastic else 6),
        )
        nn.init.zeros_(self.net[-1].weight)
        nn.init.zeros_(self.net[-1].bias)

    def forward(self, features: torch.Tensor) -> torch.Tensor:
        return self.net(features)
