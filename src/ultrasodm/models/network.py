"""The pose network, written as the paper's equations. Shapes: B windows of T frames, T' = T - 1
frame pairs (I_{t-1}, I_t), N tokens per pair on an (H, W) grid, width D.

    flow_t    = [u_{t-1->t}, mean_{k=t-C+1..t} u_{k-1->k}]       the pair's flow and its causal context
                                                                 (C = architecture.flow_context; 0: u only)
    f_learned = Encoder(I_{t-1}, I_t [, flow_t])                 (B*T', C, h', w')   backbone.py
    f_fused   = a f_learned + (1 - a) f_flow,                    a = sigmoid(W_a [f_learned, f_flow])
                                                                 flow stream: flow.py (flow=blend)
    e_{t,i,j} = Linear(Patch(f_fused)) + PE(t, i, j)             (B, T', N, D)       embedding.py
                (t: the pair in the window, or in the scan: architecture.time_positions)
    e        += prior_t = W_e [e_{t-1}, e_t, e_t - e_{t-1}] + G(change_t)  (contrastive priors)
    e         = TokenDropout(e)                                  (MC-dropout on the tokens; 0: none)
    y_in      = Temporal(e)                                      Inner Mamba (causal in t), or
                                                                 UltrasOM's Bi-Mamba, DC2-Net's
                                                                 self-attention, or none (temporal.py)
    FPS / NPS streams (sampling.py): pi_F, pi_N order each pair's tokens (global coverage / local detail)
    O_F = Mamba_FPS(Z_F), O_N = Mamba_NPS(Z_N),  Z = {y_in[pi(i)]}              Dual Mamba (mamba.py)
    O_dual    = g O_F + (1 - g) O_N,  g = sigmoid(W_g [O_F, O_N])                sigmoid-gated fusion
    F_fused   = CrossAttention(q = mean_i O_dual, [O_F, O_N])    (B, T', D)           fusion.py
              (without streams: F = mean_i y_in)
    params    = mean + scale * Regressor(Dropout(F_fused))       (B, T', 6) local T_{t-1<-t}  head.py
    [log_var  = log s_z^2 per DoF, the regressor's 6 more outputs (B, T', 6) heteroscedastic variants only]

Every part is built once, in the constructor, from the variant's components; the choices (flow
input or blend, priors or not, which temporal module, streams or the token mean) are made there,
so ``forward`` runs one fixed path. ``forward`` = ``pair_tokens`` (everything up to the prior:
deterministic) -> ``temporal_features`` (token dropout to F_fused) -> ``head`` (regressor, target
scaling), so that MC-dropout and the streaming predictor can run the deterministic part once and
only the stochastic rest K times (``ultrasodm.uncertainty.mc_dropout``).

The attribute names (hence the state-dict keys of model.pt) are those of the network before this
module existed: ``encoder``, ``flow_encoder``, ``blend``, ``embed``, ``prior``, ``token_dropout``,
``inner_mamba`` / ``bi_mamba`` / ``self_attention``, ``dual_mamba``, ``cross_attention``,
``regressor``, ``scaling``.
"""

from __future__ import annotations

from typing import Any, Mapping

import torch
import torch.nn as nn
from torch.utils.checkpoint import checkpoint

from ultrasodm.core.errors import ConfigError
from ultrasodm.models.backbone import build_encoder
from ultrasodm.models.embedding import MotionPrior, PooledEmbedding, VideoPatchEmbedding
from ultrasodm.models.flow import AttentionBlend, FlowEncoder
from ultrasodm.models.fusion import CrossAttentionFusion, SelfAttentionTemporal
from ultrasodm.models.head import Regressor, TargetScaling
from ultrasodm.models.mamba import DualMamba, InnerMamba, SpaceTimeBiMamba
from ultrasodm.models.sampling import sample_orderings
from ultrasodm.models.temporal import NoTemporal, TemporalModule

# components.temporal -> the module (all share TemporalModule's interface)
TEMPORAL_MODULES: dict[str, type[TemporalModule]] = {
    "none": NoTemporal,
    "inner_mamba": InnerMamba,
    "bi_mamba": SpaceTimeBiMamba,
    "attention": SelfAttentionTemporal,
}


def build_temporal(kind: str, dim: int, arch: Mapping[str, Any]) -> TemporalModule:
    """The temporal module of ``components.temporal`` with sizes from ``arch``."""
    if kind not in TEMPORAL_MODULES:
        raise ConfigError(f"components.temporal: unknown {kind!r} (known: {', '.join(TEMPORAL_MODULES)})")
    cls = TEMPORAL_MODULES[kind]
    if cls is NoTemporal:
        return NoTemporal()
    if cls is SelfAttentionTemporal:
        return SelfAttentionTemporal(dim, arch["heads"])
    m = arch["mamba"]
    return cls(dim, m["n_layers"], m["d_state"], m["expand"])


