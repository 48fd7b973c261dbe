"""Figures of the HITL layer (matplotlib, Agg): reliability plot, prompt confusion matrix, saliency
examples, drift before / after reacquisition. Each function takes plain data and returns a Figure;
``save_figure`` writes it atomically (PNG, and PDF when asked)."""

from __future__ import annotations

import os
import textwrap
from pathlib import Path
from typing import Mapping, Sequence

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from ultrasodm.core.utils import atomic_path  # noqa: E402
from ultrasodm.uncertainty.estimators import LABELS, PAPER_ESTIMATOR, score_quantity  # noqa: E402

LEVEL_COLOURS = {"safe": "#2ca02c", "caution": "#ff7f0e", "critical": "#d62728"}


def save_figure(fig, *paths: str | os.PathLike | None, dpi: int = 150) -> None:
    """Write ``fig`` to each path (format from its suffix; None is skipped) via a temporary file,
    then close it (also when a write fails)."""
    try:
        for path in paths:
            if path is None:
                continue
            path = Path(path)
            with atomic_path(path) as tmp:
                fig.savefig(tmp, dpi=dpi, bbox_inches="tight", format=path.suffix.lstrip(".").lower())
    finally:
        plt.close(fig)


def reliability_figure(runs: Mapping[str, Mapping], title: str = "", estimator: str = PAPER_ESTIMATOR):
    """One curve per run (e.g. seed): binned mean gate score vs mean per-frame error with SE bars;
    the run's tau1, tau2 (vertical) and acceptable / critical errors (horizontal, dashed).

    ``runs``: name -> test report of ``calibration.evaluate_thresholds``; ``estimator``: whose score
    the gate thresholds (the x axis says what it is).
    """
    fig, ax = plt.subplots(figsize=(5.2, 3.8))
    for i, (name, rep) in enumerate(runs.items()):
        colour = f"C{i}"
        rows = rep["reliability"]
        x = [r["sigma2_mean"] for r in rows]
        y = [r["error_mean_mm"] for r in rows]
        se = [r["error_se_mm"] for r in rows]
        auc = rep.get("auroc_unacceptable")
        label = f"{name} (AUROC {auc:.2f})" if auc is not None else name
        ax.errorbar(x, y, yerr=se, marker="o", ms=3, lw=1.2, capsize=2, color=colour, label=label)
        ax.axvline(rep["tau1"], color=colour, ls=":", lw=0.8)
        ax.axvline(rep["tau2"], color=colour, ls="-.", lw=0.8)
        if i == 0:
            ax.axhline(rep["acceptable_error_mm"], color="grey", ls="--", lw=0.8, label="acceptable error")
            ax.axhline(rep["critical_error_mm"], color="black", ls="--", lw=0.8, label="critical error")
    ax.set_xscale("log")
    ax.set_xlabel(rf"{score_quantity(estimator)} (bin mean; dotted $\tau_1$, dash-dot $\tau_2$)")
    ax.set_ylabel("per-frame local error (mm)")
    if title:
        ax.set_title(title, fontsize=10)
    ax.legend(fontsize=7, frameon=False)
    fig.tight_layout()
    return fig


def risk_coverage_figure(runs: Mapping[str, Mapping], estimator: str = PAPER_ESTIMATOR):
    """Selective prediction on the test split: keeping the share c of the frames the gate's score
    trusts most, the mean local error of those kept (one curve per run, from the test reports'
    ``risk_coverage``); the mean error of all frames (what a score that ranks at random keeps at
    every coverage) dashed, and each run's safe share (its gate's operating point) marked."""
    fig, ax = plt.subplots(figsize=(5.2, 3.8))
    for i, (name, rep) in enumerate(runs.items()):
        rows = rep["risk_coverage"]
        c = [r["coverage"] for r in rows]
        risk = [r["risk_mm"] for r in rows]
        ax.plot(c, risk, color=f"C{i}", lw=1.3, label=name)
        ax.axhline(risk[-1], color=f"C{i}", ls="--", lw=0.7)
        safe = rep["shares"]["safe"]
        ratio = rep.get("selective_risk_ratio")
        if ratio is not None:
            ax.plot([safe], [ratio * risk[-1]], "o", color=f"C{i}", ms=4)
    ax.set_xlabel(f"coverage: share of frames kept (lowest {score_quantity(estimator)} first)")
    ax.set_ylabel("mean local error of the kept frames (mm)")
    ax.set_title("Risk-coverage on the test split (dashed: all frames; dot: the gate's safe frames)", fontsize=9)
    ax.legend(fontsize=7, frameon=False)
    fig.tight_layout()
    return fig


