"""Per-frame uncertainty estimators compared on the same frames, and the choice of the gate's one.

Every estimator gives each local transform T_{t-1<-t} of a scan a score sigma_t^2 (frame 0: 0);
all are variances of the 6-DoF parameters summed over the DoF (rad^2 + mm^2, unscaled, as the
paper's MC-dropout sigma^2). For the predictions of training seed s of a variant:

- ``mc_dropout`` (the paper): the variance over K dropout passes of seed s's network
  (``ultrasodm.uncertainty.mc_dropout``);
- ``ensemble``: the variance over the S trained seeds of their predictions of the same pair,
  1/S sum_s || mu_s - mean_s mu_s ||^2 (the paper's estimator with seeds in place of dropout
  masks; denominator S as its K); the same score for every seed's frames;
- ``heteroscedastic``: seed s's predicted (aleatoric) variance (``uncertainty.heteroscedastic``);
  only for a variant with ``heteroscedastic: true``;
- ``combined``: the deep-ensemble total variance, law of total variance over the seeds:
  aleatoric (mean over seeds of the predicted variance) + epistemic (the ensemble's variance);
- ``error_model``: not a variance but the predicted local error (mm) of seed s's frame, from a
  regressor fitted on the validation predictions (``ultrasodm.uncertainty.error_model``: the
  network's MC-dropout sigma^2, its predicted motion, the frame diagnostics); validation frames
  get out-of-fold scores over subject folds; label-free;
- ``acquisition``: not a variance but the probability of an acquisition failure of the frame from a
  classifier of the frame diagnostics fitted on the training split (``ultrasodm.uncertainty.acquisition``,
  which computes it; only on data with simulator events); the same score for every seed's frames.

The frames and the error are the same for every estimator: frame t of seed s's prediction with
its per-frame error (``calibration.local_point_error`` of seed s's MC-dropout mean), so the
comparison is of scores only. Each estimator is scored (``estimator_metrics``) by

- ``auroc_worst``: AUROC of the score for the frames whose error exceeds the ``worst_quantile``
  (0.9: the worst decile) of the split's errors: does the score rank the bad frames first?
- ``spearman``: rank correlation of score and error;
- with the frames' event codes: ``auroc_event``, the AUROC for the frames with an injected event, and
  ``auroc_flag``, the AUROC for the frames the gate should flag: worst decile OR an event (what the
  gate is for: the prompts answer the events, the reacquisition the large errors); on data without
  events it equals ``auroc_worst``;
- a reliability table (equal-count bins of the score: mean score, mean error, SE).

``choose_estimator`` picks, on the VALIDATION split, the estimator with the highest mean over
seeds of the configured criterion among the label-free ones (``LABEL_FREE``: every estimator but
the acquisition classifier, which reads simulator labels); its scores feed the gate. This module is pure numpy.
"""

from __future__ import annotations

import math
from typing import Mapping, Sequence

import numpy as np
from scipy.stats import spearmanr
from sklearn.metrics import roc_auc_score

from ultrasodm.uncertainty.calibration import reliability_table

ESTIMATORS = ("mc_dropout", "ensemble", "heteroscedastic", "combined", "error_model", "acquisition")
# The estimators computed from the network's predictions (scan_scores); the others come from elsewhere.
MODEL_ESTIMATORS = ESTIMATORS[:4]
# Those that read only what a real scan has (no simulator labels): the gate's candidates.
LABEL_FREE = ESTIMATORS[:5]
PAPER_ESTIMATOR = "mc_dropout"
ACQUISITION = "acquisition"  # reads simulator labels: never the gate's estimator; names the prompts' causes
CRITERIA = ("auroc_worst", "spearman", "auroc_flag")
LABELS = {
    "mc_dropout": "MC dropout (paper)",
    "ensemble": "seed ensemble",
    "heteroscedastic": "heteroscedastic head",
    "combined": "ensemble + heteroscedastic",
    "error_model": "learned error model",
    "acquisition": "acquisition-failure classifier",
}
# What each estimator's score is (figure axes, matplotlib mathtext), and its symbol in short labels:
# the acquisition score is a probability, not a variance, so no figure may call it sigma^2.
QUANTITIES = {
    "mc_dropout": r"MC-dropout variance $\sigma_t^2$",
    "ensemble": r"seed-ensemble variance $\sigma_t^2$",
    "heteroscedastic": r"predicted variance $\sigma_{a,t}^2$",
    "combined": r"total variance $\sigma_{a,t}^2 + \sigma_{e,t}^2$",
    "error_model": r"predicted error $\hat e_t$ (mm)",
    "acquisition": r"acquisition-failure probability $p_t$",
}
SYMBOLS = {
    "mc_dropout": r"$\sigma^2$",
    "ensemble": r"$\sigma^2$",
    "heteroscedastic": r"$\sigma_a^2$",
    "combined": r"$\sigma_a^2+\sigma_e^2$",
    "error_model": r"$\hat e$",
    "acquisition": r"$p$",
}


