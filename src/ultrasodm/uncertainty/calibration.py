"""Calibration of the gate thresholds tau1, tau2 against per-frame pose error, and their evaluation.

Per-frame error (``local_point_error``): for frame t = 1..N-1, the mean over the four image corners
of || T^pred_{t-1<-t} p - T^gt_{t-1<-t} p || in millimetres, with p the corner in image mm of the
ORIGINAL image (S_orig). It is the error of exactly the quantity whose MC-dropout variance is
sigma_t^2, in the units clinicians think in.

Rule (``fit_thresholds``), on the validation split:
1. Error levels: an acceptable error e1 and a critical error e2 in mm, either configured directly
   (``acceptable_error_mm``, ``critical_error_mm``) or, when those are null, the given quantiles of
   the validation per-frame errors (the synthetic data's absolute error scale depends on the model).
2. The expected error given the uncertainty, E[error | sigma^2], is estimated by isotonic regression
   (scikit-learn ``IsotonicRegression``, increasing): the monotone reliability curve.
3. tau_j is the smallest validation sigma^2 at which that curve reaches e_j: the sigma^2 "above which
   the frame error starts to exceed" the level. If the curve never reaches e_j on validation, tau_j
   is set just above the largest validation sigma^2 (only frames more uncertain than any validation
   frame are flagged), and ``details`` says so.
Because the curve is monotone and e1 <= e2, tau1 <= tau2 always.

Alternative rule ``quantile`` (``calibration.rule: quantile``): tau1, tau2 are the configured
quantiles of the validation sigma^2 (an alert budget: e.g. the 20 % / 5 % most uncertain frames
are flagged), whatever their error; the error levels are still resolved and reported, so the test
AUROC says whether the flagged frames are the bad ones.

Alternative rule ``sensitivity`` (``calibration.rule: sensitivity``): tau_j is the largest sigma^2
at which the gate still flags at least ``target_sensitivity`` of the validation frames with error
above e_j (with n such frames, the ceil(target n)-th largest of their sigma^2): the gate is set to catch the bad frames
it should, at the price of the alarms that the score's ranking brings with it (tau2 >= tau1 enforced).

Alternative rule ``false_alarm`` (``calibration.rule: false_alarm``): an alarm budget on the frames
that should not be flagged. tau_j is the smallest score at which at most ``false_alarm_rates[j]`` of
the validation frames without an acquisition event (simulator code 0) are at or above it (caution:
the budget of prompts on event-free frames; critical: a smaller one); on data without event codes
every frame counts as event-free (the rule is then a score quantile). It suits a score that is not a
variance, such as the acquisition classifier's probability (``ultrasodm.uncertainty.acquisition``).

Evaluation (``evaluate_thresholds``), on the test split with the validation e1, e2, tau1, tau2:
AUROC of sigma^2 for detecting frames with error > e1 (and > e2), Spearman correlation of sigma^2
with the error, a reliability table (equal-count bins of sigma^2: mean sigma^2, mean error, SE) and
the share of frames that are safe / caution / critical, the selective risk (the mean error of the
frames called safe over that of all frames) and the risk-coverage curve (``risk_coverage``).
"""

from __future__ import annotations

import math

import numpy as np
from scipy.stats import spearmanr
from sklearn.isotonic import IsotonicRegression
from sklearn.metrics import roc_auc_score

from ultrasodm.core.geometry import image_points
from ultrasodm.uncertainty.gate import LEVEL_NAMES, Thresholds, gate_levels, level_shares


def local_point_error(local_pred, local_gt, S, image_size) -> np.ndarray:
    """(N-1, 4, 4) predicted and true T_{t-1<-t}, S (4, 4) pixel->mm of the original image,
    image_size (H, W) original -> (N-1,) mean corner distance in mm."""
    local_pred = np.asarray(local_pred, dtype=np.float64)
    local_gt = np.asarray(local_gt, dtype=np.float64)
    if local_pred.shape != local_gt.shape:
        raise ValueError(f"prediction {local_pred.shape} and ground truth {local_gt.shape} differ in shape")
    corners_mm = np.asarray(S, dtype=np.float64) @ image_points(image_size, "corners")  # (4, 4 points)
    diff = (local_pred - local_gt) @ corners_mm  # (N-1, 4, P)
    return np.linalg.norm(diff[..., :3, :], axis=-2).mean(-1)  # (N-1,)