def estimator_reliability_figure(
    comparisons: Mapping[str, Mapping], calibrations: Mapping[str, Sequence[Mapping]] = {}
):
    """Reliability diagrams of every estimator on the test split: one row per variant, one panel per
    estimator, one curve per seed (binned mean score vs mean per-frame error, SE bars). The panel
    of the estimator that feeds the gate is framed and titled "gate", with each seed's calibrated
    tau1 (dotted) and tau2 (dash-dot).

    ``comparisons``: variant -> ``estimators.json`` (``ultrasodm.hitl.compare``);
    ``calibrations``: variant -> that variant's test reports (``calibrate_uncertainty``).
    """
    n_cols = max(len(c["estimators"]) for c in comparisons.values())
    fig, axes = plt.subplots(len(comparisons), n_cols, figsize=(3.3 * n_cols, 2.9 * len(comparisons)), squeeze=False)
    for row, (variant, comp) in zip(axes, comparisons.items()):
        summary = {(r["split"], r["estimator"]): r for r in comp["summary"]}
        for ax, name in zip(row, comp["estimators"]):
            for i, m in enumerate(comp["splits"]["test"][name]):
                rel = m["reliability"]
                ax.errorbar(
                    [r["sigma2_mean"] for r in rel],
                    [r["error_mean_mm"] for r in rel],
                    yerr=[r["error_se_mm"] for r in rel],
                    marker="o",
                    ms=2.5,
                    lw=1.0,
                    capsize=1.5,
                    color=f"C{i}",
                    label=f"seed {m['seed']}",
                )
            chosen = name == comp["chosen"]
            if chosen:
                for i, rep in enumerate(calibrations.get(variant, [])):
                    ax.axvline(rep["tau1"], color=f"C{i}", ls=":", lw=0.8)
                    ax.axvline(rep["tau2"], color=f"C{i}", ls="-.", lw=0.8)
                for spine in ax.spines.values():
                    spine.set_linewidth(2.0)
            test, val = summary.get(("test", name), {}), summary.get(("val", name), {})
            auc = test.get("auroc_worst_mean")
            vauc = val.get("auroc_worst_mean")
            ax.set_title(
                f"{variant}: {LABELS.get(name, name)}{'  [gate]' if chosen else ''}\n"
                f"AUROC for the worst {1 - comp['worst_quantile']:.0%}: test {_fmt(auc)}, val {_fmt(vauc)}",
                fontsize=7,
            )
            if all(r["sigma2_mean"] > 0 for m in comp["splits"]["test"][name] for r in m["reliability"]):
                ax.set_xscale("log")
            ax.set_xlabel(f"{score_quantity(name)} (bin mean)", fontsize=7)
            ax.set_ylabel("per-frame error (mm)", fontsize=7)
            ax.tick_params(which="both", labelsize=6)
            ax.legend(fontsize=6, frameon=False)
        for ax in row[len(comp["estimators"]) :]:
            ax.set_visible(False)
    fig.suptitle("Reliability of each uncertainty estimator on the test split (framed: feeds the gate)", fontsize=9)
    fig.tight_layout()
    return fig


def _fmt(v) -> str:
    return "n/a" if v is None else f"{v:.2f}"


def confusion_figure(panels: Sequence[tuple[str, np.ndarray]], rows: Sequence[str], cols: Sequence[str]):
    """Row-normalised confusion matrices (injected event x prompt issued), counts in the cells;
    one panel per (title, counts) pair."""
    fig, axes = plt.subplots(1, len(panels), figsize=(6.0 * len(panels), 4.4), squeeze=False)
    for ax, (title, mat) in zip(axes[0], panels):
        mat = np.asarray(mat, dtype=float)
        share = mat / np.maximum(mat.sum(1, keepdims=True), 1)
        im = ax.imshow(share, cmap="Blues", vmin=0, vmax=1)
        for i in range(mat.shape[0]):
            for j in range(mat.shape[1]):
                ax.text(
                    j,
                    i,
                    f"{int(mat[i, j])}",
                    ha="center",
                    va="center",
                    fontsize=7,
                    color="white" if share[i, j] > 0.6 else "black",
                )
        ax.set_xticks(range(len(cols)), cols, fontsize=7, rotation=35, ha="right", rotation_mode="anchor")
        ax.set_yticks(range(len(rows)), rows, fontsize=8)
        ax.set_xlabel("prompt issued")
        ax.set_ylabel("injected event")
        ax.set_title(textwrap.fill(title, 64), fontsize=9)  # long titles side by side would overlap
        fig.colorbar(im, ax=ax, fraction=0.04, label="share of the event's frames")
    fig.tight_layout()
    return fig


