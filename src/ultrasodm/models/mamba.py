"""Selective state-space (Mamba) blocks: Inner Mamba (causal over time), Dual Mamba (FPS / NPS
orderings with a sigmoid gate) and the bidirectional Mamba of UltrasOM.

The scan itself is Mamba's selective SSM (Gu & Dao 2023),
``h_t = exp(Delta_t A) h_{t-1} + Delta_t B_t x_t,  y_t = C_t h_t + D x_t``, with input-dependent
Delta, B, C. It comes from the ``mambapy`` package (pure PyTorch, parallel scan: runs on CPU). On
CUDA, when the ``mamba_ssm`` package is installed, the same modules run its fused kernel instead:
``mambapy``'s blocks have exactly the parameters of the official ones, so a checkpoint is the same
either way. The backend is picked once: whether ``mamba_ssm`` imports is decided at this module's
import (:data:`SCAN_KERNEL`), and each :class:`SelectiveSSM` switches its blocks when it is placed
on a device (``.to`` / ``.cuda`` / ``.cpu``), never per forward call.
"""

from __future__ import annotations

import contextlib
from typing import Iterator

import torch
import torch.nn as nn
from mambapy.mamba import Mamba, MambaConfig

from ultrasodm.models.temporal import TemporalModule


def _import_mamba_ssm_scan():
    try:
        # here, not at the top: mamba_ssm loads only for the callers that need it
        from mamba_ssm.ops.selective_scan_interface import selective_scan_fn
    except Exception:  # not installed, or built for another CUDA
        return None
    return selective_scan_fn


# The fused CUDA selective scan of ``mamba_ssm``, or None: decided once, when the package is imported.
SCAN_KERNEL = _import_mamba_ssm_scan()


def selective_scan_backend(x: torch.Tensor) -> str:
    """``"mamba_ssm"`` (fused CUDA kernel) for CUDA inputs when that package imports, else
    ``"mambapy"`` (parallel scan in PyTorch, any device)."""
    return "mamba_ssm" if x.is_cuda and SCAN_KERNEL is not None else "mambapy"


class SelectiveSSM(nn.Module):
    """A stack of Mamba residual blocks over sequences: (B, L, D) -> (B, L, D), causal in L."""

    def __init__(self, dim: int, n_layers: int = 1, d_state: int = 16, expand: int = 2):
        super().__init__()
        self.config = MambaConfig(
            d_model=dim, n_layers=n_layers, d_state=d_state, expand_factor=expand, pscan=True, use_cuda=False
        )
        self.mamba = Mamba(self.config)
        if SCAN_KERNEL is not None:
            for layer in self.mamba.layers:
                layer.mixer.selective_scan_cuda = SCAN_KERNEL

    def _apply(self, fn, *args, **kwargs):
        # Every device move (.to, .cuda, .cpu) goes through _apply: the one place where the
        # backend follows the weights (mambapy's blocks read config.use_cuda at forward time).
        out = super()._apply(fn, *args, **kwargs)
        self.config.use_cuda = selective_scan_backend(self.mamba.layers[0].mixer.A_log) == "mamba_ssm"
        return out

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        # The scan runs in float32 even under mixed precision (exp/cumulative products underflow
        # in half precision; the CUDA kernel does not take bfloat16 through mambapy).
        with torch.autocast(device_type=x.device.type, enabled=False):
            return self.mamba(x.float())

    def initial_state(self, batch: int, device=None) -> list:
        """mambapy's empty recurrent state: per layer (h = None, the last d_conv - 1 inputs = 0)."""
        c = self.config
        return [(None, torch.zeros(batch, c.d_inner, c.d_conv - 1, device=device)) for _ in range(c.n_layers)]

    def step(self, x: torch.Tensor, state: list | None = None) -> tuple[torch.Tensor, list]:
        """One sequence element x (B, D) -> (y (B, D), state): the recurrent form of ``forward``."""
        state = self.initial_state(x.shape[0], x.device) if state is None else state
        with torch.autocast(device_type=x.device.type, enabled=False):
            return self.mamba.step(x.float(), list(state))


@contextlib.contextmanager
def sequential_scan(module: nn.Module) -> Iterator[nn.Module]:
    """Inside the block every :class:`SelectiveSSM` of ``module`` runs mambapy's step-by-step scan
    (``h_t = exp(Delta_t A) h_{t-1} + Delta_t B_t x_t``, a loop over L) instead of the parallel scan.
    Same function (to float rounding); what graph exporters need: the parallel scan writes into views
    in place, which a traced graph (TorchScript / ONNX) does not reproduce."""
    ssms = [m for m in module.modules() if isinstance(m, SelectiveSSM)]
    previous = [m.config.pscan for m in ssms]
    for m in ssms:
        m.config.pscan = False
    try:
        yield module
    finally:
        for m, value in zip(ssms, previous):
            m.config.pscan = value


class InnerMamba(TemporalModule):
    """Local causal encoding over time, one sequence per token position:

    y_in[:, :, n] = Mamba(e[:, :, n])       (B, T', N, D): y_in[:, t] depends on e[:, :t+1] only
    """

    state_name = "inner_mamba"
    causal = True

    def __init__(self, dim: int, n_layers: int, d_state: int, expand: int):
        super().__init__()
        self.ssm = SelectiveSSM(dim, n_layers, d_state, expand)

    def forward(self, tokens: torch.Tensor) -> torch.Tensor:
        B, T, N, D = tokens.shape
        seq = tokens.permute(0, 2, 1, 3).reshape(B * N, T, D)  # time is the sequence axis
        y = self.ssm(seq)
        return y.reshape(B, N, T, D).permute(0, 2, 1, 3).to(tokens.dtype)

    def step(self, token: torch.Tensor, state: list | None = None) -> tuple[torch.Tensor, list]:
        """The next pair's tokens (B, N, D) -> (y_in of that pair (B, N, D), state)."""
        B, N, D = token.shape
        y, state = self.ssm.step(token.reshape(B * N, D), state)
        return y.reshape(B, N, D).to(token.dtype), state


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


class SpaceTimeBiMamba(BiMamba, TemporalModule):
    """UltrasOM's temporal module: :class:`BiMamba` over all tokens of the window, time-major.
    tokens (B, T', N, D) -> (B, T', N, D); not causal (the backward scan sees the future)."""

    state_name = "bi_mamba"

    def forward(self, tokens: torch.Tensor) -> torch.Tensor:
        B, T, N, D = tokens.shape
        return super().forward(tokens.reshape(B, T * N, D)).view(B, T, N, D)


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
