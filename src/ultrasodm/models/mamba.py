"""Selective state-space (Mamba) blocks: Inner Mamba (causal over time), Dual Mamba (FPS / NPS
orderings with a sigmoid gate) and the bidirectional Mamba of UltrasOM.

The scan itself is Mamba's selective SSM (Gu & Dao 2023),
``h_t = exp(Delta_t A) h_{t-1} + Delta_t B_t x_t,  y_t = C_t h_t + D x_t``, with input-dependent
Delta, B, C. It comes from the ``mambapy`` package (pure PyTorch, parallel scan: runs on CPU). On
CUDA, when the ``mamba_ssm`` package is installed, the same modules run its fused kernel instead:
``mambapy``'s blocks have exactly the parameters of the official ones, so a checkpoint is the same
either way. :func:`selective_scan_backend` is the one place that chooses.
"""

from __future__ import annotations

import functools

import torch
import torch.nn as nn
from mambapy.mamba import Mamba, MambaConfig


@functools.lru_cache(maxsize=1)
def _mamba_ssm_scan():
    try:
        from mamba_ssm.ops.selective_scan_interface import selective_scan_fn
    except Exception:  # not installed, or built for another CUDA
        return None
    return selective_scan_fn


def selective_scan_backend(x: torch.Tensor) -> str:
    """``"mamba_ssm"`` (fused CUDA kernel) for CUDA inputs when that package imports, else
    ``"mambapy"`` (parallel scan in PyTorch, any device)."""
    return "mamba_ssm" if x.is_cuda and _mamba_ssm_scan() is not None else "mambapy"


class SelectiveSSM(nn.Module):
    """A stack of Mamba residual blocks over sequences: (B, L, D) -> (B, L, D), causal in L."""

    def __init__(self, dim: int, n_layers: int = 1, d_state: int = 16, expand: int = 2):
        super().__init__()
        self.config = MambaConfig(
            d_model=dim, n_layers=n_layers, d_state=d_state, expand_factor=expand, pscan=True, use_cuda=False
        )
        self.mamba = Mamba(self.config)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        backend = selective_scan_backend(x)
        self.config.use_cuda = backend == "mamba_ssm"  # read by every block at forward time
        if self.config.use_cuda:
            for layer in self.mamba.layers:
                layer.mixer.selective_scan_cuda = _mamba_ssm_scan()
        # The scan runs in float32 even under mixed precision (exp/cumulative products underflow
        # in half precision; the CUDA kernel does not take bfloat16 through mambapy).
        with torch.autocast(device_type=x.device.type, enabled=False):
            return self.mamba(x.float())


class InnerMamba(nn.Module):
    """Local causal encoding over time, one sequence per token position.

    tokens (B, T', N, D) -> y_in (B, T', N, D); y_in[:, t] depends on tokens[:, :t+1] only.
    """

    def __init__(self, dim: int, n_layers: int, d_state: int, expand: int):
        super().__init__()
        self.ssm = SelectiveSSM(dim, n_layers, d_state, expand)

    def forward(self, tokens: torch.Tensor) -> torch.Tensor:
        B, T, N, D = tokens.shape
        seq = tokens.permute(0, 2, 1, 3).reshape(B * N, T, D)  # time is the sequence axis
        y = self.ssm(seq)
        return y.reshape(B, N, T, D).permute(0, 2, 1, 3).to(tokens.dtype)


class BiMamba(nn.Module):
    """UltrasOM's bidirectional Mamba over a flattened space-time sequence (B, L, D) -> (B, L, D):
    the mean of a forward scan and a backward scan (separate parameters)."""

    def __init__(self, dim: int, n_layers: int, d_state: int, expand: int):
        super().__init__()
        self.forward_ssm = SelectiveSSM(dim, n_layers, d_state, expand)
        self.backward_ssm = SelectiveSSM(dim, n_layers, d_state, expand)

    def forward(self, seq: torch.Tensor) -> torch.Tensor:
        fwd = self.forward_ssm(seq)
        bwd = self.backward_ssm(seq.flip(1)).flip(1)
        return (0.5 * (fwd + bwd)).to(seq.dtype)


def serialise(tokens: torch.Tensor, order: torch.Tensor) -> torch.Tensor:
    """Z = {y_{pi(i)}}: tokens (B, T', N, D) gathered by order (B, T', M) -> (B, T'*M, D), time-major."""
    B, T, N, D = tokens.shape
    M = order.shape[-1]
    picked = torch.gather(tokens, 2, order[..., None].expand(B, T, M, D))  # (B, T', M, D)
    return picked.reshape(B, T * M, D)


class DualMamba(nn.Module):
    """Global aggregation over the FPS and NPS orderings of the Inner-Mamba tokens.

        Z_F = {y_{pi_F(i)}},  Z_N = {y_{pi_N(i)}}
        O_F = Mamba_FPS(Z_F; Theta_F),  O_N = Mamba_NPS(Z_N; Theta_N)     (separate parameters)
        O_dual = sigma(W_g [O_F, O_N]) * O_F + (1 - sigma(W_g [O_F, O_N])) * O_N

    Both orderings take the same number M of tokens per pair and are serialised pair by pair, so
    position i of Z_F and of Z_N belong to the same pair and the gate is taken token by token.
    With one stream only (the FPS-only / NPS-only ablations) there is no gate: O_dual = O_F (O_N).
    """

    def __init__(self, dim: int, streams: tuple[str, ...], n_layers: int, d_state: int, expand: int):
        super().__init__()
        if not streams or set(streams) - {"fps", "nps"}:
            raise ValueError(f"streams must be a non-empty subset of (fps, nps), got {streams}")
        self.streams = tuple(streams)
        self.mamba_fps = SelectiveSSM(dim, n_layers, d_state, expand) if "fps" in streams else None
        self.mamba_nps = SelectiveSSM(dim, n_layers, d_state, expand) if "nps" in streams else None
        self.gate = nn.Linear(2 * dim, dim) if len(self.streams) == 2 else None

    def forward(self, y_in: torch.Tensor, orders: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        out: dict[str, torch.Tensor] = {}
        if self.mamba_fps is not None:
            out["O_F"] = self.mamba_fps(serialise(y_in, orders["fps"])).to(y_in.dtype)  # (B, T'*M, D)
        if self.mamba_nps is not None:
            out["O_N"] = self.mamba_nps(serialise(y_in, orders["nps"])).to(y_in.dtype)
        if self.gate is not None:
            g = torch.sigmoid(self.gate(torch.cat([out["O_F"], out["O_N"]], dim=-1)))
            out["O_dual"] = g * out["O_F"] + (1 - g) * out["O_N"]
        else:
            out["O_dual"] = out["O_F"] if "O_F" in out else out["O_N"]
        return out
