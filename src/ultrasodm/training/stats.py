"""Training statistics of every (variant, seed) as one table (for the report's benchmark table)."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Sequence

import pandas as pd

from ultrasodm.core.errors import DataError
from ultrasodm.core.utils import atomic_path

STATS_COLUMNS = (
    "variant",
    "seed",
    "n_parameters",
    "train_steps",
    "train_windows",
    "samples_per_s",
    "pairs_per_s",
    "samples_per_cpu_s",
    "train_s",
    "train_cpu_s",
    "wall_s",
    "peak_rss_mb",
    "peak_cuda_mb",
    "device",
    "threads",
    "final_train_loss",
    "final_val_loss",
)


def collect_train_stats(stats_paths: Sequence[str], benchmark_paths: Sequence[str], out_path) -> pd.DataFrame:
    """Join each run's ``train_stats.json`` with its Snakemake benchmark TSV (job wall time ``s``
    and peak resident memory ``max_rss`` in MB, start-up included) into one CSV."""
    rows = []
    # results/models/{variant}/seed{seed}/train_stats.json <-> benchmarks/models/{variant}/seed{seed}/train.tsv
    bench = {Path(p).parent.parts[-2:]: p for p in benchmark_paths}
    for path in stats_paths:
        try:
            stats = json.loads(Path(path).read_text())
        except (OSError, json.JSONDecodeError) as exc:
            raise DataError(f"{path}: cannot read training stats ({exc})") from None
        row = {k: stats.get(k) for k in STATS_COLUMNS}
        b = bench.get(Path(path).parent.parts[-2:])
        if b is not None and Path(b).exists():
            tsv = pd.read_csv(b, sep="\t")
            row["job_s"] = float(tsv["s"].iloc[0])
            row["job_max_rss_mb"] = float(tsv["max_rss"].iloc[0]) if "max_rss" in tsv else None
        rows.append(row)
    table = pd.DataFrame(rows)
    with atomic_path(out_path) as tmp:
        table.to_csv(tmp, index=False)
    return table
