"""The one interface of the temporal modules (what runs between the tokens e and the per-pair
features): ``forward(tokens) -> y`` over a window, and, for the causal ones, ``step(token, state)
-> (y_t, state)`` one pair at a time.

    y = Temporal(e)        e, y: (B, T', N, D)   (T' pairs of a window, N tokens per pair)

The concrete modules live beside their building blocks: :class:`ultrasodm.models.mamba.InnerMamba`
(causal over t, one sequence per token position: has ``step``), :class:`ultrasodm.models.mamba.
SpaceTimeBiMamba` (UltrasOM's bidirectional Mamba over the flattened space-time sequence) and
:class:`ultrasodm.models.fusion.SelfAttentionTemporal` (DC2-Net's self-attention over the window);
:class:`NoTemporal` is the identity of the variants without a temporal module.

``state_name`` is the attribute under which the network holds the module, hence the prefix of its
weights in model.pt: it is the name the network has always used (``inner_mamba``, ``bi_mamba``,
``self_attention``), so that checkpoints written before this interface existed still load.
"""

from __future__ import annotations

from typing import Any, ClassVar

import torch
import torch.nn as nn


class TemporalModule(nn.Module):
    """Base class: ``forward(tokens (B, T', N, D)) -> y (B, T', N, D)``.

    A module with ``causal = True`` computes ``y[:, t]`` from ``tokens[:, :t+1]`` only and also
    offers ``step(token (B, N, D), state) -> (y_t (B, N, D), state)`` (``state`` None before the
    first pair): running ``step`` over t gives ``forward``'s outputs, at O(1) cost per pair.
    """

    state_name: ClassVar[str]
    causal: ClassVar[bool] = False

    def step(self, token: torch.Tensor, state: Any = None) -> tuple[torch.Tensor, Any]:
        raise NotImplementedError(f"{type(self).__name__} is not causal: it has no recurrent step")


class NoTemporal(TemporalModule):
    """y = e: no temporal mixing (the per-pair variants). Causal, with an empty state."""

    state_name = "no_temporal"
    causal = True

    def forward(self, tokens: torch.Tensor) -> torch.Tensor:
        return tokens

    def step(self, token: torch.Tensor, state: Any = None) -> tuple[torch.Tensor, Any]:
        return token, None