def score_quantity(name: str) -> str:
    """Axis label of an estimator's score (an unknown name: "score of <name>")."""
    return QUANTITIES.get(name, f"score of {name}")


def score_symbol(name: str) -> str:
    """Short symbol of an estimator's score in figure text."""
    return SYMBOLS.get(name, "score")


def seed_variance(params: np.ndarray) -> np.ndarray:
    """(S, n, 6) predictions of the same n pairs by S seeds -> (n,) 1/S sum_s ||p_s - mean||^2."""
    p = np.asarray(params, dtype=np.float64)
    if p.ndim != 3 or p.shape[-1] != 6:
        raise ValueError(f"need (seeds, pairs, 6) predictions, got {p.shape}")
    return ((p - p.mean(0)) ** 2).sum(-1).mean(0)


def available_estimators(
    candidates: Sequence[str], n_seeds: int, heteroscedastic: bool, acquisition: bool = False, diagnostics: bool = False
) -> list[str]:
    """The candidates a variant can give: ensemble / combined need >= 2 seeds, heteroscedastic /
    combined a heteroscedastic head, acquisition data with events (``acquisition``), the error
    model the frame diagnostics (``diagnostics``: the splits' flow)."""
    out = []
    for name in candidates:
        if name not in ESTIMATORS:
            raise ValueError(f"unknown estimator {name!r} (known: {', '.join(ESTIMATORS)})")
        if name in ("ensemble", "combined") and n_seeds < 2:
            continue
        if name in ("heteroscedastic", "combined") and not heteroscedastic:
            continue
        if name == "acquisition" and not acquisition:
            continue
        if name == "error_model" and not diagnostics:
            continue
        out.append(name)
    return out


def scan_scores(runs: Sequence[Mapping[str, Mapping[str, np.ndarray]]], index: int, estimators: Sequence[str]):
    """Scores of every estimator for the frames of seed ``runs[index]``.

    ``runs``: one dict per seed, ``{key: {"sigma2" (N,), "local_params_pred" (N-1, 6)[, "aleatoric" (N,)]}}``
    (``ultrasodm.predict.mc.read_uncertainty_predictions``), all over the same scans.
    Returns ``{estimator: {key: (N,) score, frame 0 = 0}}``.
    """
    own = runs[index]
    for i, r in enumerate(runs):
        if set(r) != set(own):
            raise ValueError(f"seed {i} predicts other scans than seed {index}")
    unknown = [e for e in estimators if e not in MODEL_ESTIMATORS]
    if unknown:
        raise ValueError(f"not computed from the predictions: {', '.join(unknown)}")
    out: dict[str, dict[str, np.ndarray]] = {name: {} for name in estimators}
    for key, p in own.items():
        n = len(p["sigma2"])
        need_seeds = any(e in ("ensemble", "combined") for e in estimators)
        if need_seeds:
            stack = np.stack([np.asarray(r[key]["local_params_pred"], dtype=np.float64) for r in runs])
            if stack.shape[1] != n - 1:
                raise ValueError(f"scan {key}: {stack.shape[1]} predicted pairs for {n} frames")
            epistemic = np.concatenate([[0.0], seed_variance(stack)])
        for name in estimators:
            if name == "mc_dropout":
                s = np.asarray(p["sigma2"], dtype=np.float64)
            elif name == "ensemble":
                s = epistemic
            elif name == "heteroscedastic":
                s = _aleatoric(p, key)
            else:  # combined
                s = np.mean([_aleatoric(r[key], key) for r in runs], axis=0) + epistemic
            out[name][key] = s
    return out