class ConstantMotion(nn.Module):
    """The paper's "Linear" row: every pair moves by the training set's mean local transform."""

    def __init__(self):
        super().__init__()
        self.scaling = TargetScaling()

    def set_target_stats(self, mean, scale) -> None:
        self.scaling.set_stats(mean, scale)

    def forward(self, batch: Mapping[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        B, T = batch["frames"].shape[:2]
        z = torch.zeros(B, T - 1, 6, device=batch["frames"].device)
        return {"params": self.scaling(z)}  # the mean, (B, T-1, 6)


def _frame_pairs(frames: torch.Tensor, flow: torch.Tensor | None) -> torch.Tensor:
    """(B, T, h, w) -> the pairs (I_{t-1}, I_t) as channels (B, T', 2, h, w)."""
    return torch.stack([frames[:, :-1], frames[:, 1:]], dim=2)


def _frame_pairs_and_flow(frames: torch.Tensor, flow: torch.Tensor | None) -> torch.Tensor:
    """flow = input: the pairs plus their flow as more channels, (B, T', 2 + 2 or 4, h, w)."""
    return torch.cat([_frame_pairs(frames, None), flow], dim=2)


class PoseNet(nn.Module):
    """Composable pose network; the full UltrasODM pass is the module docstring's."""

    def __init__(
        self,
        components: Mapping[str, Any],
        arch: Mapping[str, Any],
        embedding_dim: int | None,
        heteroscedastic: bool = False,
    ):
        super().__init__()
        c = dict(components)
        D = arch["dim"]
        self.flow_mode = c["flow"]  # none | input | blend (read by the streaming predictor)
        self.streams = tuple(c["streams"])

        # f_learned = Encoder(I_{t-1}, I_t [, flow]); f_fused = a f_learned + (1 - a) f_flow
        # the flow prior: each pair's flow (2 channels) [+ the mean flow of the last flow_context pairs]
        self.flow_context = int(arch.get("flow_context", 0) or 0) if self.flow_mode != "none" else 0
        self.flow_channels = 4 if self.flow_context else 2
        self.pair_input = _frame_pairs_and_flow if self.flow_mode == "input" else _frame_pairs
        self.encoder = build_encoder(c["encoder"], 2 + self.flow_channels if self.flow_mode == "input" else 2, arch)
        C = self.encoder.out_channels
        if self.flow_mode == "blend":
            self.flow_encoder = FlowEncoder(
                C, self.encoder.out_stride, arch["flow_encoder"]["widths"], in_channels=self.flow_channels
            )
            self.blend = AttentionBlend(C)
            self.fuse_flow = self._blend_flow
        else:
            self.fuse_flow = self._learned_only

        # e = Linear(Patch(f_fused)) + PE (+ prior_t)
        self.embed = VideoPatchEmbedding(C, D, arch["patch"]) if c["tokens"] == "patch" else PooledEmbedding(C, D)
        # PE's time index: the pair's place in its window, or in the scan (batch["start"]: the
        # window's first pair), so that whole-scan prediction puts every pair where training saw it
        self.scan_positions = arch.get("time_positions", "window") == "scan"
        # MC-dropout reaching the temporal model as well as the head (0: the head only)
        p_tokens = float(arch.get("token_dropout", 0.0))
        self.token_dropout = nn.Dropout(p_tokens) if p_tokens > 0 else nn.Identity()
        if c["priors"]:
            if not embedding_dim:
                raise ConfigError("priors need the contrastive embedding size (embedding_dim)")
            self.prior = MotionPrior(embedding_dim, D)
            self.add_prior = self._add_prior
        else:
            self.add_prior = self._no_prior

        # y_in = Temporal(e), held under its historic name (the state-dict prefix of its weights)
        temporal = build_temporal(c["temporal"], D, arch)
        self.add_module(temporal.state_name, temporal)
        self._temporal_name = temporal.state_name

        # FPS / NPS streams -> Dual Mamba -> cross-attention, or the mean of each pair's tokens
        if self.streams:
            self.sampling = dict(arch["sampling"])
            m = arch["mamba"]
            self.dual_mamba = DualMamba(D, self.streams, m["n_layers"], m["d_state"], m["expand"])
            self.cross_attention = CrossAttentionFusion(D, arch["heads"])
            self.orderings = self._stream_orderings
            self.pair_features = self._dual_stream_features
        else:
            self.orderings = self._no_orderings
            self.pair_features = self._token_mean

        # params = mean + scale * Regressor(F_fused) [and log s_z^2: a heteroscedastic variant]
        self.heteroscedastic = bool(heteroscedastic)
        self.regressor = Regressor(D, arch["head_hidden"], arch["dropout"], self.heteroscedastic)
        self.scaling = TargetScaling()
        self.gradient_checkpointing = False

    @property
    def temporal(self) -> TemporalModule:
        return self._modules[self._temporal_name]

    def set_target_stats(self, mean, scale) -> None:
        self.scaling.set_stats(mean, scale)

    # ------------------------------------------------------------------ f_fused
    def _encode(self, x: torch.Tensor) -> torch.Tensor:
        if self.gradient_checkpointing and self.training and torch.is_grad_enabled():
            return checkpoint(self.encoder, x, use_reentrant=False)  # recompute in backward: less memory
        return self.encoder(x)

    def _blend_flow(self, f_learned: torch.Tensor, flow: torch.Tensor) -> torch.Tensor:
        """f_fused = a f_learned + (1 - a) f_flow, f_flow = FlowEncoder(flow) on f_learned's grid."""
        return self.blend(f_learned, self.flow_encoder(flow, tuple(f_learned.shape[-2:])))

    @staticmethod
    def _learned_only(f_learned: torch.Tensor, flow: torch.Tensor | None) -> torch.Tensor:
        return f_learned

    def fused_features(self, pairs: torch.Tensor, flow: torch.Tensor | None) -> torch.Tensor:
        """Image features of pairs (n, 2 or 4, h, w) [flow (n, 2, h, w)] -> f_fused (n, C, h', w')."""
        return self.fuse_flow(self._encode(pairs), flow)

    # ------------------------------------------------------------------ tokens e
    def _add_prior(self, tokens: torch.Tensor, batch: Mapping[str, torch.Tensor]) -> torch.Tensor:
        return tokens + self.prior(batch["embedding"], batch["group"])[:, :, None, :]

    @staticmethod
    def _no_prior(tokens: torch.Tensor, batch: Mapping[str, torch.Tensor]) -> torch.Tensor:
        return tokens

    def _stream_orderings(self, frames: torch.Tensor, grid: tuple[int, int]) -> dict[str, torch.Tensor]:
        """pi_F, pi_N of every pair: {"fps", "nps"}: (B, T', M) token indices."""
        s, N = self.sampling, grid[0] * grid[1]
        return sample_orderings(frames, grid, min(s["tokens"], N), min(s["k"], N), s["tau_grad"])

    @staticmethod
    def _no_orderings(frames: torch.Tensor, grid: tuple[int, int]) -> None:
        return None

    def pair_tokens(self, batch: Mapping[str, torch.Tensor]) -> dict[str, Any]:
        """The deterministic trunk: {"tokens": e (B, T', N, D) with PE and prior, "orders": FPS / NPS
        orderings {(B, T', M)} or None}. Draws no random numbers."""
        frames = batch["frames"]  # (B, T, h, w) in [0, 1]
        B, Tp = frames.shape[0], frames.shape[1] - 1
        flow = batch.get("flow")  # (B, T', 2, h, w) for flow variants
        pairs = self.pair_input(frames, flow)  # (B, T', 2 or 4, h, w)
        f = self.fused_features(pairs.flatten(0, 1), None if flow is None else flow.flatten(0, 1))
        start = batch["start"] if self.scan_positions else None  # (B,) the windows' first pair
        tokens, grid = self.embed(f.view(B, Tp, *f.shape[1:]), start)  # (B, T', N, D)
        return {"tokens": self.add_prior(tokens, batch), "orders": self.orderings(frames, grid)}

    # ------------------------------------------------------------------ F_fused
    def _dual_stream_features(self, y_in: torch.Tensor, orders: Mapping[str, torch.Tensor]) -> torch.Tensor:
        """Dual Mamba over the FPS / NPS serialisations, gate, cross-attention: -> F_fused (B, T', D)."""
        B, Tp, _, D = y_in.shape
        M = orders[self.streams[0]].shape[-1]
        dual = self.dual_mamba(y_in, orders)  # O_F, O_N (B, T'*M, D), O_dual
        queries = dual["O_dual"].view(B, Tp, M, D).mean(dim=2)  # q_t = mean_i O_dual[t, i]
        context = torch.cat([dual[k] for k in ("O_F", "O_N") if k in dual], dim=1)  # [O_F, O_N]
        return self.cross_attention(queries, context)

    @staticmethod
    def _token_mean(y_in: torch.Tensor, orders: Any) -> torch.Tensor:
        return y_in.mean(dim=2)  # (B, T', D)

    def temporal_features(self, tokens: torch.Tensor, orders: Mapping[str, torch.Tensor] | None) -> torch.Tensor:
        """Token dropout, the temporal module, the dual stream and fusion: (B, T', N, D) -> (B, T', D)."""
        # contiguous: a dropout mask is drawn in memory order, so the same tokens in another layout
        # would get other masks (MC-dropout's shared trunk must draw what whole passes draw)
        e = self.token_dropout(tokens.contiguous())
        return self.pair_features(self.temporal(e), orders)

    # ------------------------------------------------------------------ params
    def head(self, features: torch.Tensor) -> torch.Tensor:
        """F_fused (B, T', D) -> local 6-DoF (B, T', 6): regressor (dropout) and target scaling."""
        return self.scaling(self.regressor(features)[..., :6])

    def forward(self, batch: Mapping[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        trunk = self.pair_tokens(batch)
        features = self.temporal_features(trunk["tokens"], trunk["orders"])
        z = self.regressor(features)  # (B, T', 6), or (B, T', 12) with the variance head
        out = {"params": self.scaling(z[..., :6]), "features": features}
        if self.heteroscedastic:
            out["log_var"] = z[..., 6:]  # log s_z^2 (B, T', 6); variance: self.scaling.variance
        return out
