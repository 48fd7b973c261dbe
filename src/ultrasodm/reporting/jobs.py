"""One function per report rule (rules/report.smk): read the run files, build, write the outputs.

Run files arrive as ``{(variant, seed): path}`` (``collect.run_paths`` pairs Snakemake's expanded
input lists with their wildcards).
"""

from __future__ import annotations

import dataclasses
import json
import os
from pathlib import Path
from typing import Mapping, Sequence

import pandas as pd

from ultrasodm.core.errors import ConfigError
from ultrasodm.core.utils import atomic_path
from ultrasodm.reporting import collect, tables
from ultrasodm.reporting.tables import METRIC_TABLES, TableSpec
from ultrasodm.reporting.targets import uncertainty_targets
from ultrasodm.reporting.variants import Display

PathLike = str | os.PathLike
TABLE_FORMATS = ("csv", "md", "tex", "html")


def table_outputs(output: Mapping[str, PathLike], specs: Sequence[TableSpec]) -> dict[str, dict[str, str]]:
    """``{"table1_csv": p, ...}`` (a rule's named outputs) -> ``{"table1": {"csv": p, ...}, ...}``."""
    out: dict[str, dict[str, str]] = {}
    for spec in specs:
        for fmt in TABLE_FORMATS:
            name = f"{spec.name}_{fmt}"
            if name in output:
                out.setdefault(spec.name, {})[fmt] = str(output[name])
        if spec.name not in out:
            raise ValueError(f"no output for table {spec.name} (expected e.g. {spec.name}_csv)")
    return out


def make_metric_tables(
    per_scan: Mapping[tuple[str, str], PathLike],
    outputs: Mapping[str, Mapping[str, PathLike]],
    display: Display | None = None,
) -> dict:
    """Table 1, Table 2 and the TUS-REC table from the per-scan test metrics of every run.
    ``outputs``: ``{table name: {format: path}}``. Returns ``{table name: summary frame}``."""
    per_seed = collect.per_seed_means(per_scan, tables.metric_columns(METRIC_TABLES))
    written = {}
    for spec in METRIC_TABLES:
        summary = tables.summarise_over_seeds(per_seed, spec.columns, display)
        tables.write_table(summary, spec, outputs[spec.name], display)
        written[spec.name] = summary
    return written


def plot_ablation(
    per_scan: Mapping[tuple[str, str], PathLike],
    metrics: Sequence[str],
    outputs: Sequence[PathLike],
    display: Display | None = None,
) -> None:
    """Bars of ``metrics`` (keys of the metric tables' columns) per variant, seeds as dots."""
    # here, not at the top: it loads matplotlib and scikit-learn, which importing this module does not
    from ultrasodm.reporting.figures import ablation_figure, save_figure

    known = {c.key: c for c in tables.metric_columns(METRIC_TABLES)}
    unknown = [m for m in metrics if m not in known]
    if unknown:
        raise ConfigError(f"report.ablation_metrics: unknown metric(s) {unknown} (known: {sorted(known)})")
    columns = [known[m] for m in metrics]
    per_seed = collect.per_seed_means(per_scan, columns)
    save_figure(ablation_figure(per_seed, columns, display), outputs)


def plot_training_curves(
    stats: Mapping[tuple[str, str], PathLike], outputs: Sequence[PathLike], display: Display | None = None
) -> None:
    """Training / validation loss per epoch of every network variant and seed."""
    # here, not at the top: it loads matplotlib and scikit-learn, which importing this module does not
    from ultrasodm.reporting.figures import save_figure, training_curves_figure

    save_figure(training_curves_figure(collect.training_histories(stats), display), outputs)


def plot_trajectories(
    cache: PathLike,
    predictions: Mapping[str, PathLike],
    outputs: Sequence[PathLike],
    *,
    n_scans: int = 3,
    scans: Sequence[str] | None = None,
    equal_axes: bool = False,
    display: Display | None = None,
) -> None:
    """3-D frame-centre trajectories, ground truth against each method in ``predictions``
    (``{variant: prediction file of the test split}``, in display order)."""
    # here, not at the top: it loads matplotlib and scikit-learn, which importing this module does not
    from ultrasodm.reporting.figures import save_figure

    # here, not at the top: it loads matplotlib and OpenCV, which importing this module does not
    from ultrasodm.reporting.trajectories import load_trajectories, trajectory_figure

    data = load_trajectories(cache, predictions, scans, n_scans)
    save_figure(trajectory_figure(data, list(predictions), display, equal_axes=equal_axes), outputs)


def make_hitl_table(
    reports: Mapping[tuple[str, str], PathLike],
    outputs: Mapping[str, PathLike],
    prompts: Mapping[tuple[str, str], PathLike] | None = None,
    reacquisition: Mapping[tuple[str, str], PathLike] | None = None,
    display: Display | None = None,
):
    """The HITL table (``tables.HITL_TABLE``) from the HITL stage's per-run outputs; ``outputs``:
    ``{format: path}``. The prompt columns are left out without ``prompts``, the drift columns
    without ``reacquisition`` (real data: no simulator to inject events or re-render frames), the
    random-control column when no run has that control."""
    per_seed = collect.hitl_per_seed(reports, prompts, reacquisition)
    drop = set()
    if not prompts:
        drop |= {"prompt_accuracy", "false_prompt_rate"}
    if not reacquisition:
        drop |= {"FD_before", "FD_after", "FD_control"}
    elif per_seed["FD_control"].isna().all():
        drop.add("FD_control")
    spec = dataclasses.replace(
        tables.HITL_TABLE, columns=tuple(c for c in tables.HITL_TABLE.columns if c.key not in drop)
    )
    summary = tables.summarise_over_seeds(per_seed, spec.columns, display)
    tables.write_table(summary, spec, outputs, display)
    return summary


def plot_safety_loop(
    model: PathLike,
    files,
    frames_csv: PathLike,
    thresholds: PathLike,
    outputs: Sequence[PathLike],
    *,
    window: int,
    ig_steps: int,
    k: int,
    seed: int,
    scan: str | None = None,
    n_examples: int = 3,
) -> dict:
    """The HITL safety loop on one test scan (``ultrasodm.reporting.safety_loop``)."""
    # here, not at the top: it loads torch, matplotlib, scikit-learn and OpenCV, which importing this module does not
    from ultrasodm.reporting.safety_loop import plot_safety_loop as _plot

    return _plot(
        model,
        files,
        frames_csv,
        thresholds,
        outputs,
        window=window,
        ig_steps=ig_steps,
        k=k,
        seed=seed,
        scan=scan,
        n_examples=n_examples,
    )


def uncertainty_targets_job(
    targets: Mapping[str, float],
    estimators: Sequence[PathLike],
    reports: Sequence[PathLike],
    prompts: Sequence[PathLike] | None,
    reacquisition: Sequence[PathLike] | None,
    table_out: PathLike,
):
    """Step ``uncertainty_targets`` of rule ``make_hitl_table`` (``ultrasodm.reporting.targets``)."""

    def load(paths):
        return [json.loads(Path(p).read_text()) for p in paths]

    table = uncertainty_targets(
        targets,
        load(estimators),
        load(reports),
        load(prompts) if prompts is not None else None,
        [pd.read_csv(p, dtype={"key": str}) for p in reacquisition] if reacquisition is not None else None,
    )
    with atomic_path(table_out) as tmp:
        table.to_csv(tmp, index=False)
    return table
