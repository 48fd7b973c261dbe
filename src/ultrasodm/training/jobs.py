"""The training job of rule ``train_model``: threads, MLflow run, then :func:`train_variant`."""

from __future__ import annotations

from pathlib import Path
from typing import Any, Mapping

from ultrasodm.core.tracking import MODEL_RULE, MODEL_STAGE, tracked_run
from ultrasodm.core.utils import set_threads
from ultrasodm.training.data import SplitFiles
from ultrasodm.training.trainer import train_variant


def train_model_job(
    cfg: Mapping[str, Any],
    variant: str,
    seed: int,
    inputs: Mapping[str, str],
    model_out: str | Path,
    stats_out: str | Path,
    threads: int = 1,
) -> dict:
    """Train one (variant, seed) inside its MLflow model run (``{variant} seed{seed}``, tagged
    ``stage=models``): params, per-epoch curves, training statistics and, with
    ``tracking.log_models``, the model file. The jobs that score the model add their metrics to
    this run (``ultrasodm.core.tracking.log_model_run_metrics``).

    ``inputs``: ``{train_cache, val_cache}`` and, when the variant uses them, ``{train,val}_flow``,
    ``{train,val}_embedding``, ``{train,val}_group`` (paths).
    """
    set_threads(threads)
    files = {
        split: SplitFiles(
            inputs[f"{split}_cache"],
            inputs.get(f"{split}_flow"),
            inputs.get(f"{split}_embedding"),
            inputs.get(f"{split}_group"),
        )
        for split in ("train", "val")
    }
    with tracked_run(
        cfg["tracking"],
        run_name=f"{variant} seed{seed}",
        rule=MODEL_RULE,
        stage=MODEL_STAGE,
        variant=variant,
        seed=int(seed),
        dataset=cfg["data"]["name"],
        config=cfg,
    ) as tracker:
        stats = train_variant(
            cfg, variant, int(seed), files["train"], files["val"], model_out, stats_out, tracker=tracker
        )
        tracker.log_metrics(
            {
                k: stats[k]
                for k in ("samples_per_s", "pairs_per_s", "peak_rss_mb", "wall_s", "n_parameters")
                if stats.get(k) is not None
            }
        )
        tracker.log_artifact(stats_out)
        if (cfg["tracking"] or {}).get("log_models", True):
            tracker.log_artifact(model_out, "model")
    return stats
