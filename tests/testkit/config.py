"""The one home of the tests' configurations: the default config as the workflow sees it, the
tiny training config of the unit tests and the tiny workflow config of the end-to-end run, and the
one deep merge (Snakemake's own ``update_config``, what ``--configfile`` does)."""

from __future__ import annotations

import copy
from pathlib import Path

import yaml
from snakemake.utils import update_config

from ultrasodm.core.config import load_config as _load_config

REPO = Path(__file__).resolve().parents[2]


def deep_merge(base: dict, overrides: dict) -> dict:
    """A copy of ``base`` with ``overrides`` merged in recursively (nested dicts key by key)."""
    out = copy.deepcopy(base)
    update_config(out, copy.deepcopy(overrides))
    return out


def load_config(overrides: dict | None = None) -> dict:
    """config/config.yaml (+ overrides, merged recursively), validated, defaults filled: the config a
    workflow run sees (ultrasodm.core.config)."""
    return _load_config(overrides=overrides)


TINY_ARCH = {
    "dim": 12,
    "heads": 2,
    "head_hidden": 8,
    "efficientnet": {"width_mult": 0.1, "depth_mult": 0.1, "out_stride": 8},
    "resnet": {"base_width": 4, "out_stride": 8},
    "cnn": {"widths": [4, 8, 8]},
    "flow_encoder": {"widths": [4, 8]},
    "mamba": {"n_layers": 1, "d_state": 4, "expand": 1},
    "sampling": {"tokens": 4, "k": 2, "tau_grad": 1.0},
}


def tiny_config(variants: dict | None = None, **training) -> dict:
    """The default variants (+ ``variants``) with tiny sizes and a few training steps."""
    t = {
        "architecture": TINY_ARCH,
        "epochs": 3,
        "steps_per_epoch": 2,
        "batch_size": 2,
        "val_windows": 2,
        "curriculum": {"start": 3, "end": 4},
        "warmup_steps": 1,
    }
    t = deep_merge(t, training)
    return load_config({"training": t, **({"variants": variants} if variants else {})})


# Overrides applied on top of config/config.yaml (nested dicts are merged key by key).
TINY_OVERRIDES: dict = {
    # events dense enough that the training subjects hold rapid motion, contact losses and slips, so
    # that the acquisition cascade fits its cause stage and the learned prompts run end to end
    "simulate": {
        "n_subjects": 4,
        "test_subjects": 1,  # the held-out test subject, its own seed (split.test_subjects: held_out)
        "scans_per_subject": 1,
        "n_frames": 24,
        "image_size": [48, 64],
        "events": {"rapid_motion": 3, "poor_contact": 3, "slip": 3},
    },
    "split": {"n_folds": 4, "train_folds": [0, 1, 2], "val_folds": [3]},  # a subject per fold
    "data": {"min_frames": 16},
    "preprocess": {"image_size": [32, 40]},
    "seeds": [0],
    "contrastive": {"steps": 6, "batch_size": 8, "eval_every": 3, "eval_triplets": 32},
    "training": {"epochs": 2, "steps_per_epoch": 2, "batch_size": 2},
    "uncertainty": {"k": 3, "seeds": [0]},
    "tracking": {"experiment": "ultrasodm-tiny"},
    "performance": {
        "scaling_lengths": [16, 32, 64],
        "scaling_repeats": 1,
        "streaming_max_frames": 16,
        "metrics_scan_frames": 20,
        "metrics_image_size": [48, 64],
    },
}


def tiny_workflow_config(extra: dict | None = None) -> dict:
    """config/config.yaml with every size shrunk (TINY_OVERRIDES) and the TINY_VARIANTS only."""
    base = yaml.safe_load((REPO / "config" / "config.yaml").read_text())
    cfg = deep_merge(base, TINY_OVERRIDES)
    # Keys that exist only once their stage exists: shrink them when present.
    for section, key, value in TINY_EXTRA_IF_PRESENT:
        if isinstance(cfg.get(section), dict) and key in cfg[section]:
            cfg[section][key] = deep_merge(cfg[section][key], value) if isinstance(value, dict) else value
    cfg["variants"] = {name: base["variants"][name] for name in TINY_VARIANTS}
    cfg["variants"]["linear"] = {
        **cfg["variants"]["linear"],
        "seeds": [0, 1, 2],
    }  # its own seeds: a second evaluate rule
    return deep_merge(cfg, extra or {})


# The tiny run trains the Linear row (three seeds of its own here: a second evaluate rule), the baseline and
# the optical-flow model (a buildup step: the ablation effects) and the full model (which the HITL
# and streaming stages need); every other variant is built and trained a step in the unit tests.
TINY_VARIANTS = ["linear", "baseline", "flow", "ultrasodm"]


# (section, key, value): shrink benchmark sizes etc. when the stage declares the key.
TINY_EXTRA_IF_PRESENT: list[tuple[str, str, object]] = []
