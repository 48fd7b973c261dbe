"""The job of rule ``evaluate_model``: one (variant, seed) predicted and scored on every split it
needs, in one process.

Each prediction job used to be its own process, and each scoring another: ~10 s of Python,
torch, h5py and MLflow start-up for a few seconds of work, 132 times in the default run. Here the
two steps run in sequence per split -- ``ultrasodm.predict.window.predict_scans`` then
``ultrasodm.metrics.evaluation.evaluate_predictions_job``, the same functions, each tested on its
own -- and each is a named step of the job's log (``ultrasodm.core.rulekit.step``).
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
) -> dict[str, dict]:
    """For every split of ``files`` (in order): predict its scans with the sliding window, write
    ``outputs[split].predictions``, then score them against the cache and log the summary to
    MLflow. Returns ``{split: summary}``."""
    set_threads(threads)
    summaries = {}
    for split, split_files in files.items():
        out = outputs[split]
        with step(f"predict_scans {split}"):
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
        with step(f"evaluate_predictions {split}"):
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
