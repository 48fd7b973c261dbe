"""Closed-form ridge regression: the linear probe of the learnability stage.

``fit_ridge(X, Y, alpha)`` standardises the columns of X (training mean and SD; constant columns
are dropped to zero weight), centres Y and solves (Z^T Z + alpha n I) W = Z^T Y once, by
Cholesky: no iterations, no random state, so the same data give the same weights. alpha is per
sample (scaled by n), so its meaning does not change with the size of the training set.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.linalg


@dataclass(frozen=True)
class Ridge:
    x_mean: np.ndarray  # (F,)
    x_scale: np.ndarray  # (F,), inf for constant columns (their standardised value is 0)
    y_mean: np.ndarray  # (D,)
    W: np.ndarray  # (F, D)

    def predict(self, X: np.ndarray) -> np.ndarray:
        Z = (np.asarray(X, dtype=np.float64) - self.x_mean) / self.x_scale
        return Z @ self.W + self.y_mean


def fit_ridge(X: np.ndarray, Y: np.ndarray, alpha: float) -> Ridge:
    X = np.asarray(X, dtype=np.float64)
    Y = np.asarray(Y, dtype=np.float64)
    if X.ndim != 2 or Y.ndim != 2 or len(X) != len(Y) or len(X) < 2:
        raise ValueError(f"ridge: need X (n, F), Y (n, D) with n >= 2, got {X.shape}, {Y.shape}")
    if not (np.isfinite(X).all() and np.isfinite(Y).all()):
        raise ValueError("ridge: non-finite features or targets")
    if alpha <= 0:
        raise ValueError(f"ridge: alpha must be > 0, got {alpha}")
    x_mean = X.mean(axis=0)
    sd = X.std(axis=0)
    x_scale = np.where(sd > 1e-12, sd, np.inf)
    Z = (X - x_mean) / x_scale
    y_mean = Y.mean(axis=0)
    n, F = Z.shape
    G = Z.T @ Z + alpha * n * np.eye(F)
    W = scipy.linalg.cho_solve(scipy.linalg.cho_factor(G), Z.T @ (Y - y_mean))
    return Ridge(x_mean, x_scale, y_mean, W)


def r2_score(y: np.ndarray, pred: np.ndarray) -> np.ndarray:
    """Coefficient of determination per column, 1 - SS_res / SS_tot (about the column's own mean;
    NaN where the column is constant)."""
    y = np.asarray(y, dtype=np.float64)
    pred = np.asarray(pred, dtype=np.float64)
    ss_res = ((y - pred) ** 2).sum(axis=0)
    ss_tot = ((y - y.mean(axis=0)) ** 2).sum(axis=0)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(ss_tot > 0, 1.0 - ss_res / ss_tot, np.nan)
