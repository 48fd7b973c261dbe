"""The job of rule ``evaluate_model``: every seed of one variant predicted and scored on every
split it needs, in one process.

Each prediction job used to be its own process, and each scoring another: ~10 s of Python,
torch, h5py and MLflow start-up for a few seconds of work, 132 times in the default run; then one
job per (variant, seed) still paid ~5 s of Python / torch imports, ~3 s of MLflow set-up and ~0.7 s
of matplotlib import for ~7 s of work, 33 times. Here one job per variant runs, for each seed and
split in sequence, ``ultrasodm.predict.window.predict_scans`` then
``ultrasodm.metrics.evaluation.evaluate_predictions_job`` -- the same functions, each tested on its
own -- and each is a named step of the job's log (``ultrasodm.core.rulekit.step``:
``predict_scans seed0 val``, ``evaluate_predictions seed0 val``, ...).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any, Mapping

from ultrasodm.core.rulekit import step
from ultrasodm.core.utils import set_threads
from ultrasodm.metrics.evaluation import evaluate_predictions_job
from ultrasodm.predict.window import predict_scans  # torch: this module serves the evaluate_model job only
from ultrasodm.training.data import SplitFiles


@dataclass(frozen=True)
class SplitOutputs:
    """Where one split's prediction file, per-scan table and summary go (docs/design.md paths)."""

    predictions: str | Path
    table: str | Path
    summary: str | Path


def evaluate_model_job(
    cfg: Mapping[str, Any],
    variant: str,
    seed: int,
    model_path: str | Path,
    files: Mapping[str, SplitFiles],
    outputs: Mapping[str, SplitOutputs],
    *,
    window: int | None,
    stride: int,
    batch_size: int,
    device: str = "cpu",
    threads: int = 1,
    step_label: str = "",
) -> dict[str, dict]:
    """For every split of ``files`` (in order): predict its scans with the sliding window, write
    ``outputs[split].predictions``, then score them against the cache and log the summary to
    MLflow. Returns ``{split: summary}``. Steps are named ``predict_scans [step_label ]split``."""
    set_threads(threads)
    summaries = {}
    for split, split_files in files.items():
        out = outputs[split]
        name = f"{step_label} {split}" if step_label else split
        with step(f"predict_scans {name}"):
            predict_scans(
                model_path,
                split_files,
                out.predictions,
                window=window,
                stride=stride,
                batch_size=batch_size,
                device=device,
                threads=threads,
                split=split,
                seed=int(seed),
            )
        with step(f"evaluate_predictions {name}"):
            summaries[split] = evaluate_predictions_job(
                cfg,
                variant,
                int(seed),
                out.predictions,
                split_files.cache,
                out.table,
                out.summary,
                split=split,
                threads=threads,
            )
    return summaries


def evaluate_variant_job(
    cfg: Mapping[str, Any],
    variant: str,
    models: Mapping[int, str | Path],
    files: Mapping[str, SplitFiles],
    outputs: Mapping[int, Mapping[str, SplitOutputs]],
    *,
    window: int | None,
    stride: int,
    batch_size: int,
    device: str = "cpu",
    threads: int = 1,
) -> dict[int, dict[str, dict]]:
    """Rule ``evaluate_model``: ``evaluate_model_job`` for every seed of ``models`` ``{seed: model
    path}`` in order, with ``outputs[seed]`` -- each seed's files and MLflow run exactly as a job of
    its own would write them. Returns ``{seed: {split: summary}}``."""
    missing = [s for s in models if s not in outputs]
    if missing:
        raise ValueError(f"no outputs given for seed(s) {missing}")
    return {
        int(seed): evaluate_model_job(
            cfg,
            variant,
            int(seed),
            model_path,
            files,
            outputs[seed],
            window=window,
            stride=stride,
            batch_size=batch_size,
            device=device,
            threads=threads,
            step_label=f"seed{seed}",
        )
        for seed, model_path in models.items()
    }
