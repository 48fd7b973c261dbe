"""Report figures built from the metric tables and the training logs (matplotlib, Agg backend).

- ``ablation_figure``: per variant, the mean over seeds of DE / FD / HD (configurable) as bars,
  every seed's value as a dot, so the seed spread is visible next to the differences;
- ``training_curves_figure``: training and validation loss per epoch, one colour per variant,
  the mean over seeds bold and each seed thin.

Each function takes plain data (frames from ``ultrasodm.reporting.collect``) and returns a Figure;
``save_figure`` writes it as PNG and PDF.
"""

from __future__ import annotations

import os
from typing import Sequence

import matplotlib

matplotlib.use("Agg")
import matplotlib.colors  # noqa: E402
import matplotlib.pyplot as plt  # noqa: E402
import matplotlib.ticker  # noqa: E402
import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402

from ultrasodm.hitl.figures import save_figure as write_figure  # noqa: E402
from ultrasodm.metrics.effects import higher_is_better  # noqa: E402
from ultrasodm.reporting.tables import Column, header_text  # noqa: E402
from ultrasodm.reporting.variants import Display, ordered_variants, role_colour, variant_label  # noqa: E402


def variant_styles(variants: Sequence[str], display: Display | None = None) -> dict[str, dict]:
    """Line colour and style per variant: solid in the entry's ``colour``; variants without one
    dashed in Dark2 colours (so they never look like one that has its own)."""
    extra = plt.get_cmap("Dark2")
    styles, k = {}, 0
    for v in ordered_variants(variants, display):
        colour = ((display or {}).get(v) or {}).get("colour")
        if colour:
            styles[v] = {"color": colour, "ls": "-"}
        else:
            styles[v] = {"color": matplotlib.colors.to_hex(extra(k % extra.N)), "ls": "--"}
            k += 1
    return styles


def save_figure(fig, paths: Sequence[str | os.PathLike], dpi: int = 150) -> None:
    """Write ``fig`` to every path (format from the suffix: .png, .pdf), atomically, then close it
    (``ultrasodm.hitl.figures.save_figure``, the one writer of every figure)."""
    write_figure(fig, *paths, dpi=dpi)


def ablation_figure(per_seed: pd.DataFrame, columns: Sequence[Column], display: Display | None = None, title: str = ""):
    """Horizontal bars (mean over seeds) per variant and metric, each seed a black dot.

    ``per_seed``: one row per (variant, seed) with the columns' keys (``collect.per_seed_means``).
    """
    variants = ordered_variants(per_seed["variant"], display)
    n_var = len(variants)
    fig, axes = plt.subplots(
        1, len(columns), figsize=(2.6 * len(columns) + 2.2, 0.34 * n_var + 1.3), sharey=True, squeeze=False
    )
    y = np.arange(n_var)
    for ax, col in zip(axes[0], columns):
        means, spreads = [], []
        for i, v in enumerate(variants):
            vals = per_seed.loc[per_seed["variant"] == v, col.key].to_numpy(dtype=np.float64)
            vals = vals[np.isfinite(vals)]
            means.append(vals.mean() if vals.size else np.nan)
            spreads.append(vals)
        ax.barh(y, means, height=0.65, color=[role_colour(v, display) for v in variants], alpha=0.85, zorder=2)
        # Seeds as dots, jittered deterministically so overlapping values stay visible.
        for i, vals in enumerate(spreads):
            if vals.size:
                jitter = np.linspace(-0.18, 0.18, vals.size) if vals.size > 1 else np.zeros(1)
                ax.scatter(vals, i + jitter, s=12, color="black", zorder=3, linewidths=0)
        finite = [m for m in means if np.isfinite(m)]
        if finite:
            best = min(finite) if col.better == "lower" else max(finite)
            ax.axvline(best, color="black", lw=0.6, ls=":", zorder=1)
        ax.set_xlabel(header_text(col), fontsize=9)
        ax.grid(axis="x", lw=0.4, alpha=0.5, zorder=0)
        ax.tick_params(labelsize=8)
        ax.set_xlim(left=0)
    axes[0, 0].set_yticks(y, [variant_label(v, display) for v in variants], fontsize=8)
    axes[0, 0].invert_yaxis()  # row order top to bottom
    n_seeds = per_seed.groupby("variant")["seed"].nunique().max()
    seeds = f"each of the {n_seeds} seeds" if n_seeds > 1 else "the one seed"
    fig.suptitle(title or f"Ablation: mean over seeds (bars) and {seeds} (dots)", fontsize=10)
    fig.tight_layout()
    return fig


