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
    heteroscedastic: true     # opt-in: the regressor also predicts a log-variance per DoF, trained
                              # with a Gaussian NLL (weight uncertainty.heteroscedastic.nll_weight)
    loss: {ranking: 0.1}      # overrides of training.loss
    architecture: {dim: 64}   # overrides of training.architecture
    label: UltrasODM          # how tables, figures and MLflow name it (default: the key)
    role: full                # comparison | buildup | full | ablation | extra (bar colour, MLflow tag)
    colour: "#d62728"         # its line colour in figures (default: a dashed Dark2 colour)
    stages: [uncertainty, streaming]   # extra stages it gets (HITL layer, streaming benchmark)
    order: 7                  # row position in tables and figures (default: its place in the config)
    parent: dual_stream       # buildup / ablation rows: the row it adds one factor to ...
    changes: [components.priors]   # ... and that factor: the spec keys in which it differs from its parent
    seeds: [0, 1, 2]          # its training seeds (default: the top-level seeds)
    training:                 # overrides of training for this variant only (window, batch, predict window)
      curriculum: {start: 32, end: 32}
      batch_size: 2
      predict: {window: scan} # scan: one window over the whole scan (a causal temporal module's state
                              # carried from the first pair to the last)

``variant_spec`` merges the overrides into the shared settings and checks that the components fit
together; the result is everything needed to rebuild the model (it is saved in model.pt).
"""

from __future__ import annotations

import copy
from typing import Any, Mapping

from ultrasodm.core.errors import ConfigError

ENCODERS = ("efficientnet", "resnet", "cnn")
ROLES = ("comparison", "buildup", "full", "ablation", "extra")
EXTRA_STAGES = ("uncertainty", "streaming")
# Keys of an entry that say how a variant is shown and which extra stages it gets: they never change
# the trained model, so they stay out of its spec and of the training rule's params.
DISPLAY_KEYS = ("label", "role", "colour", "order", "stages")
# Keys that say where a variant sits in the ablation and which seeds train it: no model depends on them.
ABLATION_KEYS = ("parent", "changes", "seeds")
# training keys a variant may override (how it sees the scans; the optimiser stays the shared one)
TRAINING_OVERRIDES = ("curriculum", "batch_size", "batch_frames", "window_stride", "predict")
FLOW_MODES = ("none", "input", "blend")
TOKENS = ("pool", "patch")
TEMPORAL = ("none", "attention", "inner_mamba", "bi_mamba")
STREAMS = ("fps", "nps")


def _merge(base: dict, override: Mapping, where: str) -> dict:
    """Deep-merge ``override`` into a copy of ``base``; unknown keys are a ConfigError."""
    _check_override(base, override, where)
    return _overlay(copy.deepcopy(base), override)


def _overlay(out: dict, override: Mapping) -> dict:
    for key, value in override.items():
        out[key] = _overlay(out[key], value) if isinstance(out[key], dict) else copy.deepcopy(value)
    return out


def _check_override(base: Mapping, override: Mapping, where: str) -> None:
    """The checks of ``_merge`` (every key known, a mapping where the base has one) without reading
    the base keys that ``override`` leaves alone."""
    for key, value in override.items():
        if key not in base:
            raise ConfigError(f"{where}.{key}: unknown key (known: {', '.join(sorted(base))})")
        if isinstance(base[key], Mapping):
            if not isinstance(value, Mapping):
                raise ConfigError(f"{where}.{key}: expected a mapping, got {value!r}")
            _check_override(base[key], value, f"{where}.{key}")


def variant_spec(cfg: Mapping[str, Any], name: str) -> dict:
    """The resolved specification of variant ``name``: model kind, components, loss weights and
    architecture sizes (shared ``training`` settings with the variant's overrides applied), and
    ``lr`` where the variant has a learning rate of its own."""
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
    if entry.get("training"):  # only set when given, as lr: other specs (and weights) stay as they were
        unknown = sorted(set(entry["training"]) - set(TRAINING_OVERRIDES))
        if unknown:
            raise ConfigError(
                f"variants.{name}.training.{unknown[0]}: not a per-variant key (known: {', '.join(TRAINING_OVERRIDES)})"
            )
        _check_override(training, entry["training"], f"variants.{name}.training")
        # the keys the entry sets, no more: a shared setting it leaves alone (the prediction stride)
        # is not part of its spec, so changing that setting changes no model
        spec["training"] = copy.deepcopy(dict(entry["training"]))
    if entry.get("lr") is not None:  # only set when given, as heteroscedastic: other specs stay as they were
        spec["lr"] = float(entry["lr"])
    if entry.get("heteroscedastic", False):
        if spec["model"] != "network":
            raise ConfigError(f"variants.{name}.heteroscedastic: needs model: network")
        # only set when on, so that the paper's variants keep exactly the spec (and weights) they had
        spec["heteroscedastic"] = True
        nll = ((cfg.get("uncertainty") or {}).get("heteroscedastic") or {}).get("nll_weight", 1.0)
        spec["loss"]["nll"] = float(nll)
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


def variant_training(cfg: Mapping[str, Any], name: str) -> dict:
    """The ``training`` section as variant ``name`` trains and predicts with: the shared one with the
    variant's own ``training`` overrides (curriculum, batch, predict window) applied."""
    return _merge(dict(cfg["training"]), variant_spec(cfg, name).get("training") or {}, f"variants.{name}.training")


def variant_seeds(cfg: Mapping[str, Any], name: str) -> list[int]:
    """The training seeds of variant ``name``: its own ``seeds``, else the top-level ``seeds``."""
    entry = (cfg.get("variants") or {}).get(name) or {}
    return [int(s) for s in (entry.get("seeds") if entry.get("seeds") is not None else cfg["seeds"])]


def variant_runs(cfg: Mapping[str, Any], variants: list[str] | None = None) -> list[tuple[str, int]]:
    """Every trained (variant, seed), variants in row order (or those given), seeds in config order."""
    return [(v, s) for v in (variant_order(cfg) if variants is None else variants) for s in variant_seeds(cfg, v)]


def hitl_seeds(cfg: Mapping[str, Any]) -> list[int]:
    """The seeds of the HITL layer (``uncertainty.seeds``, null: the top-level seeds): each must be a
    training seed of every variant that gets the uncertainty stage (ConfigError otherwise)."""
    chosen = (cfg.get("uncertainty") or {}).get("seeds")
    seeds = [int(s) for s in (cfg["seeds"] if chosen is None else chosen)]
    for name in variants_with_stage(cfg, "uncertainty"):
        missing = sorted(set(seeds) - set(variant_seeds(cfg, name)))
        if missing:
            raise ConfigError(f"uncertainty.seeds: {missing} are not training seeds of variant {name}")
    return seeds


def all_seeds(cfg: Mapping[str, Any]) -> list[int]:
    """Every seed some variant trains with (the seed wildcard's values), in first-seen order."""
    return list(dict.fromkeys([int(s) for s in cfg["seeds"]] + [s for _, s in variant_runs(cfg)]))


def _leaves(tree: Any, prefix: str = "") -> dict[str, Any]:
    """A nested mapping flattened to {"a.b.c": leaf}; lists and scalars are leaves."""
    if not isinstance(tree, Mapping):
        return {prefix: tree}
    out: dict[str, Any] = {}
    for key, value in tree.items():
        out.update(_leaves(value, f"{prefix}.{key}" if prefix else str(key)))
    return out


# spec keys that name or describe a variant: never a factor of the ablation
_NOT_FACTORS = ("name", "description")
_MISSING = object()  # a key one spec lacks


def spec_differences(cfg: Mapping[str, Any], name: str, other: str) -> list[str]:
    """The resolved-spec keys (dotted leaves, e.g. ``components.temporal``) in which variants ``name``
    and ``other`` differ, sorted; a key set in one spec only counts as a difference."""
    a, b = (_factor_leaves(cfg, n) for n in (name, other))
    return sorted(k for k in set(a) | set(b) if a.get(k, _MISSING) != b.get(k, _MISSING))


def _factor_leaves(cfg: Mapping[str, Any], name: str) -> dict[str, Any]:
    """The resolved spec's leaves, with the training keys a variant may override as it trains with
    them (so that a row with its own window compares with one on the shared settings)."""
    spec = variant_spec(cfg, name)
    training = variant_training(cfg, name)
    spec["training"] = {k: training[k] for k in TRAINING_OVERRIDES if k in training}
    return {k: v for k, v in _leaves(spec).items() if k.split(".")[0] not in _NOT_FACTORS}


def check_ablation_chain(cfg: Mapping[str, Any]) -> dict[str, str]:
    """Check that every variant with a ``parent`` differs from it in exactly the factors its
    ``changes`` declare (a declared ``training.curriculum`` covers ``training.curriculum.end``), and
    that every parent is a configured variant trained with every seed of its child (the effects pair
    scans seed by seed). Returns ``{variant: parent}`` of the rows whose parent is configured (a config
    may run a subset of the rows); a ConfigError names the first offending entry."""
    entries = cfg.get("variants") or {}
    parents = {}
    for name in variant_order(cfg):
        entry = entries[name] or {}
        parent = entry.get("parent")
        if parent is None:
            if entry.get("changes"):
                raise ConfigError(f"variants.{name}.changes: declared without a parent")
            continue
        where = f"variants.{name}"
        if parent == name:
            raise ConfigError(f"{where}.parent: a row cannot be its own parent")
        if parent not in entries:  # a config running a subset of the rows: no effect to estimate
            continue
        declared = [str(c) for c in entry.get("changes") or []]
        if not declared:
            raise ConfigError(f"{where}.changes: a row with a parent must declare the factor it changes")
        differing = spec_differences(cfg, name, parent)
        covered = lambda key, d: key == d or key.startswith(d + ".")  # noqa: E731
        undeclared = [k for k in differing if not any(covered(k, d) for d in declared)]
        unchanged = [d for d in declared if not any(covered(k, d) for k in differing)]
        if undeclared or unchanged:
            raise ConfigError(
                f"{where}.changes: {declared} against parent {parent}, but the specs differ in {differing or 'nothing'}"
                + (f" (undeclared: {undeclared})" if undeclared else "")
                + (f" (declared, unchanged: {unchanged})" if unchanged else "")
            )
        missing = sorted(set(variant_seeds(cfg, name)) - set(variant_seeds(cfg, parent)))
        if missing:
            raise ConfigError(f"{where}.seeds: seeds {missing} are not seeds of its parent {parent}")
        parents[name] = parent
    return parents


def is_heteroscedastic(spec: Mapping[str, Any]) -> bool:
    return bool(spec.get("heteroscedastic", False))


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


def training_entry(cfg: Mapping[str, Any], name: str) -> dict:
    """Variant ``name``'s entry without its display keys: what its trained model depends on (the
    training rule's params, so that relabelling or recolouring a variant never retrains it)."""
    entry = (cfg.get("variants") or {}).get(name)
    if entry is None:
        raise ConfigError(f"variants.{name}: no such variant")
    return {k: copy.deepcopy(v) for k, v in entry.items() if k not in DISPLAY_KEYS + ABLATION_KEYS}


def variant_order(cfg: Mapping[str, Any]) -> list[str]:
    """The configured variants in row order: by ``order`` where given (else the entry's 0-based
    place in the config), ties in config order."""
    entries = cfg.get("variants") or {}
    keyed = [
        ((entries[n] or {}).get("order") if (entries[n] or {}).get("order") is not None else i, i, n)
        for i, n in enumerate(entries)
    ]
    return [n for _, _, n in sorted(keyed)]


def variant_display(cfg: Mapping[str, Any]) -> dict[str, dict]:
    """``{name: {"label", "role", "colour"}}`` of every configured variant, in row order: what the
    report rules pass to ``ultrasodm.reporting`` and what MLflow tags a model run with."""
    entries = cfg.get("variants") or {}
    out = {}
    for name in variant_order(cfg):
        entry = entries[name] or {}
        out[name] = {
            "label": str(entry.get("label") or name),
            "role": str(entry.get("role") or "extra"),
            "colour": entry.get("colour"),
        }
    return out


def has_stage(cfg: Mapping[str, Any], name: str, stage: str) -> bool:
    """Whether variant ``name``'s ``stages`` name ``stage`` (``uncertainty``: the HITL layer;
    ``streaming``: the streaming benchmark); reads that variant's entry only."""
    if stage not in EXTRA_STAGES:
        raise ValueError(f"unknown stage {stage!r} (known: {', '.join(EXTRA_STAGES)})")
    entry = (cfg.get("variants") or {}).get(name) or {}
    return stage in (entry.get("stages") or [])


def variants_with_stage(cfg: Mapping[str, Any], stage: str) -> list[str]:
    """The configured variants whose ``stages`` name ``stage`` (see ``has_stage``), in row order."""
    return [n for n in variant_order(cfg) if has_stage(cfg, n, stage)]


def full_variant(cfg: Mapping[str, Any]) -> str | None:
    """The first variant (row order) with ``role: full`` (the method itself), or None."""
    return next((n for n, d in variant_display(cfg).items() if d["role"] == "full"), None)
