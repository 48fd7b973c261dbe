"""The seed of a variant that the apply stage applies: the best on the validation split."""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Mapping

import numpy as np

from ultrasodm.core.errors import DataError
from ultrasodm.metrics.effects import higher_is_better

SELECTION_RULE = (
    "the seed whose validation-split mean of the metric is best (highest for *_score "
    "metrics, lowest for errors); ties go to the seed listed first"
)


def select_best_seed(summaries: Mapping[str, str | os.PathLike], metric: str) -> dict:
    """Pick the best seed of a variant from its validation summaries ``{seed: summary.json}``
    (``ultrasodm.metrics.write_summary`` format). Returns ``{"seed", "metric", "value",
    "values": {seed: mean}, "rule"}``."""
    values: dict[str, float | None] = {}
    for seed, path in summaries.items():
        try:
            doc = json.loads(Path(path).read_text())
        except (OSError, json.JSONDecodeError) as exc:
            raise DataError(f"{path}: cannot read summary ({exc})") from None
        metrics = doc.get("metrics") or {}
        if metric not in metrics:
            raise DataError(f"{path}: no metric '{metric}' (has: {', '.join(sorted(metrics)) or 'none'})")
        values[str(seed)] = metrics[metric].get("mean")
    finite = [(s, v) for s, v in values.items() if v is not None and np.isfinite(v)]
    if not finite:
        raise DataError(f"{next(iter(summaries.values()))}: metric '{metric}' is undefined for every seed")
    sign = -1.0 if higher_is_better(metric) else 1.0
    best_seed, best_value = min(finite, key=lambda sv: sign * sv[1])  # min keeps the first of ties
    return {"seed": best_seed, "metric": metric, "value": best_value, "values": values, "rule": SELECTION_RULE}
