"""A label-free estimator of each frame's pose error: a regressor of the network's own local error.

The acquisition cascade (``ultrasodm.uncertainty.acquisition``) learns from the simulator's event
labels, which real scans do not have. This estimator learns from poses only: it regresses the
per-frame local corner error (``calibration.local_point_error``, mm) of the network's prediction on
what a real scan gives at inference time, frame t's

- ``log_sigma2``: log of the MC-dropout variance sigma_t^2 of the network (the paper's score);
- ``abs_a1..abs_a3``, ``abs_tx..abs_tz``: the magnitudes of the predicted local 6-DoF motion
  mu_t (rad, mm): fast or out-of-plane motion is harder to estimate;
- ``log_frame``: log(1 + t), the position in the scan (the first pairs see the least context);
- the frame diagnostics of ``ultrasodm.uncertainty.diagnostics`` (image and optical-flow
  features against a causal baseline: brightness, contact asymmetry, sharpness, flow speed,
  speckle decorrelation, ...), the same numbers offline and in the streaming loop;
- and, for temporal context, each of those features' mean over the last w frames for every w of
  ``context_windows`` and its mean since the scan's first pair (``CausalContext``): the error of a
  pair depends on the scan it is in (the pose errors are correlated over a scan); the windows were
  chosen on validation, out of fold (docs/experiments.md). Every feature is causal: frame t's uses
  frames 0..t only.

The target is log(error + ``ERROR_FLOOR_MM``): errors are positive and heavy-tailed, and the log
makes the fit a model of relative error. The score is the exponential of the predicted log error,
a predicted error in mm (the geometric mean, below the mean error by the log-normal bias; the gate
and the intervals need the ranking and the scale, not the bias). The regressor is
scikit-learn's ``HistGradientBoostingRegressor`` (a well-kept implementation; the features interact,
e.g. a sharp speed change matters in a dark frame differently).

It is fitted on held-out predictions: the validation split, whose subjects the network did not
train on (the trainer keeps its last checkpoint, so validation predicts like any unseen subject).
``cross_fit`` gives the validation frames out-of-fold scores over subject folds (no frame is scored
by a model that saw its subject), which is what the estimator comparison, the gate thresholds and
the conformal intervals read; the model fitted on every validation frame scores the test split.
The seeds' predictions are pooled (each seed's own features and errors): one error model serves
the variant. This module is pure numpy / scikit-learn.
"""

from __future__ import annotations

import pickle
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np
import pandas as pd
from sklearn.ensemble import HistGradientBoostingRegressor

from ultrasodm.core.errors import DataError
from ultrasodm.core.utils import atomic_path
from ultrasodm.uncertainty.diagnostics import RAW_FEATURES, RELATIVE_FEATURES
from ultrasodm.uncertainty.folds import subject_folds

ERROR_FLOOR_MM = 0.01  # below any error the metrics resolve: keeps log(error) finite
MOTION_FEATURES = ("abs_a1", "abs_a2", "abs_a3", "abs_tx", "abs_ty", "abs_tz")
DIAGNOSTIC_FEATURES = tuple(dict.fromkeys((*RAW_FEATURES, *RELATIVE_FEATURES)))
FEATURES = ("log_sigma2", *MOTION_FEATURES, "log_frame", *DIAGNOSTIC_FEATURES)
SIGMA2_FLOOR = 1e-12


def frame_rows(table: pd.DataFrame) -> np.ndarray:
    """(n, len(FEATURES)) own features of the rows of a frame table with the columns ``mc_sigma2``,
    ``frame``, ``mu_0..mu_5`` (the predicted local parameters) and the diagnostics
    (``hitl.frames.frame_table`` beside ``acquisition.diagnostic_table``)."""
    missing = [
        c for c in ("mc_sigma2", "frame", *(f"mu_{i}" for i in range(6)), *DIAGNOSTIC_FEATURES) if c not in table
    ]
    if missing:
        raise DataError(f"the error model needs the frame columns {', '.join(missing)}")
    cols = [np.log(np.maximum(table["mc_sigma2"].to_numpy(np.float64), SIGMA2_FLOOR))]
    cols += [np.abs(table[f"mu_{i}"].to_numpy(np.float64)) for i in range(6)]
    cols.append(np.log1p(table["frame"].to_numpy(np.float64)))
    cols += [table[name].to_numpy(np.float64) for name in DIAGNOSTIC_FEATURES]
    return np.column_stack(cols)


def frame_row(mc_sigma2: float, mu: np.ndarray, frame: int, diagnostics: Mapping[str, float]) -> np.ndarray:
    """The own features of one streamed frame (``ultrasodm.hitl.stream``): (len(FEATURES),)."""
    row = [np.log(max(float(mc_sigma2), SIGMA2_FLOOR)), *np.abs(np.asarray(mu, dtype=np.float64)), np.log1p(frame)]
    row += [float(diagnostics[name]) for name in DIAGNOSTIC_FEATURES]
    return np.asarray(row, dtype=np.float64)