def _aleatoric(p: Mapping[str, np.ndarray], key: str) -> np.ndarray:
    if "aleatoric" not in p:
        raise ValueError(f"scan {key}: no aleatoric variance (not a heteroscedastic variant's prediction)")
    return np.asarray(p["aleatoric"], dtype=np.float64)


def auroc_worst(score, error, quantile: float = 0.9) -> float | None:
    """AUROC of ``score`` for the frames with error above the ``quantile`` of ``error`` (None when
    one class is empty: an undefined AUROC is not reported as 0.5)."""
    s = np.asarray(score, dtype=np.float64).ravel()
    e = np.asarray(error, dtype=np.float64).ravel()
    positive = e > np.quantile(e, quantile)
    if positive.all() or not positive.any():
        return None
    return float(roc_auc_score(positive.astype(int), s))


def auroc_of(score, positive) -> float | None:
    """AUROC of ``score`` for the ``positive`` frames (None when one class is empty)."""
    positive = np.asarray(positive, dtype=bool).ravel()
    if positive.all() or not positive.any():
        return None
    return float(roc_auc_score(positive.astype(int), np.asarray(score, dtype=np.float64).ravel()))


def estimator_metrics(score, error, quantile: float = 0.9, n_bins: int = 10, events=None) -> dict:
    """``auroc_worst``, ``spearman``, the worst-frame error threshold and the reliability table; with
    ``events`` (codes per frame, 0 = none, < 0 = unknown) ``auroc_event`` and ``auroc_flag``."""
    s = np.asarray(score, dtype=np.float64).ravel()
    e = np.asarray(error, dtype=np.float64).ravel()
    if s.shape != e.shape or s.size < 2:
        raise ValueError(f"need matching score/error arrays with >= 2 frames, got {s.shape} and {e.shape}")
    if not (np.isfinite(s).all() and np.isfinite(e).all()):
        raise ValueError("scores and errors must be finite")
    rho = spearmanr(s, e).statistic if np.ptp(s) > 0 and np.ptp(e) > 0 else float("nan")
    out = {
        "n_frames": int(s.size),
        "worst_error_mm": float(np.quantile(e, quantile)),
        "auroc_worst": auroc_worst(s, e, quantile),
        "spearman": None if math.isnan(rho) else float(rho),
        "reliability": reliability_table(s, e, n_bins),
    }
    event = np.zeros(s.shape, dtype=bool)
    if events is not None:
        ev = np.asarray(events).ravel()
        if ev.shape != s.shape:
            raise ValueError(f"{ev.shape} event codes for {s.shape} scores")
        event = ev > 0
        out["auroc_event"] = auroc_of(s, event)
    out["auroc_flag"] = auroc_of(s, (e > np.quantile(e, quantile)) | event)
    return out


def mean_criterion(per_seed: Sequence[Mapping], criterion: str) -> float | None:
    """Mean over seeds of one metric, None where no seed has it."""
    vals = [m[criterion] for m in per_seed if m.get(criterion) is not None]
    return float(np.mean(vals)) if vals else None


def choose_estimator(val_metrics: Mapping[str, Sequence[Mapping]], criterion: str) -> str:
    """The estimator with the highest mean validation ``criterion`` (ties and undefined values: the
    earlier estimator in ``val_metrics``' order, the paper's first)."""
    if criterion not in CRITERIA:
        raise ValueError(f"unknown criterion {criterion!r} (known: {', '.join(CRITERIA)})")
    if not val_metrics:
        raise ValueError("no estimator to choose from")
    best, best_value = None, -math.inf
    for name, per_seed in val_metrics.items():
        v = mean_criterion(per_seed, criterion)
        if v is not None and v > best_value:
            best, best_value = name, v
    return best if best is not None else next(iter(val_metrics))
