"""Attention blocks: the cross-attention fusion of the global (FPS) and local (NPS) streams, and
the self-attention context block of DC2-Net.

Fusion (the paper's F_fused = CrossAttention(F_global, F_local)): each pair's query is the mean of
its gated dual-stream tokens O_dual (global layout and local detail, already mixed by the gate),
and it attends over every stream token of the window (O_F and O_N of all pairs):

    q_t     = mean_i O_dual[t, i]                                 (B, T', D)
    F_fused = q + MHA(LN(q), LN([O_F, O_N]))  then  + FFN(LN(.))   (pre-norm, residual)
"""

from __future__ import annotations

import torch
import torch.nn as nn

from ultrasodm.models.temporal import TemporalModule


class CrossAttentionFusion(nn.Module):
    """queries (B, T', D) attend over context tokens (B, L, D) -> (B, T', D)."""

    def __init__(self, dim: int, heads: int):
        super().__init__()
        self.norm_q = nn.LayerNorm(dim)
        self.norm_kv = nn.LayerNorm(dim)
        self.cross_attention = nn.MultiheadAttention(dim, heads, batch_first=True)
        self.norm_ff = nn.LayerNorm(dim)
        self.ffn = nn.Sequential(nn.Linear(dim, 2 * dim), nn.GELU(), nn.Linear(2 * dim, dim))

    def forward(self, queries: torch.Tensor, context: torch.Tensor) -> torch.Tensor:
        kv = self.norm_kv(context)
        attended, _ = self.cross_attention(self.norm_q(queries), kv, kv, need_weights=False)
        x = queries + attended
        return x + self.ffn(self.norm_ff(x))


class SelfAttentionContext(nn.Module):
    """DC2-Net's contextual block: self-attention over all tokens of the window. (B, L, D) -> (B, L, D)"""

    def __init__(self, dim: int, heads: int):
        super().__init__()
        self.block = nn.TransformerEncoderLayer(
            dim, heads, dim_feedforward=2 * dim, dropout=0.0, batch_first=True, norm_first=True
        )

    def forward(self, tokens: torch.Tensor) -> torch.Tensor:
        return self.block(tokens)


class SelfAttentionTemporal(SelfAttentionContext, TemporalModule):
    """DC2-Net's temporal module: :class:`SelfAttentionContext` over every token of the window.
    tokens (B, T', N, D) -> (B, T', N, D); not causal."""

    state_name = "self_attention"

    def forward(self, tokens: torch.Tensor) -> torch.Tensor:
        B, T, N, D = tokens.shape
        return super().forward(tokens.reshape(B, T * N, D)).view(B, T, N, D)