def resolve_error_levels(error: np.ndarray, cfg: dict) -> tuple[float, float, str]:
    """(e1, e2, how) from the ``uncertainty.calibration`` config section and validation errors."""
    error = np.asarray(error, dtype=np.float64)
    e1, e2 = cfg.get("acceptable_error_mm"), cfg.get("critical_error_mm")
    how = []
    if e1 is None:
        e1 = float(np.quantile(error, cfg["acceptable_error_quantile"]))
        how.append(f"acceptable = validation error quantile {cfg['acceptable_error_quantile']}")
    else:
        how.append("acceptable = configured mm")
    if e2 is None:
        e2 = float(np.quantile(error, cfg["critical_error_quantile"]))
        how.append(f"critical = validation error quantile {cfg['critical_error_quantile']}")
    else:
        how.append("critical = configured mm")
    if e2 < e1:
        raise ValueError(f"critical error ({e2:.4g} mm) is below acceptable error ({e1:.4g} mm)")
    return float(e1), float(e2), "; ".join(how)


def expected_error_curve(sigma2: np.ndarray, error: np.ndarray) -> IsotonicRegression:
    """Monotone estimate of E[error | sigma^2] (isotonic regression, increasing)."""
    iso = IsotonicRegression(increasing=True, out_of_bounds="clip")
    iso.fit(np.asarray(sigma2, dtype=np.float64), np.asarray(error, dtype=np.float64))
    return iso


def _first_crossing(sorted_s: np.ndarray, fitted: np.ndarray, level: float) -> tuple[float, bool]:
    hit = np.flatnonzero(fitted >= level)
    if hit.size:
        return float(sorted_s[hit[0]]), True
    return float(np.nextafter(sorted_s[-1], math.inf)), False


def fit_thresholds(sigma2, error, acceptable_mm: float, critical_mm: float) -> Thresholds:
    """tau1, tau2 by the rule in the module docstring, from validation frames (sigma^2, error mm)."""
    s = np.asarray(sigma2, dtype=np.float64).ravel()
    e = np.asarray(error, dtype=np.float64).ravel()
    if s.shape != e.shape or s.size < 2:
        raise ValueError(f"need matching sigma2/error arrays with >= 2 frames, got {s.shape} and {e.shape}")
    if not (np.isfinite(s).all() and np.isfinite(e).all()):
        raise ValueError("sigma2 and error must be finite")
    if critical_mm < acceptable_mm:
        raise ValueError(f"critical error ({critical_mm}) is below acceptable error ({acceptable_mm})")
    order = np.argsort(s, kind="stable")
    s_sorted = s[order]
    fitted = expected_error_curve(s, e).predict(s_sorted)  # nondecreasing along s_sorted
    tau1, hit1 = _first_crossing(s_sorted, fitted, acceptable_mm)
    tau2, hit2 = _first_crossing(s_sorted, fitted, critical_mm)
    details = {
        "rule": "isotonic E[error|sigma2] first reaches the error level (ultrasodm.uncertainty.calibration)",
        "acceptable_error_mm": float(acceptable_mm),
        "critical_error_mm": float(critical_mm),
        "tau1_reached_on_validation": hit1,
        "tau2_reached_on_validation": hit2,
        "n_frames": int(s.size),
        "sigma2_range": [float(s_sorted[0]), float(s_sorted[-1])],
    }
    return Thresholds(tau1=tau1, tau2=max(tau2, tau1), details=details)


def quantile_thresholds(sigma2, q1: float, q2: float, acceptable_mm: float, critical_mm: float) -> Thresholds:
    """tau1, tau2 = the q1, q2 quantiles of the validation sigma^2 (rule ``quantile``)."""
    s = np.asarray(sigma2, dtype=np.float64).ravel()
    if not 0 < q1 <= q2 < 1:
        raise ValueError(f"need 0 < q1 <= q2 < 1, got {q1}, {q2}")
    tau1, tau2 = (float(v) for v in np.quantile(s, [q1, q2]))
    details = {
        "rule": f"quantiles {q1}, {q2} of validation sigma2 (ultrasodm.uncertainty.calibration)",
        "acceptable_error_mm": float(acceptable_mm),
        "critical_error_mm": float(critical_mm),
        "n_frames": int(s.size),
        "sigma2_range": [float(s.min()), float(s.max())],
    }
    return Thresholds(tau1=tau1, tau2=tau2, details=details)


