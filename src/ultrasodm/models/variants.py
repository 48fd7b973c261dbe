"""Variant specifications from the config (pure Python: importable without torch, e.g. by the
Snakefile to decide which inputs a variant's training job needs).

A variant is a config entry ``variants.<name>`` (schema: workflow/schemas/config.schema.yaml)::

    model: network            # or constant_motion (the paper's "Linear" row: no network)
    components:
      encoder: efficientnet   # efficientnet | resnet | cnn          (pair encoder)
      flow: blend             # none | input (flow as extra input channels) | blend (flow stream + alpha blend)
      tokens: patch           # pool (one token per pair) | patch (video patch embedding + 3-D PE)
      priors: true            # contrastive embeddings + DBSCAN group changes added to the tokens
      temporal: inner_mamba   # none | attention | inner_mamba | bi_mamba
      streams: [fps, nps]     # dual-stream sampling + Dual Mamba + gate + cross-attention
    loss: {ranking: 0.1}      # overrides of training.loss
    architecture: {dim: 64}   # overrides of training.architecture

``variant_spec`` merges the overrides into the shared settings and checks that the components fit
together; the result is everything needed to rebuild the model (it is saved in model.pt).
"""

from __future__ import annotations

import copy
from typing import Any, Mapping

from ultrasodm.core.errors import ConfigError

ENCODERS = ("efficientnet", "resnet", "cnn")
FLOW_MODES = ("none", "input", "blend")
TOKENS = ("pool", "patch")
TEMPORAL = ("none", "attention", "inner_mamba", "bi_mamba")
STREAMS = ("fps", "nps")


def _merge(base: dict, override: Mapping, where: str) -> dict:
    """Deep-merge ``override`` into a copy of ``base``; unknown keys are a ConfigError."""
    out = copy.deepcopy(base)
    for key, value in override.items():
        if key not in out:
            raise ConfigError(f"{where}.{key}: unknown key (known: {', '.join(sorted(out))})")
        if isinstance(out[key], dict):
            if not isinstance(value, Mapping):
                raise ConfigError(f"{where}.{key}: expected a mapping, got {value!r}")
            out[key] = _merge(out[key], value, f"{where}.{key}")
        else:
            out[key] = copy.deepcopy(value)
    return out


def variant_spec(cfg: Mapping[str, Any], name: str) -> dict:
    """The resolved specification of variant ``name``: model kind, components, loss weights and
    architecture sizes (shared ``training`` settings with the variant's overrides applied)."""
    variants = cfg.get("variants") or {}
    if name not in variants:
        raise ConfigError(f"variants.{name}: no such variant (configured: {', '.join(variants) or 'none'})")
    entry = variants[name] or {}
    training = cfg["training"]
    spec = {
        "name": name,
        "description": entry.get("description", ""),
        "model": entry.get("model", "network"),
        "uncertainty_weighting": bool(entry.get("uncertainty_weighting", False)),
        "components": copy.deepcopy(dict(entry.get("components") or {})),
        "loss": _merge(training["loss"], entry.get("loss") or {}, f"variants.{name}.loss"),
        "architecture": _merge(
            training["architecture"], entry.get("architecture") or {}, f"variants.{name}.architecture"
        ),
    }
    if spec["model"] == "network":
        _check_components(spec["components"], f"variants.{name}.components")
    elif spec["model"] != "constant_motion":
        raise ConfigError(f"variants.{name}.model: expected network or constant_motion, got {spec['model']!r}")
    return spec


def _check_components(c: dict, where: str) -> None:
    for key, allowed in (("encoder", ENCODERS), ("flow", FLOW_MODES), ("tokens", TOKENS), ("temporal", TEMPORAL)):
        if c.get(key) not in allowed:
            raise ConfigError(f"{where}.{key}: expected one of {', '.join(allowed)}, got {c.get(key)!r}")
    streams = list(c.get("streams") or [])
    if set(streams) - set(STREAMS) or len(set(streams)) != len(streams):
        raise ConfigError(f"{where}.streams: expected distinct values of fps, nps, got {streams}")
    if streams and c["tokens"] != "patch":
        raise ConfigError(f"{where}.streams: FPS/NPS sample patch tokens; set tokens: patch")
    c["streams"] = streams
    c["priors"] = bool(c.get("priors", False))


def needs_flow(spec: Mapping[str, Any]) -> bool:
    return spec["model"] == "network" and spec["components"].get("flow", "none") != "none"


def needs_priors(spec: Mapping[str, Any]) -> bool:
    return spec["model"] == "network" and bool(spec["components"].get("priors", False))


def variant_inputs(cfg: Mapping[str, Any], name: str, split: str) -> dict[str, str]:
    """Upstream files (docs/design.md paths) a variant reads for one split, keyed
    ``{split}_cache``, ``{split}_flow``, ``{split}_embedding``, ``{split}_group``; used by the rules,
    so that e.g. the Linear row never waits for the optical flow or the contrastive encoder."""
    spec = variant_spec(cfg, name)
    files = {f"{split}_cache": f"results/cache/{split}.h5"}
    if needs_flow(spec):
        files[f"{split}_flow"] = f"results/flow/{split}.h5"
    if needs_priors(spec):
        files[f"{split}_embedding"] = f"results/embeddings/{split}.h5"
        files[f"{split}_group"] = f"results/groups/{split}.h5"
    return files
