"""Variant name -> model, and model.pt: ``build_model(variant_name, cfg)`` builds the network a
variant's config entry describes (:class:`ultrasodm.models.network.PoseNet`, composed of the
components the entry names; see :mod:`ultrasodm.models.variants`) or the ``constant_motion`` model;
``model_record`` / ``load_model`` write and read it with everything needed to rebuild it.
"""

from __future__ import annotations

from typing import Any, Mapping

import torch
import torch.nn as nn

from ultrasodm.core.errors import DataError
from ultrasodm.models.network import ConstantMotion, PoseNet
from ultrasodm.models.variants import needs_priors, variant_spec

__all__ = [
    "ConstantMotion",
    "PoseNet",
    "build_from_spec",
    "build_model",
    "count_parameters",
    "enable_mc_dropout",
    "load_model",
    "model_record",
]

MODEL_FORMAT = "ultrasodm-model/1"


def build_from_spec(spec: Mapping[str, Any], embedding_dim: int | None = None) -> nn.Module:
    """Build the model a resolved variant spec describes (``variants.variant_spec``)."""
    if spec["model"] == "constant_motion":
        return ConstantMotion()
    return PoseNet(
        spec["components"],
        spec["architecture"],
        embedding_dim if needs_priors(spec) else None,
        heteroscedastic=bool(spec.get("heteroscedastic", False)),
    )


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