class CausalContext:
    """Frame t's own features followed by their means over the last w frames (t included) for each
    w of ``windows``, and their mean since the scan's first pair. Push a scan's rows in order; the
    offline tables and the streaming loop both go through ``push``, so they agree exactly."""

    def __init__(self, windows: Sequence[int]):
        self.windows = tuple(int(w) for w in windows)
        if any(w < 1 for w in self.windows):
            raise ValueError(f"context windows must be >= 1 frames, got {self.windows}")
        self.reset()

    def reset(self) -> None:
        self._rows: list[np.ndarray] = []  # the last max(windows) rows
        self._total: np.ndarray | None = None  # the sum of every row of the scan so far
        self._count = 0

    def push(self, row: np.ndarray) -> np.ndarray:
        row = np.asarray(row, dtype=np.float64)
        self._rows.append(row)
        if len(self._rows) > max(self.windows, default=1):
            self._rows.pop(0)  # only the longest window's rows are needed; the total carries the rest
        self._total = row.copy() if self._total is None else self._total + row
        self._count += 1
        recent = np.asarray(self._rows)
        means = [recent[-w:].mean(axis=0) for w in self.windows]
        return np.concatenate([row, *means, self._total / self._count])


def feature_matrix(table: pd.DataFrame, windows: Sequence[int]) -> np.ndarray:
    """(n, F) features of a frame table (``frame_rows`` with ``CausalContext`` per scan, the rows of
    a scan in frame order as the table holds them)."""
    own = frame_rows(table)
    out = np.empty((len(own), own.shape[1] * (len(windows) + 2)))
    context = CausalContext(windows)
    for _, idx in table.groupby("key", sort=False).indices.items():
        if (np.diff(table["frame"].to_numpy()[idx]) <= 0).any():
            raise DataError(f"scan {table['key'].iloc[idx[0]]}: frames out of order in the frame table")
        context.reset()
        for i in idx:
            out[i] = context.push(own[i])
    return out


def log_error(error_mm) -> np.ndarray:
    """The regression target."""
    return np.log(np.asarray(error_mm, dtype=np.float64) + ERROR_FLOOR_MM)


@dataclass
class ErrorModel:
    """A fitted error model: ``score`` gives the predicted error (mm) of each row of features
    (``feature_matrix`` with its ``windows``)."""

    regressor: HistGradientBoostingRegressor
    windows: tuple[int, ...]
    fit: dict = field(default_factory=dict)

    def context(self) -> CausalContext:
        """A fresh causal context of this model's windows (one per streamed scan)."""
        return CausalContext(self.windows)

    def score(self, x: np.ndarray) -> np.ndarray:
        """Predicted error (mm) of each row of features."""
        return np.exp(self.regressor.predict(np.asarray(x, dtype=np.float64)))


def _regressor(cfg: Mapping[str, Any]) -> HistGradientBoostingRegressor:
    return HistGradientBoostingRegressor(
        max_iter=int(cfg["max_iter"]),
        learning_rate=float(cfg["learning_rate"]),
        max_leaf_nodes=int(cfg["max_leaf_nodes"]),
        min_samples_leaf=int(cfg["min_samples_leaf"]),
        l2_regularization=float(cfg.get("l2_regularization", 0.0)),
        early_stopping=False,  # a fixed size: the number of trees is a config choice, not a random split's
        random_state=int(cfg["seed"]),
    )


def fit_error_model(x: np.ndarray, error_mm, cfg: Mapping[str, Any], source: str = "") -> ErrorModel:
    """Fit on (n, F) features and the frames' errors (config ``uncertainty.estimators.error_model``)."""
    x = np.asarray(x, dtype=np.float64)
    y = log_error(error_mm)
    if x.shape[0] != y.shape[0] or x.shape[0] < 2:
        raise DataError(f"{source or 'error model'}: need >= 2 frames with matching features, got {x.shape}, {y.shape}")
    if not (np.isfinite(x).all() and np.isfinite(y).all()):
        raise DataError(f"{source or 'error model'}: non-finite features or errors")
    reg = _regressor(cfg).fit(x, y)
    windows = tuple(int(w) for w in cfg["context_windows"])
    return ErrorModel(reg, windows, {"frames": int(x.shape[0]), "source": source, "features": list(FEATURES)})


def cross_fit(x: np.ndarray, error_mm, keys: Sequence[str], cfg: Mapping[str, Any]) -> np.ndarray:
    """Out-of-fold scores (predicted errors, mm) of every row: the rows of each subject fold
    (``acquisition.subject_folds`` over ``keys``, the scan keys) scored by the model fitted on the
    other folds. With one subject no fold can be held out, and the rows get in-sample scores (the
    comparison's ``error_model.folds`` says how many folds there were)."""
    x = np.asarray(x, dtype=np.float64)
    folds = subject_folds(np.asarray(keys), int(cfg["folds"]))
    out = np.empty(len(x))
    if len(folds) < 2:
        return fit_error_model(x, error_mm, cfg).score(x)
    err = np.asarray(error_mm, dtype=np.float64)
    for held in folds:
        out[held] = fit_error_model(x[~held], err[~held], cfg).score(x[held])
    return out


def save_error_model(path, model: ErrorModel) -> None:
    """Pickle (scikit-learn's documented persistence), written atomically."""
    with atomic_path(path) as tmp, open(tmp, "wb") as f:
        pickle.dump(
            {
                "features": list(FEATURES),
                "windows": list(model.windows),
                "regressor": model.regressor,
                "fit": model.fit,
            },
            f,
        )


def load_error_model(path) -> ErrorModel:
    path = Path(path)
    if not path.exists():
        raise DataError(f"{path}: error model file not found")
    with open(path, "rb") as f:
        obj = pickle.load(f)
    if not isinstance(obj, dict) or obj.get("features") != list(FEATURES):
        raise DataError(f"{path}: not an error model of this version (its features differ)")
    return ErrorModel(obj["regressor"], tuple(obj["windows"]), obj.get("fit", {}))
