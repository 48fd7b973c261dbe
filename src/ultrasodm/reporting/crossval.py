"""Cross-validation tables (rule ``crossval_tables``, rules/crossval.smk): Table 1, Table 2 and the
TUS-REC table over every fold's run, mean (SD) over folds and seeds.

One (fold, seed) run contributes one value per metric: the mean over that fold's test scans of
that seed's model, as in the single-split tables. The mean and the SD (ddof = 1) are over all the
runs of a variant, folds and seeds together, the way the TUS-REC baselines report their folds.
``crossval_runs.csv`` keeps every run's values, for a reader who wants the spread between folds.
"""

from __future__ import annotations

import dataclasses
import os
from typing import Mapping

import pandas as pd

from ultrasodm.core.utils import atomic_path
from ultrasodm.reporting import collect, tables
from ultrasodm.reporting.tables import METRIC_TABLES, TableSpec
from ultrasodm.reporting.variants import Display, ordered_variants

PathLike = str | os.PathLike


def _crossval_spec(spec: TableSpec) -> TableSpec:
    return dataclasses.replace(
        spec,
        name=f"crossval_{spec.name}",
        label=f"{spec.label}, cross-validation",
        per_seed="the mean over one fold's test scans of one seed's model",
        run_unit="(fold, seed) run",
        run_short="run",
    )


CROSSVAL_TABLES = tuple(_crossval_spec(spec) for spec in METRIC_TABLES)


def crossval_per_run(per_scan: Mapping[tuple[str, str, str], PathLike]) -> pd.DataFrame:
    """One row per (fold, variant, seed) run: ``fold``, ``variant``, ``seed``, ``n_scans`` and the
    mean over the run's test scans of every table column."""
    columns = tables.metric_columns(METRIC_TABLES)
    frames = []
    for (fold, variant, seed), path in per_scan.items():
        row = collect.per_seed_means({(variant, seed): path}, columns)
        row.insert(0, "fold", str(fold))
        frames.append(row)
    if not frames:
        raise ValueError("no cross-validation runs to summarise")
    return pd.concat(frames, ignore_index=True)


def crossval_tables(
    per_scan: Mapping[tuple[str, str, str], PathLike],
    outputs: Mapping[str, Mapping[str, PathLike]],
    runs_csv: PathLike,
    display: Display | None = None,
) -> dict[str, pd.DataFrame]:
    """Write the cross-validation tables (``outputs``: ``{table name: {format: path}}``) and the
    per-run CSV; return ``{table name: summary frame}``."""
    runs = crossval_per_run(per_scan)
    # a (fold, seed) pair is one "seed" of summarise_over_seeds: mean and SD over all of a variant's runs
    as_seeds = runs.assign(seed=runs["fold"] + "/seed" + runs["seed"])
    written = {}
    for spec in CROSSVAL_TABLES:
        summary = tables.summarise_over_seeds(as_seeds, spec.columns, display)
        tables.write_table(summary, spec, outputs[spec.name], display)
        written[spec.name] = summary
    order = {v: i for i, v in enumerate(ordered_variants(runs["variant"], display))}
    runs = runs.assign(_row=runs["variant"].map(order)).sort_values(["_row", "fold", "seed"], kind="stable")
    runs = runs.drop(columns="_row")
    with atomic_path(runs_csv) as tmp:
        runs.to_csv(tmp, index=False)
    return written