# The heatmap is the gradient of MC-dropout sigma^2 of the pose regressor (ultrasodm.hitl.saliency),
# whichever estimator gates: its title says so.
HEATMAP_TITLE = r"MC-dropout heatmap ($\partial\sigma^2$ of the pose regressor)"


def heatmap_note(estimator: str) -> str | None:
    """What a figure with saliency maps must say when another estimator than MC dropout gates."""
    if estimator == PAPER_ESTIMATOR:
        return None
    return (
        "Saliency and heatmap explain the pose regressor (its MC-dropout $\\sigma^2$), not the gate's score "
        f"({LABELS.get(estimator, estimator)}: {score_quantity(estimator)})"
    )


def saliency_figure(examples: Sequence[Mapping], estimator: str = PAPER_ESTIMATOR):
    """One row per example: frame, pose-saliency overlay, uncertainty-heatmap overlay (the MC-dropout
    sigma^2 gradient; ``estimator``: the gate's, named in a note when it is not MC dropout).

    Each example: {"frame": (h, w), "saliency": (h, w) in [0, 1], "heatmap": (h, w) in [0, 1],
    "title": str}.
    """
    n = len(examples)
    fig, axes = plt.subplots(n, 3, figsize=(7.5, 2.3 * n), squeeze=False)
    for row, ex in zip(axes, examples):
        for ax in row:
            ax.imshow(ex["frame"], cmap="gray", vmin=0, vmax=255)
            ax.set_xticks([])
            ax.set_yticks([])
        row[1].imshow(ex["saliency"], cmap="inferno", alpha=0.55, vmin=0, vmax=1)
        row[2].imshow(ex["heatmap"], cmap="jet", alpha=0.45, vmin=0, vmax=1)
        row[0].set_ylabel(ex["title"], fontsize=7)
    axes[0, 0].set_title("frame", fontsize=9)
    axes[0, 1].set_title("pose saliency (IG)", fontsize=9)
    axes[0, 2].set_title(HEATMAP_TITLE, fontsize=8)
    fig.tight_layout()
    note = heatmap_note(estimator)
    if note:
        fig.suptitle(note, fontsize=7, y=1.0 + 0.02 / max(n, 1), va="bottom")
    return fig


def reacquisition_figure(summary: Sequence[Mapping], estimator: str | None = None):
    """Bars of mean FD and DE (mm, +- SD over scans) per condition (before, after gated
    reacquisition, random control, all events removed), with the reacquisition counts."""
    names = [s["condition"] for s in summary]
    fig, axes = plt.subplots(1, 2, figsize=(7.5, 3.2))
    for ax, metric in zip(axes, ("FD", "DE")):
        means = [s[f"{metric}_mean"] for s in summary]
        sds = [s[f"{metric}_sd"] for s in summary]
        bars = ax.bar(range(len(names)), means, yerr=sds, capsize=3, color=[f"C{i}" for i in range(len(names))])
        for b, s in zip(bars, summary):
            ax.text(
                b.get_x() + b.get_width() / 2,
                0,
                f"n={s['reacquired_frames']}",
                ha="center",
                va="bottom",
                fontsize=6,
                rotation=90,
            )
        ax.set_xticks(range(len(names)), [n.replace("_", "\n") for n in names], fontsize=7)
        ax.set_ylabel(f"{metric} (mm)")
    gate = f"; critical frames of the {estimator} gate" if estimator else ""
    fig.suptitle(f"Drift before / after closed-loop reacquisition (n = re-rendered frames{gate})", fontsize=9)
    fig.tight_layout()
    return fig
