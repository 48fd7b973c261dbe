"""The ablation's effects table and forest plot (rule ``ablation_effects``): every row with a
``parent`` against it, and the configured contrasts, on the per-scan test metrics of every seed.

    reports/tables/ablation_effects.csv / .md     one row per (pair, metric): delta, its CI, p
    reports/tables/ablation_summary.md            the steps' DE and GPE-score effects, and the
                                                  paper's relative improvements beside this run's
    reports/tables/ablation_power.csv             CI widths against the widths the test set is sized for
    reports/figures/ablation_effects.png / .pdf   forest plot: delta and CI per step, one panel a metric
                                                  (``reporting.figures.forest_figure``)

The statistics are ``ultrasodm.metrics.effects``'.
"""

from __future__ import annotations

import os
from typing import Any, Mapping, Sequence

import numpy as np
import pandas as pd

from ultrasodm.core.utils import atomic_path
from ultrasodm.metrics import read_per_scan_table
from ultrasodm.metrics.effects import effects_table, higher_is_better, power_check
from ultrasodm.metrics.evaluation import read_predictions
from ultrasodm.metrics.trajectory import drift_curve
from ultrasodm.reporting.collect import RunPaths
from ultrasodm.reporting.variants import Display, variant_label

PathLike = str | os.PathLike


def per_variant_tables(per_scan: RunPaths) -> dict[str, pd.DataFrame]:
    """``{variant: one table of every seed's test scans}`` with a ``seed`` column."""
    frames: dict[str, list[pd.DataFrame]] = {}
    for (variant, seed), path in per_scan.items():
        table = read_per_scan_table(path).assign(seed=int(seed))
        table["subject"] = table["subject"].astype(str)
        frames.setdefault(str(variant), []).append(table)
    return {v: pd.concat(f, ignore_index=True) for v, f in frames.items()}


def ablation_pairs(
    parents: Mapping[str, str], changes: Mapping[str, Sequence[str]], contrasts: Sequence[Sequence[str]]
) -> list[tuple[str, str, str, str]]:
    """``(variant, parent, kind, factor)``: each row with a parent (kind ``step``, factor: its declared
    changes), then each contrast ``[variant, reference]`` (kind ``contrast``)."""
    pairs = [(v, p, "step", ", ".join(changes.get(v) or [])) for v, p in parents.items()]
    pairs += [(str(v), str(r), "contrast", "all factors between them") for v, r in contrasts]
    return pairs


def _digits(metric: str) -> int:
    return 3 if higher_is_better(metric) or metric == "FDR" else 2