def sensitivity_thresholds(sigma2, error, acceptable_mm: float, critical_mm: float, target: float) -> Thresholds:
    """tau1, tau2 that flag >= ``target`` of the validation frames above e1, e2 (rule ``sensitivity``)."""
    s = np.asarray(sigma2, dtype=np.float64).ravel()
    e = np.asarray(error, dtype=np.float64).ravel()
    if not 0 < target <= 1:
        raise ValueError(f"target sensitivity must be in (0, 1], got {target}")
    taus, hits = [], []
    for level in (acceptable_mm, critical_mm):
        bad = s[e > level]
        hits.append(bool(bad.size))
        if bad.size:  # the largest tau with at least ceil(target n) of the n bad frames at sigma2 >= tau
            need = math.ceil(target * bad.size - 1e-9)
            taus.append(float(np.sort(bad)[bad.size - need]))
        else:
            taus.append(float(np.nextafter(s.max(), math.inf)))
    details = {
        "rule": f"flag >= {target} of the validation frames above each error level (ultrasodm.uncertainty.calibration)",
        "acceptable_error_mm": float(acceptable_mm),
        "critical_error_mm": float(critical_mm),
        "tau1_reached_on_validation": hits[0],
        "tau2_reached_on_validation": hits[1],
        "n_frames": int(s.size),
        "sigma2_range": [float(s.min()), float(s.max())],
    }
    return Thresholds(tau1=taus[0], tau2=max(taus[1], taus[0]), details=details)


def false_alarm_thresholds(sigma2, rates, acceptable_mm: float, critical_mm: float, events=None) -> Thresholds:
    """tau1, tau2 flagging at most ``rates`` (caution, critical) of the event-free validation frames
    (rule ``false_alarm``); ``events`` codes per frame (None, or any code < 0: all frames count)."""
    s = np.asarray(sigma2, dtype=np.float64).ravel()
    r1, r2 = (float(r) for r in rates)
    if not 0 <= r2 <= r1 < 1:
        raise ValueError(f"need 0 <= critical rate <= caution rate < 1, got {r1}, {r2}")
    known = events is not None and (np.asarray(events) >= 0).all()
    if known:
        ev = np.asarray(events).ravel()
        if ev.shape != s.shape:
            raise ValueError(f"{ev.shape} event codes for {s.shape} scores")
        quiet = s[ev == 0]
    else:
        quiet = s
    if quiet.size < 1:
        raise ValueError("no event-free validation frame to calibrate the false-alarm rates on")
    desc = np.sort(quiet)[::-1]
    # the largest count allowed above tau, then tau just above the next score: ties stay below tau
    taus = [
        float(np.nextafter(desc[min(int(math.floor(r * desc.size + 1e-9)), desc.size - 1)], math.inf)) for r in (r1, r2)
    ]
    details = {
        "rule": f"at most {r1} / {r2} of the event-free validation frames flagged (ultrasodm.uncertainty.calibration)",
        "acceptable_error_mm": float(acceptable_mm),
        "critical_error_mm": float(critical_mm),
        "event_free_frames": int(quiet.size),
        "events_known": bool(known),
        "n_frames": int(s.size),
        "sigma2_range": [float(s.min()), float(s.max())],
    }
    return Thresholds(tau1=taus[0], tau2=max(taus[1], taus[0]), details=details)


def calibrate(sigma2, error, cfg: dict, events=None) -> Thresholds:
    """Thresholds from validation frames by the rule of config section ``uncertainty.calibration``
    (``events``: the frames' event codes, read by rule ``false_alarm`` only)."""
    e1, e2, how = resolve_error_levels(error, cfg)
    rule = cfg.get("rule", "isotonic")
    if rule == "false_alarm":
        th = false_alarm_thresholds(sigma2, cfg["false_alarm_rates"], e1, e2, events)
    elif rule == "quantile":
        q1, q2 = cfg["sigma2_quantiles"]
        th = quantile_thresholds(sigma2, q1, q2, e1, e2)
    elif rule == "sensitivity":
        th = sensitivity_thresholds(sigma2, error, e1, e2, cfg.get("target_sensitivity", 0.8))
    else:
        th = fit_thresholds(sigma2, error, e1, e2)
    th.details["error_levels"] = how
    return th


