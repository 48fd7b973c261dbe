"""Trajectory-level trust: split-conformal intervals of each scan's final drift (FD) and distance
error (DE), scaled by the per-frame error estimate.

The per-frame estimator gives every pair T_{t-1<-t} of a scan a score; ``frame_error_scale`` turns
it into an error scale e_t in mm-like units (the error model's score is a predicted error in mm:
e_t = score; a variance: e_t = sqrt(score)). The pose errors of the pairs add up along the
chain, so the scan's scales are

    u_FD = sum_{t>=1} e_t                       (the drift at the last frame)
    u_DE = mean_{i>=1} sum_{t<=i} e_t           (DE averages the drift over the frames)

Split-conformal calibration (Vovk et al. 2005; Lei et al. 2018, "Distribution-free predictive
inference for regression", the normalised residual form): on n calibration scans the
nonconformity of scan j is r_j = m_j / u_j (m_j its observed FD or DE), and

    q = the ceil((n + 1)(1 - alpha))-th smallest r_j     (infinite when that rank exceeds n)

Each new scan gets the interval [0, q u]. For exchangeable scans P(m <= q u) >= 1 - alpha, and
< 1 - alpha + 1 / (n + 1) without ties. The interval is one-sided because FD and DE are distances
(>= 0) and what an operator needs is the bound they stay under; it is adaptive through u: a scan
whose frames the estimator doubts gets a wider interval. The calibration scans are the validation
split's (subjects no network trained on), scored by the estimator out-of-fold
(``ultrasodm.uncertainty.error_model.cross_fit``).

``coverage_report`` scores intervals on held-out scans: empirical coverage with its exact binomial
(Clopper-Pearson) interval, mean width, and adaptivity, the share of the large-error scans (error
above ``large_quantile`` of the scans') that fall in the widest quarter of intervals.
This module is pure numpy / scipy.
"""

from __future__ import annotations

import math
from typing import Mapping, Sequence

import numpy as np
from scipy.stats import beta, spearmanr

INTERVAL_METRICS = ("FD", "DE")
SCALES = {"FD": "sum of the frames' error scales", "DE": "mean over frames of the cumulative error scale"}


def frame_error_scale(score, estimator: str) -> np.ndarray:
    """(N-1,) scores of frames t >= 1 -> non-negative error scales e_t (see the module docstring)."""
    s = np.asarray(score, dtype=np.float64)
    if estimator == "error_model":
        return np.maximum(s, 0.0)
    if estimator == "acquisition":  # a probability: no error scale; 1 + p keeps every frame counted
        return 1.0 + s
    return np.sqrt(np.maximum(s, 0.0))


def scan_scales(frame_scale) -> dict[str, float]:
    """``{"FD": u_FD, "DE": u_DE}`` of one scan from its frames' error scales e_1..e_{N-1}."""
    e = np.asarray(frame_scale, dtype=np.float64).ravel()
    if e.size < 1 or not np.isfinite(e).all() or (e < 0).any():
        raise ValueError(f"need >= 1 finite non-negative frame error scale, got {e.size} values")
    cumulative = np.cumsum(e)
    return {"FD": float(cumulative[-1]), "DE": float(cumulative.mean())}


def conformal_quantile(scores, alpha: float) -> float:
    """The ceil((n+1)(1-alpha))-th smallest of ``scores`` (inf when that rank exceeds n)."""
    r = np.sort(np.asarray(scores, dtype=np.float64).ravel())
    if not 0 < alpha < 1:
        raise ValueError(f"alpha must be in (0, 1), got {alpha}")
    if r.size < 1 or not np.isfinite(r).all():
        raise ValueError(f"need >= 1 finite calibration score, got {r.size}")
    rank = math.ceil((r.size + 1) * (1 - alpha) - 1e-9)
    return float(r[rank - 1]) if rank <= r.size else math.inf


def calibrate_intervals(observed: Sequence[float], scale: Sequence[float], alpha: float) -> dict:
    """q of the normalised nonconformity m / u over calibration scans, with what it came from."""
    m = np.asarray(observed, dtype=np.float64)
    u = np.asarray(scale, dtype=np.float64)
    if m.shape != u.shape or m.ndim != 1:
        raise ValueError(f"need matching 1-D observed errors and scales, got {m.shape} and {u.shape}")
    if (u <= 0).any():
        raise ValueError("every calibration scan needs a positive scale")
    q = conformal_quantile(m / u, alpha)
    return {"q": q, "alpha": float(alpha), "n_calibration": int(m.size), "finite": bool(math.isfinite(q))}


def interval_upper(scale, q: float) -> np.ndarray:
    """The upper ends q u of the intervals [0, q u]."""
    return float(q) * np.asarray(scale, dtype=np.float64)


def clopper_pearson(k: int, n: int, confidence: float = 0.95) -> tuple[float, float]:
    """Exact binomial interval of a proportion k / n."""
    a = 1 - confidence
    lo = 0.0 if k == 0 else float(beta.ppf(a / 2, k, n - k + 1))
    hi = 1.0 if k == n else float(beta.ppf(1 - a / 2, k + 1, n - k))
    return lo, hi


def coverage_report(observed, upper, large_quantile: float = 0.75, widest_share: float = 0.25) -> dict:
    """Coverage of intervals [0, upper] on held-out scans, their width and their adaptivity."""
    m = np.asarray(observed, dtype=np.float64).ravel()
    w = np.asarray(upper, dtype=np.float64).ravel()
    if m.shape != w.shape or m.size < 1:
        raise ValueError(f"need matching observed errors and interval ends, got {m.shape} and {w.shape}")
    covered = m <= w
    k, n = int(covered.sum()), int(m.size)
    large = m > np.quantile(m, large_quantile)
    n_widest = max(1, int(round(widest_share * n)))
    widest = np.zeros(n, dtype=bool)
    widest[np.argsort(-w, kind="stable")[:n_widest]] = True
    return {
        "n_scans": n,
        "coverage": k / n,
        "coverage_ci": list(clopper_pearson(k, n)),
        "mean_width": float(np.mean(w)) if np.isfinite(w).all() else math.inf,
        "median_width": float(np.median(w)),
        "large_error_scans": int(large.sum()),
        # of the scans whose error is in the top quarter, the share whose interval is in the widest quarter
        "adaptivity": float(widest[large].mean()) if large.any() else None,
        "width_error_spearman": _spearman(w, m),
    }


def _spearman(a: np.ndarray, b: np.ndarray) -> float | None:
    if a.size < 3 or np.ptp(a) == 0 or np.ptp(b) == 0 or not np.isfinite(a).all():
        return None
    return float(spearmanr(a, b).statistic)


def scan_intervals(scales: Mapping[str, Mapping[str, float]], calibration: Mapping[str, Mapping]) -> dict:
    """``{key: {"FD_upper": ..., "DE_upper": ..., "FD_scale": ..., ...}}`` from per-scan scales and
    the calibrated q of each metric (``calibration[metric]["q"]``)."""
    out = {}
    for key, u in scales.items():
        row = {}
        for metric in INTERVAL_METRICS:
            row[f"{metric}_scale"] = float(u[metric])
            row[f"{metric}_upper"] = float(calibration[metric]["q"] * u[metric])
        out[key] = row
    return out
