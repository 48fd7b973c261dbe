"""What every HITL job shares: the atomic CSV writer, the MLflow run of a job, the display name of a
gate's estimator."""

from __future__ import annotations

import contextlib
from typing import Any, Mapping

import pandas as pd

from ultrasodm.core.tracking import RunTracker, tracked_run
from ultrasodm.core.utils import atomic_path


def write_csv(df: pd.DataFrame, path) -> None:
    with atomic_path(path) as tmp:
        df.to_csv(tmp, index=False)


def track(cfg: Mapping[str, Any], rule: str, variant: str | None, seed: int | None):
    """An MLflow run of this job (a do-nothing tracker when the config has no tracking section)."""
    if not cfg.get("tracking"):
        return contextlib.nullcontext(RunTracker())
    name = rule if variant is None else f"{rule} {variant} seed{seed}"
    return tracked_run(
        cfg["tracking"],
        run_name=name,
        rule=rule,
        stage="hitl",
        dataset=cfg["data"]["name"],
        config=cfg,
        variant=variant,
        seed=seed,
    )


def gate_name(estimator: str) -> str:
    """The gate's estimator and its quantity, as the figures name it."""
    # here, not at the top: it loads scikit-learn, which importing this module does not
    from ultrasodm.uncertainty.estimators import LABELS, score_quantity

    return f"{LABELS.get(estimator, estimator)} ({score_quantity(estimator)})"