def training_curves_figure(
    history: pd.DataFrame,
    display: Display | None = None,
    metrics: Sequence[tuple[str, str]] = (("train_total", "training loss"), ("val_total", "validation loss")),
):
    """Loss per epoch, one panel per (history column, title); one colour per variant.

    ``history``: long frame ``variant, seed, epoch, <columns>`` (``collect.training_histories``).
    The bold line is the mean over seeds at each epoch, thin lines are the seeds.
    """
    if history.empty:  # e.g. only the Linear row is configured: say so instead of failing the run
        fig, ax = plt.subplots(figsize=(6, 2))
        ax.axis("off")
        ax.text(
            0.5,
            0.5,
            "No training curves: no configured variant has a training loop\n"
            "(the Linear row is the training set's mean motion).",
            ha="center",
            va="center",
            fontsize=10,
        )
        return fig
    missing = [m for m, _ in metrics if m not in history]
    if missing:
        raise ValueError(f"training history has no column(s) {missing}; has {sorted(history.columns)}")
    variants = ordered_variants(history["variant"], display)
    styles = variant_styles(variants, display)
    fig, axes = plt.subplots(1, len(metrics), figsize=(4.4 * len(metrics) + 1.8, 3.6), squeeze=False)
    for ax, (metric, title) in zip(axes[0], metrics):
        for v in variants:
            runs = history[history["variant"] == v]
            for _, run in runs.groupby("seed"):
                run = run.sort_values("epoch")
                ax.plot(run["epoch"], run[metric], **styles[v], lw=0.7, alpha=0.35)
            mean = runs.groupby("epoch")[metric].mean()
            ax.plot(mean.index, mean.to_numpy(), **styles[v], lw=1.8, marker="o", ms=3, label=variant_label(v, display))
        values = history[metric].to_numpy(dtype=np.float64)
        if np.all(values[np.isfinite(values)] > 0):
            ax.set_yscale("log")
            # plain numbers, not 6 x 10^0, on the major and minor ticks of a log axis
            ax.yaxis.set_major_formatter(matplotlib.ticker.FormatStrFormatter("%g"))
            ax.yaxis.set_minor_formatter(matplotlib.ticker.FormatStrFormatter("%g"))
            ax.tick_params(axis="y", which="minor", labelsize=7)
        ax.set_title(title, fontsize=10)
        ax.set_xlabel("epoch")
        ax.set_ylabel(f"{metric} (log scale)" if ax.get_yscale() == "log" else metric)
        ax.grid(lw=0.4, alpha=0.5)
        ax.xaxis.get_major_locator().set_params(integer=True)
    handles, names = axes[0, 0].get_legend_handles_labels()
    fig.legend(handles, names, loc="center left", bbox_to_anchor=(1.0, 0.5), fontsize=8, frameon=False)
    n_seeds = history.groupby("variant")["seed"].nunique().max()
    fig.suptitle(
        f"Training curves (bold: mean over {n_seeds} seed{'s' if n_seeds > 1 else ''}; thin: each seed)", fontsize=10
    )
    fig.tight_layout()
    return fig


def forest_figure(
    effects: pd.DataFrame, metrics: Sequence[str], display: Display | None = None, confidence: float = 0.95
):
    """One panel per metric: each pair's delta (dot) and CI (bar), zero dashed; decided effects filled."""
    pairs = list(dict.fromkeys(zip(effects["variant"], effects["parent"], effects["kind"])))
    fig, axes = plt.subplots(
        1, len(metrics), figsize=(3.2 * len(metrics) + 2.5, 0.42 * len(pairs) + 1.4), sharey=True, squeeze=False
    )
    labels = [
        f"{variant_label(v, display)} vs {variant_label(p, display)}" + (" (contrast)" if k == "contrast" else "")
        for v, p, k in pairs
    ]
    y = np.arange(len(pairs))[::-1]
    for ax, metric in zip(axes[0], metrics):
        sub = effects[effects["metric"] == metric].set_index(["variant", "parent", "kind"])
        for yi, pair in zip(y, pairs):
            if pair not in sub.index:
                continue
            r = sub.loc[pair]
            colour = "#2ca02c" if r["better"] == "yes" else "#d62728" if r["better"] == "no" else "#7f7f7f"
            ax.plot([r["ci_low"], r["ci_high"]], [yi, yi], color=colour, lw=2)
            ax.plot([r["delta"]], [yi], "o", color=colour, mfc=colour if r["decided"] else "white")
        ax.axvline(0, color="k", ls="--", lw=0.8)
        better = "higher" if higher_is_better(metric) else "lower"
        ax.set_title(f"{metric} (row - parent; {better} is better)", fontsize=9)
        ax.grid(axis="x", alpha=0.3)
    axes[0][0].set_yticks(y, labels, fontsize=8)
    fig.suptitle(
        f"Ablation effects, {int(round(100 * confidence))} % subject-bootstrap CI "
        "(green: better, red: worse, grey: not decided)",
        fontsize=10,
    )
    fig.tight_layout()
    return fig


def drift_figure(curves: pd.DataFrame, display: Display | None = None):
    """Mean drift against the frame index per variant, the quartiles over scans and seeds shaded."""
    fig, ax = plt.subplots(figsize=(6.5, 4.0))
    for variant, sub in curves.groupby("variant", sort=False):
        colour = ((display or {}).get(variant) or {}).get("colour")
        (line,) = ax.plot(sub["frame"], sub["mean_mm"], color=colour, label=variant_label(variant, display))
        ax.fill_between(sub["frame"], sub["q25_mm"], sub["q75_mm"], color=line.get_color(), alpha=0.15)
    ax.set_xlabel("frame")
    ax.set_ylabel("drift d_i (mm, mean of the reference points)")
    ax.set_title("Drift along the test scans (mean; quartiles over scans and seeds)", fontsize=10)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    return fig
