"""Variant name -> model. ``build_model(variant_name, cfg)`` composes the components a variant's
config entry names (see :mod:`ultrasodm.models.variants`) into one :class:`PoseNet`, or returns a
:class:`ConstantMotion` model for the ``constant_motion`` kind.

The forward pass of a full UltrasODM network, with shapes (B windows of T frames, T' = T - 1 pairs):

    pairs (I_{t-1}, I_t)             (B, T', 2, h, w)      [+ flow as 2 more channels: flow=input]
    f_learned = encoder(pairs)       (B*T', C, h', w')
    f_fused = alpha f_learned + (1-alpha) f_flow             flow=blend (flow.py)
    e_{t,i,j} = Linear(Patch(f)) + PE(t,i,j)   (B, T', N, D) tokens=patch (embedding.py)
    e += prior_t (contrastive embeddings, group change)     priors (embedding.py)
    e = TokenDropout(e)                                      architecture.token_dropout (MC-dropout; 0: none)
    y_in = InnerMamba(e)                                     temporal=inner_mamba (causal in t)
    O_F, O_N, O_dual = DualMamba(y_in; FPS, NPS orders)      streams (sampling.py, mamba.py)
    F_fused = CrossAttention(mean_i O_dual, [O_F, O_N])      (B, T', D) (fusion.py)
    params = mean + scale * f_regressor(F_fused)             (B, T', 6) local T_{t-1<-t} (head.py)

Without streams the per-pair feature is the mean of its tokens after the temporal block.
``PoseNet.forward`` = ``pair_tokens`` (everything up to the prior: deterministic) ->
``temporal_features`` (token dropout to fusion) -> ``head`` (regressor, target scaling).
"""

from __future__ import annotations

from typing import Any, Mapping

import torch
import torch.nn as nn
from torch.utils.checkpoint import checkpoint

from ultrasodm.core.errors import ConfigError, DataError
from ultrasodm.models.backbone import build_encoder
from ultrasodm.models.embedding import MotionPrior, PooledEmbedding, VideoPatchEmbedding
from ultrasodm.models.flow import AttentionBlend, FlowEncoder
from ultrasodm.models.fusion import CrossAttentionFusion, SelfAttentionContext
from ultrasodm.models.head import Regressor, TargetScaling
from ultrasodm.models.mamba import BiMamba, DualMamba, InnerMamba
from ultrasodm.models.sampling import sample_orderings
from ultrasodm.models.variants import needs_priors, variant_spec

MODEL_FORMAT = "ultrasodm-model/1"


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