def effects_markdown(effects: pd.DataFrame, display: Display | None = None, confidence: float = 0.95) -> str:
    """One Markdown table: each pair and metric with delta [CI], relative change, p, the verdict."""
    pct = int(round(100 * confidence))
    lines = [
        f"| row | against | factor | metric | delta [{pct} % CI] | relative [{pct} % CI] | p (Wilcoxon) | better |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for r in effects.itertuples():
        d = _digits(r.metric)
        lines.append(
            f"| {variant_label(r.variant, display)} | {variant_label(r.parent, display)} | {r.factor} | {r.metric} | "
            f"{_interval(r._asdict(), d)} | "
            f"{100 * r.relative:+.1f} % [{100 * r.rel_ci_low:+.1f}, {100 * r.rel_ci_high:+.1f}] | "
            f"{r.p_value:.3g} | {r.better} |"
        )
    if len(effects):
        first = effects.iloc[0]
        lines += [
            "",
            f"Paired per test scan, seeds averaged, then a subject-cluster bootstrap over "
            f"{int(first.n_subjects)} subjects ({int(first.n_scans)} scans); n seeds per row: "
            + ", ".join(
                f"{variant_label(v, display)} {int(n)}"
                for v, n in effects.groupby("variant")["n_seeds"].first().items()
            )
            + '. "not decided": the CI covers 0. Errors: lower is better; scores: higher is better.',
        ]
    return "\n".join(lines) + "\n"


def _interval(row: Mapping[str, Any], digits: int) -> str:
    """``delta [ci_low, ci_high]`` of one effect row."""
    return f"{row['delta']:+.{digits}f} [{row['ci_low']:+.{digits}f}, {row['ci_high']:+.{digits}f}]"


def summary_markdown(
    effects: pd.DataFrame,
    paper: Mapping[str, Any] | None,
    display: Display | None = None,
    metrics: Sequence[str] = ("DE", "GPE_score"),
    confidence: float = 0.95,
) -> str:
    """The short version for the README: each step's effect on ``metrics`` (delta [CI], the
    verdict), then the paper's relative improvements (``paper``: {variant, reference, relative:
    {metric: %}}) beside this run's for the same pair, with their CIs."""
    pct = int(round(100 * confidence))
    steps = effects[effects["kind"] == "step"]
    shown = [m for m in metrics if m in set(effects["metric"])]
    head = "| step | factor | " + " | ".join(f"{m} [{pct} % CI]" for m in shown) + " |"
    lines = [head, "|---|---|" + "---|" * len(shown)]
    for (variant, parent), rows in steps.groupby(["variant", "parent"], sort=False):
        by_metric = rows.set_index("metric")
        cells = []
        for m in shown:
            r = by_metric.loc[m]
            verdict = {"yes": "better", "no": "worse"}.get(r["better"], "not decided")
            cells.append(f"{_interval(r, _digits(m))} {verdict}")
        label = f"{variant_label(variant, display)} vs {variant_label(parent, display)}"
        lines.append(f"| {label} | {rows['factor'].iloc[0]} | " + " | ".join(cells) + " |")
    if paper and paper.get("relative"):
        pair = effects[(effects["variant"] == paper["variant"]) & (effects["parent"] == paper["reference"])]
        if len(pair):
            by_metric = pair.set_index("metric")
            names = f"{variant_label(paper['variant'], display)} against {variant_label(paper['reference'], display)}"
            lines += ["", f"| {names} | the paper | this run [{pct} % CI] |", "|---|---|---|"]
            for m, claim in paper["relative"].items():
                if m in by_metric.index:
                    r = by_metric.loc[m]
                    ours = f"{100 * r['relative']:+.1f} % [{100 * r['rel_ci_low']:+.1f}, {100 * r['rel_ci_high']:+.1f}]"
                    lines.append(f"| {m} | {float(claim):+.1f} % | {ours} |")
    return "\n".join(lines) + "\n"


def ablation_effects(
    per_scan: RunPaths,
    parents: Mapping[str, str],
    changes: Mapping[str, Sequence[str]],
    settings: Mapping[str, Any],
    outputs: Mapping[str, PathLike],
    display: Display | None = None,
) -> pd.DataFrame:
    """Rule ``ablation_effects``: the effects of every step and contrast; writes ``outputs`` (csv,
    md, power, png, pdf). ``settings``: the config's ``ablation`` section."""
    from ultrasodm.reporting.figures import forest_figure, save_figure  # matplotlib: the figure jobs only

    tables = per_variant_tables(per_scan)
    pairs = ablation_pairs(parents, changes, settings.get("contrasts") or [])
    metrics = list(settings["metrics"])
    confidence = float(settings["confidence"])
    effects = effects_table(tables, pairs, metrics, int(settings["bootstrap"]), confidence, int(settings["seed"]))
    with atomic_path(outputs["csv"]) as tmp:
        effects.to_csv(tmp, index=False)
    with atomic_path(outputs["md"]) as tmp, open(tmp, "w") as f:
        f.write(effects_markdown(effects, display, confidence))
    with atomic_path(outputs["summary"]) as tmp, open(tmp, "w") as f:
        f.write(summary_markdown(effects, settings.get("paper"), display, confidence=confidence))
    with atomic_path(outputs["power"]) as tmp:
        power_check(effects, settings.get("max_ci_width") or {}).to_csv(tmp, index=False)
    save_figure(forest_figure(effects, metrics, display, confidence), [outputs["png"], outputs["pdf"]])
    return effects


def drift_curves(predictions: RunPaths, cache_path: PathLike, drift_points: str = "reference") -> pd.DataFrame:
    """Drift along the scan per variant: for every frame index, the mean (and the quartiles) over
    the test scans and seeds of d_i (``metrics.trajectory.drift_curve``); scans shorter than a
    frame index do not count there. Long format: variant, frame, mean_mm, q25_mm, q75_mm, n_curves."""
    from ultrasodm.data.preprocess import open_cache  # OpenCV: only this job reads a cache

    curves: dict[str, list[np.ndarray]] = {}
    with open_cache(cache_path) as cache:
        truth = {k: cache.read(k, ("global",))["global"] for k in cache.keys}
        S, size = cache.S_orig, cache.orig_size
    for (variant, _seed), path in predictions.items():
        predicted = read_predictions(path)
        for key, T_gt in truth.items():
            curves.setdefault(str(variant), []).append(drift_curve(T_gt, predicted[key], S, size, drift_points))
    rows = []
    for variant, found in curves.items():
        longest = max(len(c) for c in found)
        padded = np.full((len(found), longest), np.nan)
        for i, c in enumerate(found):
            padded[i, : len(c)] = c
        q25, mean, q75 = (
            np.nanpercentile(padded, 25, axis=0),
            np.nanmean(padded, axis=0),
            np.nanpercentile(padded, 75, axis=0),
        )
        count = np.isfinite(padded).sum(axis=0)
        rows += [
            {
                "variant": variant,
                "frame": t,
                "mean_mm": mean[t],
                "q25_mm": q25[t],
                "q75_mm": q75[t],
                "n_curves": int(count[t]),
            }
            for t in range(longest)
        ]
    return pd.DataFrame(rows)


def drift_curves_job(
    predictions: RunPaths,
    cache_path: PathLike,
    outputs: Mapping[str, PathLike],
    display: Display | None = None,
    drift_points: str = "reference",
) -> pd.DataFrame:
    """Rule ``plot_drift_curves``: the curves as CSV and figure."""
    from ultrasodm.reporting.figures import drift_figure, save_figure  # matplotlib: the figure jobs only

    curves = drift_curves(predictions, cache_path, drift_points)
    order = [v for v in (display or {}) if v in set(curves["variant"])]
    curves = curves.set_index("variant").loc[order or list(dict.fromkeys(curves["variant"]))].reset_index()
    with atomic_path(outputs["csv"]) as tmp:
        curves.to_csv(tmp, index=False)
    save_figure(drift_figure(curves, display), [outputs["png"], outputs["pdf"]])
    return curves
