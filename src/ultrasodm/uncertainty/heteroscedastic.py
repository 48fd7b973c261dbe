"""Aleatoric uncertainty of a heteroscedastic pose network (a variant with ``heteroscedastic: true``).

The regressor predicts, beside the 6-DoF mean, a log-variance per DoF of the standardised
residual, trained with the Gaussian NLL of ``ultrasodm.training.losses`` (mean detached). The
per-pair aleatoric sigma^2 is the predicted variance in the parameters' own units summed over the
six DoF,

    sigma_a^2 = sum_k SD_k^2 exp(log s_{z,k}^2)     (rad^2 + mm^2, the units of MC-dropout's sigma^2)

from one deterministic pass (dropout off): what the network thinks the frame's noise is, whatever
it knows about its own weights (that part is the epistemic sigma^2 of MC-dropout or the ensemble).
"""

from __future__ import annotations

from typing import Mapping

import torch
from torch import nn

LOG_VAR_RANGE = (-12.0, 12.0)  # the clamp of the training loss (ultrasodm.training.losses)


def aleatoric_from_log_var(model: nn.Module, log_var: torch.Tensor) -> torch.Tensor:
    """(..., 6) log s_z^2 -> (...) sigma_a^2 in parameter units."""
    return model.scaling.variance(log_var.float().clamp(*LOG_VAR_RANGE)).sum(-1)


@torch.no_grad()
def aleatoric_sigma2(model: nn.Module, batch: Mapping[str, torch.Tensor]) -> torch.Tensor:
    """(B, T-1) aleatoric sigma^2 of a batch of windows; one pass in eval mode, the model's
    train/eval state restored afterwards."""
    if not getattr(model, "heteroscedastic", False):
        raise ValueError("aleatoric sigma^2 needs a heteroscedastic model (variant option heteroscedastic: true)")
    previous = {m: m.training for m in model.modules()}
    model.eval()
    try:
        out = model(batch)
    finally:
        for m, mode in previous.items():
            m.training = mode
    return aleatoric_from_log_var(model, out["log_var"])