class PoseNet(nn.Module):
    """Composable pose network (see the module docstring for the full UltrasODM pass)."""

    def __init__(self, components: Mapping[str, Any], arch: Mapping[str, Any], embedding_dim: int | None):
        super().__init__()
        c = dict(components)
        self.flow_mode = c["flow"]
        self.temporal_kind = c["temporal"]
        self.streams = tuple(c["streams"])
        D = arch["dim"]
        m = arch["mamba"]
        in_channels = 2 + (2 if self.flow_mode == "input" else 0)
        self.encoder = build_encoder(c["encoder"], in_channels, arch)
        C = self.encoder.out_channels
        if self.flow_mode == "blend":
            self.flow_encoder = FlowEncoder(C, self.encoder.out_stride, arch["flow_encoder"]["widths"])
            self.blend = AttentionBlend(C)
        self.embed = VideoPatchEmbedding(C, D, arch["patch"]) if c["tokens"] == "patch" else PooledEmbedding(C, D)
        # MC-dropout reaching the temporal model as well as the head (0: the head only)
        p_tokens = float(arch.get("token_dropout", 0.0))
        self.token_dropout = nn.Dropout(p_tokens) if p_tokens > 0 else nn.Identity()
        if c["priors"]:
            if not embedding_dim:
                raise ConfigError("priors need the contrastive embedding size (embedding_dim)")
            self.prior = MotionPrior(embedding_dim, D)
        if self.temporal_kind == "inner_mamba":
            self.inner_mamba = InnerMamba(D, m["n_layers"], m["d_state"], m["expand"])
        elif self.temporal_kind == "bi_mamba":
            self.bi_mamba = BiMamba(D, m["n_layers"], m["d_state"], m["expand"])
        elif self.temporal_kind == "attention":
            self.self_attention = SelfAttentionContext(D, arch["heads"])
        if self.streams:
            self.sampling = dict(arch["sampling"])
            self.dual_mamba = DualMamba(D, self.streams, m["n_layers"], m["d_state"], m["expand"])
            self.cross_attention = CrossAttentionFusion(D, arch["heads"])
        self.regressor = Regressor(D, arch["head_hidden"], arch["dropout"])
        self.scaling = TargetScaling()
        self.gradient_checkpointing = False

    def set_target_stats(self, mean, scale) -> None:
        self.scaling.set_stats(mean, scale)

    def _encode(self, x: torch.Tensor) -> torch.Tensor:
        if self.gradient_checkpointing and self.training and torch.is_grad_enabled():
            return checkpoint(self.encoder, x, use_reentrant=False)  # recompute in backward: less memory
        return self.encoder(x)

    # The forward pass in three parts, so that MC-dropout and the streaming predictor can run the
    # deterministic trunk once and only the stochastic rest K times (ultrasodm.uncertainty.mc_dropout).
    def pair_tokens(self, batch: Mapping[str, torch.Tensor]) -> dict[str, Any]:
        """The deterministic trunk: {"tokens": (B, T', N, D) with PE and prior, "orders": FPS / NPS
        orderings {(B, T', M)} or None}. Draws no random numbers."""
        frames = batch["frames"]  # (B, T, h, w) in [0, 1]
        B, T, h, w = frames.shape
        Tp = T - 1
        x = torch.stack([frames[:, :-1], frames[:, 1:]], dim=2)  # (B, T', 2, h, w)
        if self.flow_mode == "input":
            x = torch.cat([x, batch["flow"]], dim=2)  # (B, T', 4, h, w)
        f = self._encode(x.flatten(0, 1))  # (B*T', C, h', w')
        if self.flow_mode == "blend":
            f_flow = self.flow_encoder(batch["flow"].flatten(0, 1), tuple(f.shape[-2:]))
            f = self.blend(f, f_flow)  # f_fused = alpha f_learned + (1 - alpha) f_flow
        f = f.view(B, Tp, *f.shape[1:])  # (B, T', C, h', w')
        tokens, grid = self.embed(f)  # (B, T', N, D)
        if hasattr(self, "prior"):
            tokens = tokens + self.prior(batch["embedding"], batch["group"])[:, :, None, :]
        orders = None
        if self.streams:
            s = self.sampling
            N = tokens.shape[2]
            orders = sample_orderings(frames, grid, min(s["tokens"], N), min(s["k"], N), s["tau_grad"])
        return {"tokens": tokens, "orders": orders}

    def temporal_features(self, tokens: torch.Tensor, orders: Mapping[str, torch.Tensor] | None) -> torch.Tensor:
        """Token dropout, the temporal module, the dual stream and fusion: (B, T', N, D) -> (B, T', D)."""
        # contiguous: a dropout mask is drawn in memory order, so the same tokens in another layout
        # would get other masks (MC-dropout's shared trunk must draw what whole passes draw)
        tokens = self.token_dropout(tokens.contiguous())
        B, Tp, N, D = tokens.shape
        if self.temporal_kind == "inner_mamba":
            y = self.inner_mamba(tokens)
        elif self.temporal_kind == "bi_mamba":
            y = self.bi_mamba(tokens.reshape(B, Tp * N, D)).view(B, Tp, N, D)
        elif self.temporal_kind == "attention":
            y = self.self_attention(tokens.reshape(B, Tp * N, D)).view(B, Tp, N, D)
        else:
            y = tokens
        if self.streams:
            M = orders["fps"].shape[-1]
            dual = self.dual_mamba(y, orders)
            queries = dual["O_dual"].view(B, Tp, M, D).mean(dim=2)  # (B, T', D)
            context = torch.cat([dual[k] for k in ("O_F", "O_N") if k in dual], dim=1)  # (B, L, D)
            return self.cross_attention(queries, context)
        return y.mean(dim=2)  # (B, T', D)

    def head(self, features: torch.Tensor) -> torch.Tensor:
        """(B, T', D) -> local 6-DoF (B, T', 6): regressor (dropout) and target scaling."""
        return self.scaling(self.regressor(features))

    def forward(self, batch: Mapping[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        trunk = self.pair_tokens(batch)
        features = self.temporal_features(trunk["tokens"], trunk["orders"])
        return {"params": self.head(features), "features": features}


def build_from_spec(spec: Mapping[str, Any], embedding_dim: int | None = None) -> nn.Module:
    """Build the model a resolved variant spec describes (``variants.variant_spec``)."""
    if spec["model"] == "constant_motion":
        return ConstantMotion()
    return PoseNet(spec["components"], spec["architecture"], embedding_dim if needs_priors(spec) else None)


def build_model(variant_name: str, cfg: Mapping[str, Any], embedding_dim: int | None = None) -> nn.Module:
    """Model of variant ``variant_name`` from the (validated) whole config ``cfg``.

    ``embedding_dim`` (size E of the contrastive embeddings) is only needed by variants with
    ``priors``; the training code reads it from the embeddings file.
    """
    return build_from_spec(variant_spec(cfg, variant_name), embedding_dim)


def enable_mc_dropout(model: nn.Module) -> nn.Module:
    """Evaluation mode everywhere (BatchNorm uses its running statistics) except the ``nn.Dropout``
    modules, which keep sampling: each forward pass is one Monte-Carlo dropout sample."""
    model.eval()
    for module in model.modules():
        if isinstance(module, nn.Dropout):
            module.train()
    return model


def count_parameters(model: nn.Module) -> dict[str, int]:
    total = sum(p.numel() for p in model.parameters())
    trainable = sum(p.numel() for p in model.parameters() if p.requires_grad)
    return {"total": int(total), "trainable": int(trainable)}


def model_record(model: nn.Module, spec: Mapping[str, Any], embedding_dim: int | None, **extra) -> dict:
    """What model.pt holds: weights plus everything needed to rebuild the model (plain types only,
    so ``torch.load(..., weights_only=True)`` reads it)."""
    return {
        "format": MODEL_FORMAT,
        "variant": spec["name"],
        "spec": dict(spec),
        "embedding_dim": embedding_dim,
        "state_dict": {k: v.detach().cpu() for k, v in model.state_dict().items()},
        **extra,
    }


def load_model(path, map_location="cpu") -> tuple[nn.Module, dict]:
    """Rebuild a trained model from ``model.pt``; returns (model in eval mode, the record)."""
    try:
        record = torch.load(path, map_location=map_location, weights_only=True)
    except Exception as exc:
        raise DataError(f"{path}: cannot read model ({type(exc).__name__}: {exc})") from None
    if not isinstance(record, dict) or record.get("format") != MODEL_FORMAT:
        raise DataError(f"{path}: not an ultrasodm model file (format {MODEL_FORMAT} expected)")
    model = build_from_spec(record["spec"], record.get("embedding_dim"))
    model.load_state_dict(record["state_dict"])
    return model.eval(), record
