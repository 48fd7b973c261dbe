"""Pose networks: components (backbone, flow blend, patch embedding, FPS/NPS sampling, temporal
modules, Mamba, fusion, head), the network that composes them (``network``) and the variant
registry (build / load / record).

Public API (imported lazily, so ``ultrasodm.models.variants`` stays importable without torch):
``build_model``, ``build_from_spec``, ``enable_mc_dropout``, ``load_model``, ``count_parameters``,
``variant_spec``.
"""

from __future__ import annotations

import importlib

_EXPORTS = {
    "build_model": "registry",
    "build_from_spec": "registry",
    "enable_mc_dropout": "registry",
    "load_model": "registry",
    "count_parameters": "registry",
    "model_record": "registry",
    "ConstantMotion": "network",
    "PoseNet": "network",
    "variant_spec": "variants",
    "needs_flow": "variants",
    "needs_priors": "variants",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str):
    if name in _EXPORTS:
        return getattr(importlib.import_module(f"{__name__}.{_EXPORTS[name]}"), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
