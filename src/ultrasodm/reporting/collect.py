"""Reading the run outputs the report summarises (I/O only; the maths is in ``tables``).

- per-scan metric tables ``results/metrics/{variant}/seed{seed}/test_per_scan.csv`` -> one row per
  run with the mean over test scans of every metric (``per_seed_means``);
- training stats ``results/models/{variant}/seed{seed}/train_stats.json`` -> per-epoch history
  (``training_histories``).

Run files are passed as ``{(variant, seed): path}`` so the caller (a rule) decides the layout.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Iterable, Mapping, Sequence

import numpy as np
import pandas as pd

from ultrasodm.core.errors import DataError
from ultrasodm.metrics import read_per_scan_table
from ultrasodm.reporting.tables import Column

RunPaths = Mapping[tuple[str, str], str | os.PathLike]


def run_paths(paths: Iterable[str | os.PathLike], runs: Iterable[Sequence]) -> dict[tuple[str, str], str]:
    """Pair a rule's expanded input list with the ``(variant, seed)`` of each file (``runs`` in the
    same order, as ``expand`` writes them: variant-major). Each path must name its variant (a
    folder) and ``seed<seed>``, so a list in another order is an error, not a silently wrong table."""
    paths = [str(p) for p in paths]
    keys = [(str(v), str(s)) for v, s in runs]
    if len(paths) != len(keys):
        raise ValueError(f"{len(paths)} files for {len(keys)} (variant, seed) runs")
    for (v, s), p in zip(keys, paths):
        parts = Path(p).parts
        if v not in parts or f"seed{s}" not in parts:
            raise ValueError(f"{p}: expected the file of variant {v}, seed {s}")
    return dict(zip(keys, paths))


def per_seed_means(per_scan: RunPaths, columns: Iterable[Column]) -> pd.DataFrame:
    """One row per run: ``variant``, ``seed``, ``n_scans`` and, per column, the mean over the run's
    test scans of ``column.metric`` times ``column.scale`` (NaN-skipping: a scan without landmarks
    has no GLE; NaN when no scan has the metric)."""
    columns = list(columns)
    rows = []
    for (variant, seed), path in per_scan.items():
        table = read_per_scan_table(path)
        if table.empty:
            raise DataError(f"{path}: per-scan table has no scans")
        row = {"variant": str(variant), "seed": str(seed), "n_scans": len(table)}
        for col in columns:
            if col.metric in table:
                values = pd.to_numeric(table[col.metric], errors="coerce").to_numpy(dtype=np.float64)
                values = values[np.isfinite(values)]
                row[col.key] = float(values.mean()) * col.scale if values.size else np.nan
            else:
                row[col.key] = np.nan
        rows.append(row)
    return pd.DataFrame(rows)


def _read_json(path: str | os.PathLike) -> dict:
    try:
        with open(path) as f:
            return json.load(f)
    except (OSError, json.JSONDecodeError) as exc:
        raise DataError(f"{path}: cannot read JSON ({exc})") from None


def training_histories(stats: RunPaths) -> pd.DataFrame:
    """Per-epoch training history of every run, long format: ``variant, seed, epoch`` and the
    history's columns (``train_total``, ``val_total``, ``val_point``, ``lr``, ``window``, ...).

    Runs without a history (the ``constant_motion`` Linear row has no training loop) contribute
    no rows."""
    frames = []
    for (variant, seed), path in stats.items():
        doc = _read_json(path)
        history = doc.get("history")
        if history is None:
            raise DataError(f"{path}: training stats have no 'history'")
        if not history:
            continue
        frame = pd.DataFrame(history)
        if "epoch" not in frame:
            raise DataError(f"{path}: history rows have no 'epoch'")
        frame.insert(0, "seed", str(seed))
        frame.insert(0, "variant", str(variant))
        frames.append(frame)
    if not frames:
        return pd.DataFrame(columns=["variant", "seed", "epoch"])
    return pd.concat(frames, ignore_index=True)


def hitl_per_seed(
    uncertainty_reports: RunPaths,
    prompt_summaries: RunPaths | None = None,
    reacquisition_summaries: RunPaths | None = None,
) -> pd.DataFrame:
    """One row per (variant, seed) of the HITL layer on the test split, the keys of
    ``tables.HITL_TABLE``:

    - ``auroc``, ``auroc_worst``, ``spearman_rho``: from ``results/uncertainty/{v}/seed{s}/test_report.json``
      (sigma^2 of the gate's estimator; AUROC as a detector of frames whose local error exceeds the
      acceptable error, and of the worst-decile frames; Spearman
      correlation of sigma^2 and error over the test frames);
    - ``prompt_accuracy``, ``false_prompt_rate`` (%): gated prompts, from
      ``results/hitl/prompts/{v}/seed{s}/summary.json``;
    - ``FD_before``, ``FD_after``, ``FD_control`` (mm): mean FD over the test scans before, after
      re-acquiring the critical frames, and after re-acquiring as many random frames, from
      ``results/hitl/reacquisition/{v}/seed{s}/summary.json``.

    Prompts and reacquisition exist only on the synthetic data; without them those columns are NaN.
    """

    def number(value) -> float:
        return float(value) if value is not None else np.nan

    rows = []
    for (variant, seed), path in uncertainty_reports.items():
        rep = _read_json(path)
        try:
            row = {
                "variant": str(variant),
                "seed": str(seed),
                "auroc": number(rep["auroc_unacceptable"]),
                # the worst-decile AUROC of the gate's estimator (older reports: not there)
                "auroc_worst": number(rep.get("auroc_worst")),
                "spearman_rho": number(rep["spearman_rho"]),
            }
        except KeyError as exc:
            raise DataError(f"{path}: uncertainty report has no {exc}") from None
        row.update(
            prompt_accuracy=np.nan, false_prompt_rate=np.nan, FD_before=np.nan, FD_after=np.nan, FD_control=np.nan
        )
        if prompt_summaries and (variant, seed) in prompt_summaries:
            p = prompt_summaries[(variant, seed)]
            gated = _read_json(p).get("gated")
            if not isinstance(gated, dict):
                raise DataError(f"{p}: prompt summary has no 'gated' section")
            row["prompt_accuracy"] = 100 * number(gated.get("accuracy"))
            row["false_prompt_rate"] = 100 * number(gated.get("false_prompt_rate"))
        if reacquisition_summaries and (variant, seed) in reacquisition_summaries:
            p = reacquisition_summaries[(variant, seed)]
            conditions = {c.get("condition"): c for c in _read_json(p).get("conditions", [])}
            if "before" not in conditions or "reacquired" not in conditions:
                raise DataError(f"{p}: reacquisition summary lacks the 'before' / 'reacquired' conditions")
            row["FD_before"] = number(conditions["before"]["FD_mean"])
            row["FD_after"] = number(conditions["reacquired"]["FD_mean"])
            if "random_control" in conditions:
                row["FD_control"] = number(conditions["random_control"]["FD_mean"])
        rows.append(row)
    return pd.DataFrame(rows)
