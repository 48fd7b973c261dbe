"""The effect of one ablation factor, with its uncertainty: a row against its parent, paired scan by
scan on the same test scans and seeds.

For a row c with parent p and a metric m (per scan s of subject j, per training seed k):

    d_{s,k}  = m_c(s, k) - m_p(s, k)               paired: same scan, same seed (the seeds c trains)
    d_s      = mean_k d_{s,k}                      the seeds averaged first (seed noise shrinks)
    d_j      = mean_{s in j} d_s                   one value per subject: subjects are the
                                                   independent units (scans of a subject share an arm)
    delta    = mean_j d_j
    CI       = percentile interval of delta over B subject-cluster bootstrap resamples
    p        = two-sided Wilcoxon signed-rank test of the d_j against 0

``relative`` is mean_j m_c / mean_j m_p - 1 (the paper's "DE -12.1 %"), with its CI from the same
resamples. A difference is *decided* only where the CI excludes 0.

Pure numpy / pandas / scipy: no torch. Hand-written rather than ``scipy.stats.bootstrap`` because
the resampling unit is the subject (clusters of scans) and the same resamples give the absolute and
the relative interval.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Mapping, Sequence

import numpy as np
import pandas as pd
from scipy import stats

from ultrasodm.core.errors import DataError


def higher_is_better(metric: str) -> bool:
    """Scores (``GPE_score``, ``final_score``) grow with accuracy; every other metric is an error."""
    return metric.endswith("_score")


@dataclass(frozen=True)
class Effect:
    delta: float
    ci_low: float
    ci_high: float
    p_value: float
    relative: float
    rel_ci_low: float
    rel_ci_high: float
    parent_mean: float
    child_mean: float
    n_subjects: int
    n_scans: int
    n_seeds: int

    @property
    def decided(self) -> bool:
        """The CI excludes 0."""
        return self.ci_low > 0 or self.ci_high < 0


def subject_means(frame: pd.DataFrame, value: str) -> pd.Series:
    """Mean of ``value`` per subject, the scans of a subject averaged (index: subject)."""
    return frame.groupby("subject", sort=True)[value].mean()


def paired_scans(child: pd.DataFrame, parent: pd.DataFrame, metric: str, where: str = "") -> pd.DataFrame:
    """One row per test scan: ``subject``, ``key``, the two rows' metric averaged over the seeds they
    share (``child``, ``parent``) and ``diff`` = the mean over those seeds of the paired differences.
    ``child`` / ``parent``: per-scan tables with columns seed, key, subject and ``metric``. Every seed
    of the child must also be a seed of the parent, and both must score the same scans (DataError)."""
    for name, frame in (("child", child), ("parent", parent)):
        missing = {"seed", "key", "subject", metric} - set(frame.columns)
        if missing:
            raise DataError(f"{where}: the {name} table lacks columns {sorted(missing)}")
    seeds = sorted(child["seed"].unique())
    absent = sorted(set(seeds) - set(parent["seed"].unique()))
    if absent:
        raise DataError(f"{where}: seeds {absent} of the row are not seeds of its parent")
    cols = ["seed", "key", "subject", metric]
    merged = child[cols].merge(
        parent[parent["seed"].isin(seeds)][cols], on=["seed", "key"], suffixes=("_c", "_p"), how="outer", indicator=True
    )
    unpaired = merged[merged["_merge"] != "both"]
    if len(unpaired):
        raise DataError(
            f"{where}: {len(unpaired)} (seed, scan) rows are not in both tables, e.g. {unpaired.iloc[0]['key']}"
        )
    merged["diff"] = merged[f"{metric}_c"] - merged[f"{metric}_p"]
    per_scan = merged.groupby("key", sort=True).agg(
        subject=("subject_c", "first"),
        child=(f"{metric}_c", "mean"),
        parent=(f"{metric}_p", "mean"),
        diff=("diff", "mean"),
    )
    return per_scan.reset_index()


def cluster_bootstrap_indices(n_subjects: int, n_resamples: int, seed: int) -> np.ndarray:
    """(B, n) subject indices drawn with replacement: one row per bootstrap resample."""
    rng = np.random.default_rng(seed)
    return rng.integers(0, n_subjects, size=(int(n_resamples), int(n_subjects)))


def wilcoxon_p(values: np.ndarray) -> float:
    """Two-sided Wilcoxon signed-rank p of ``values`` against 0 (1.0 when every value is 0)."""
    values = np.asarray(values, dtype=np.float64)
    if not np.any(values != 0):
        return 1.0
    return float(stats.wilcoxon(values, zero_method="wilcox", alternative="two-sided").pvalue)


def paired_effect(
    per_scan: pd.DataFrame, n_seeds: int, n_resamples: int = 10000, confidence: float = 0.95, seed: int = 0
) -> Effect:
    """The effect of ``paired_scans``' table: subject means, their bootstrap CI and Wilcoxon p."""
    if per_scan.empty:
        raise DataError("no paired scans to estimate an effect from")
    diff = subject_means(per_scan, "diff").to_numpy()
    child = subject_means(per_scan, "child").to_numpy()
    parent = subject_means(per_scan, "parent").to_numpy()
    idx = cluster_bootstrap_indices(len(diff), n_resamples, seed)
    boot_delta = diff[idx].mean(axis=1)
    with np.errstate(divide="ignore", invalid="ignore"):
        boot_rel = child[idx].mean(axis=1) / parent[idx].mean(axis=1) - 1.0
    tail = 100 * (1 - confidence) / 2
    lo, hi = np.percentile(boot_delta, [tail, 100 - tail])
    rlo, rhi = np.nanpercentile(boot_rel, [tail, 100 - tail])
    return Effect(
        delta=float(diff.mean()),
        ci_low=float(lo),
        ci_high=float(hi),
        p_value=wilcoxon_p(diff),
        relative=float(child.mean() / parent.mean() - 1.0) if parent.mean() != 0 else float("nan"),
        rel_ci_low=float(rlo),
        rel_ci_high=float(rhi),
        parent_mean=float(parent.mean()),
        child_mean=float(child.mean()),
        n_subjects=int(len(diff)),
        n_scans=int(len(per_scan)),
        n_seeds=int(n_seeds),
    )