def reliability_table(sigma2, error, n_bins: int) -> list[dict]:
    """Equal-count bins of sigma^2: per bin count, sigma^2 range and mean, mean error and its SE."""
    s = np.asarray(sigma2, dtype=np.float64).ravel()
    e = np.asarray(error, dtype=np.float64).ravel()
    order = np.argsort(s, kind="stable")
    rows = []
    for idx in np.array_split(order, min(n_bins, s.size)):
        if idx.size == 0:
            continue
        eb = e[idx]
        rows.append(
            {
                "n": int(idx.size),
                "sigma2_min": float(s[idx].min()),
                "sigma2_max": float(s[idx].max()),
                "sigma2_mean": float(s[idx].mean()),
                "error_mean_mm": float(eb.mean()),
                "error_se_mm": float(eb.std(ddof=1) / math.sqrt(idx.size)) if idx.size > 1 else 0.0,
            }
        )
    return rows


def _auroc(score: np.ndarray, positive: np.ndarray) -> float | None:
    # AUROC is undefined when one class is absent; report null rather than a made-up 0.5.
    if positive.all() or not positive.any():
        return None
    return float(roc_auc_score(positive.astype(int), score))


def evaluate_thresholds(sigma2, error, thresholds: Thresholds, n_bins: int = 10) -> dict:
    """Test-split report of how well sigma^2 tracks per-frame error (see module docstring)."""
    s = np.asarray(sigma2, dtype=np.float64).ravel()
    e = np.asarray(error, dtype=np.float64).ravel()
    if s.shape != e.shape or s.size < 2:
        raise ValueError(f"need matching sigma2/error arrays with >= 2 frames, got {s.shape} and {e.shape}")
    e1 = thresholds.details["acceptable_error_mm"]
    e2 = thresholds.details["critical_error_mm"]
    levels = gate_levels(s, thresholds.tau1, thresholds.tau2)
    rho = spearmanr(s, e).statistic if np.ptp(s) > 0 and np.ptp(e) > 0 else float("nan")
    flagged = levels > 0
    unacceptable = e > e1
    return {
        "n_frames": int(s.size),
        "tau1": thresholds.tau1,
        "tau2": thresholds.tau2,
        "acceptable_error_mm": e1,
        "critical_error_mm": e2,
        "share_unacceptable": float(unacceptable.mean()),
        "share_critical_error": float((e > e2).mean()),
        "auroc_unacceptable": _auroc(s, unacceptable),
        "auroc_critical_error": _auroc(s, e > e2),
        "spearman_rho": None if math.isnan(rho) else float(rho),
        # How the gate itself (flag = caution or critical) does as a detector of unacceptable frames.
        "gate_sensitivity": float(flagged[unacceptable].mean()) if unacceptable.any() else None,
        "gate_specificity": float((~flagged[~unacceptable]).mean()) if (~unacceptable).any() else None,
        "mean_error_by_level_mm": {
            name: (float(e[levels == code].mean()) if (levels == code).any() else None)
            for code, name in enumerate(LEVEL_NAMES)
        },
        "shares": level_shares(levels),
        # selective risk: the mean error of the frames the gate calls safe against that of all frames
        "selective_risk_ratio": float(e[~flagged].mean() / e.mean()) if (~flagged).any() and e.mean() > 0 else None,
        "reliability": reliability_table(s, e, n_bins),
        "risk_coverage": risk_coverage(s, e),
    }


def risk_coverage(score, error, n_points: int = 20) -> list[dict]:
    """The risk-coverage curve of a score: keeping the share c of the frames with the lowest scores
    (c = 1/n_points .. 1), the mean error of those kept. A score that ranks the bad frames last
    keeps the risk low down to small coverage; a random one keeps it flat at the mean error."""
    s = np.asarray(score, dtype=np.float64).ravel()
    e = np.asarray(error, dtype=np.float64).ravel()
    order = np.argsort(s, kind="stable")
    running = np.cumsum(e[order]) / np.arange(1, e.size + 1)
    rows = []
    for c in np.linspace(1.0 / n_points, 1.0, n_points):
        k = max(1, int(round(c * e.size)))
        rows.append({"coverage": float(k / e.size), "risk_mm": float(running[k - 1])})
    return rows
