"""Per-scan metric tables (CSV) and per-run summaries (JSON), used by the evaluation rules.

A per-scan table has one row per scan: the column ``key`` (``sub%03d__%s``) first, then one column
per metric in the order they first appear. Scans may lack some metrics (GLE/LLE without
landmarks): those cells are empty (NaN). Floats are written at full precision.

The summary gives, per numeric column, the mean and the sample standard deviation (ddof = 1)
over the scans where the value is defined (finite), and how many that were; undefined results
are written as JSON ``null`` rather than the non-standard ``NaN``.
"""

from __future__ import annotations

import math
import os
from typing import Iterable, Mapping

import numpy as np
import pandas as pd

from ultrasodm.core.errors import DataError
from ultrasodm.core.utils import atomic_path, write_json

KEY = "key"


def per_scan_frame(rows: Iterable[Mapping]) -> pd.DataFrame:
    """Rows (dicts with ``key`` and metric values) -> DataFrame, ``key`` first, one row per scan."""
    rows = [dict(r) for r in rows]
    for i, row in enumerate(rows):
        if KEY not in row:
            raise DataError(f"per-scan table: row {i} has no '{KEY}' column")
    keys = [r[KEY] for r in rows]
    duplicates = sorted({k for k in keys if keys.count(k) > 1})
    if duplicates:
        raise DataError(f"per-scan table: scan keys appear more than once: {', '.join(map(str, duplicates))}")
    columns = [KEY] + list(dict.fromkeys(c for r in rows for c in r if c != KEY))
    return pd.DataFrame(rows, columns=columns)


def write_per_scan_table(rows: Iterable[Mapping], path: str | os.PathLike) -> pd.DataFrame:
    """Write the per-scan table as CSV (atomically) and return it."""
    table = per_scan_frame(rows)
    with atomic_path(path) as tmp:
        table.to_csv(tmp, index=False)
    return table


def read_per_scan_table(path: str | os.PathLike) -> pd.DataFrame:
    """Read a table written by ``write_per_scan_table``."""
    try:
        table = pd.read_csv(path, dtype={KEY: str})
    except (OSError, pd.errors.ParserError, pd.errors.EmptyDataError) as exc:
        raise DataError(f"{path}: cannot read per-scan table ({exc})") from None
    if KEY not in table.columns:
        raise DataError(f"{path}: per-scan table has no '{KEY}' column")
    return table


def _finite_or_none(x: float) -> float | None:
    return float(x) if math.isfinite(x) else None


def summarise(table: pd.DataFrame | Iterable[Mapping]) -> dict:
    """Mean and SD over scans of every numeric column.

    Returns ``{"n_scans": int, "metrics": {name: {"mean": float|None, "sd": float|None, "n": int}}}``
    where ``n`` counts the scans with a finite value; SD is the sample SD (ddof = 1), None for n < 2.
    """
    if not isinstance(table, pd.DataFrame):
        table = per_scan_frame(table)
    metrics = {}
    for name in table.columns:
        if name == KEY or not pd.api.types.is_numeric_dtype(table[name]):
            continue
        values = table[name].to_numpy(dtype=np.float64)
        values = values[np.isfinite(values)]
        n = int(values.size)
        metrics[name] = {
            "mean": _finite_or_none(values.mean()) if n else None,
            "sd": _finite_or_none(values.std(ddof=1)) if n > 1 else None,
            "n": n,
        }
    return {"n_scans": int(len(table)), "metrics": metrics}


def write_summary(path: str | os.PathLike, summary: Mapping, **meta) -> dict:
    """Write ``summary`` (from ``summarise``) plus descriptive fields (variant, seed, split, ...)
    as JSON, atomically. Returns what was written."""
    clash = sorted(set(meta) & set(summary))
    if clash:
        raise ValueError(f"meta fields clash with summary fields: {clash}")
    doc = {**meta, **summary}
    write_json(path, doc)
    return doc
