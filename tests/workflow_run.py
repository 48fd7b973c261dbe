"""A tiny, real end-to-end run of the workflow, shared by the workflow, report and MLflow tests.

The tiny configuration is the default one with every size shrunk (few subjects, short scans, small
frames, a handful of training steps), so the whole DAG — simulation to report — runs in a few
minutes on two cores while exercising exactly the code paths of the default reproduction.
"""

from __future__ import annotations

import copy
import subprocess
import sys
from pathlib import Path

import yaml

REPO = Path(__file__).resolve().parents[1]

# Overrides applied on top of config/config.yaml (nested dicts are merged key by key).
TINY_OVERRIDES: dict = {
    "simulate": {"n_subjects": 5, "scans_per_subject": 1, "n_frames": 24, "image_size": [48, 64]},
    "data": {"min_frames": 16},
    "preprocess": {"image_size": [32, 40]},
    "seeds": [0],
    "contrastive": {"steps": 6, "batch_size": 8, "eval_every": 3, "eval_triplets": 32},
    "training": {"epochs": 2, "steps_per_epoch": 2, "batch_size": 2},
    "uncertainty": {"k": 3},
    "tracking": {"experiment": "ultrasodm-tiny"},
    "performance": {"scaling_lengths": [16, 32, 64], "scaling_repeats": 1, "streaming_max_frames": 16,
                    "metrics_scan_frames": 20, "metrics_image_size": [48, 64]},
}


def deep_merge(base: dict, overrides: dict) -> dict:
    out = copy.deepcopy(base)
    for key, value in overrides.items():
        if isinstance(value, dict) and isinstance(out.get(key), dict):
            out[key] = deep_merge(out[key], value)
        else:
            out[key] = copy.deepcopy(value)
    return out


def tiny_config(extra: dict | None = None) -> dict:
    base = yaml.safe_load((REPO / "config" / "config.yaml").read_text())
    cfg = deep_merge(base, TINY_OVERRIDES)
    # Keys that exist only once their stage exists: shrink them when present.
    for section, key, value in TINY_EXTRA_IF_PRESENT:
        if isinstance(cfg.get(section), dict) and key in cfg[section]:
            cfg[section][key] = deep_merge(cfg[section][key], value) if isinstance(value, dict) else value
    cfg["variants"] = {name: base["variants"][name] for name in TINY_VARIANTS}
    return deep_merge(cfg, extra or {})


# The tiny run trains the Linear row, the optical-flow model and the full model (which the HITL and
# streaming stages need); every other variant is built and trained a step in the unit tests.
TINY_VARIANTS = ["linear", "flow", "ultrasodm"]


# (section, key, value): shrink benchmark sizes etc. when the stage declares the key.
TINY_EXTRA_IF_PRESENT: list[tuple[str, str, object]] = []


def snakemake(workdir: Path, *args: str, timeout: int = 900) -> subprocess.CompletedProcess:
    """Run the project's Snakefile in ``workdir`` (its own config/config.yaml, results/, logs/)."""
    cmd = [
        sys.executable, "-m", "snakemake",
        "--snakefile", str(REPO / "Snakefile"),
        "--directory", str(workdir),
        "--configfile", str(workdir / "config" / "config.yaml"),
        *args,
    ]
    return subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, cwd=workdir)


def prepare_workdir(workdir: Path, cfg: dict) -> Path:
    (workdir / "config").mkdir(parents=True, exist_ok=True)
    (workdir / "config" / "config.yaml").write_text(yaml.safe_dump(cfg, sort_keys=False))
    return workdir
