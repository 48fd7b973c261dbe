"""Training: windows over the cache, the multi-component loss, the resumable training loop.

Public API (imported lazily): ``WindowDataset``, ``SplitFiles``, ``load_split``, ``PoseLoss``,
``train_variant``, ``train_model_job``.
"""

from __future__ import annotations

import importlib

_EXPORTS = {
    "WindowDataset": "data",
    "SplitFiles": "data",
    "load_split": "data",
    "PoseLoss": "losses",
    "train_variant": "trainer",
    "train_model_job": "jobs",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str):
    if name in _EXPORTS:
        return getattr(importlib.import_module(f"{__name__}.{_EXPORTS[name]}"), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