EFFECT_COLUMNS = (
    "variant",
    "parent",
    "kind",
    "factor",
    "metric",
    "delta",
    "ci_low",
    "ci_high",
    "p_value",
    "decided",
    "better",
    "relative",
    "rel_ci_low",
    "rel_ci_high",
    "parent_mean",
    "variant_mean",
    "n_subjects",
    "n_scans",
    "n_seeds",
)


def effects_table(
    per_scan: Mapping[str, pd.DataFrame],
    pairs: Sequence[tuple[str, str, str, str]],
    metrics: Sequence[str],
    n_resamples: int = 10000,
    confidence: float = 0.95,
    seed: int = 0,
) -> pd.DataFrame:
    """Every pair's effect on every metric, one row each (``EFFECT_COLUMNS``).

    ``per_scan``: ``{variant: per-scan test table of all its seeds}`` (columns seed, key, subject,
    metrics); ``pairs``: ``(variant, parent, kind, factor)``, kind ``step`` (a row against its
    parent) or ``contrast`` (any other pair, e.g. the full model against the baseline). ``better``
    says whether the row improves on its parent, decided or not: "yes", "no" or "not decided"."""
    rows = []
    for variant, parent, kind, factor in pairs:
        for metric in metrics:
            where = f"{variant} against {parent}, {metric}"
            table = paired_scans(per_scan[variant], per_scan[parent], metric, where)
            n_seeds = per_scan[variant]["seed"].nunique()
            # every pair and metric gets its own resamples, reproducible from (seed, its place)
            e = paired_effect(table, n_seeds, n_resamples, confidence, seed + len(rows))
            improves = (e.delta > 0) == higher_is_better(metric)
            rows.append(
                {
                    "variant": variant,
                    "parent": parent,
                    "kind": kind,
                    "factor": factor,
                    "metric": metric,
                    "delta": e.delta,
                    "ci_low": e.ci_low,
                    "ci_high": e.ci_high,
                    "p_value": e.p_value,
                    "decided": e.decided,
                    "better": ("yes" if improves else "no") if e.decided else "not decided",
                    "relative": e.relative,
                    "rel_ci_low": e.rel_ci_low,
                    "rel_ci_high": e.rel_ci_high,
                    "parent_mean": e.parent_mean,
                    "variant_mean": e.child_mean,
                    "n_subjects": e.n_subjects,
                    "n_scans": e.n_scans,
                    "n_seeds": e.n_seeds,
                }
            )
    return pd.DataFrame(rows, columns=list(EFFECT_COLUMNS))


def power_check(effects: pd.DataFrame, max_widths: Mapping[str, float]) -> pd.DataFrame:
    """Per buildup step and metric of ``max_widths``: the CI width against the width the test set is
    sized for (``met``: width <= target)."""
    steps = effects[(effects["kind"] == "step") & effects["metric"].isin(list(max_widths))].copy()
    steps["ci_width"] = steps["ci_high"] - steps["ci_low"]
    steps["target_width"] = steps["metric"].map(dict(max_widths)).astype(float)
    steps["met"] = steps["ci_width"] <= steps["target_width"]
    return steps[["variant", "parent", "metric", "ci_width", "target_width", "met"]].reset_index(drop=True)
