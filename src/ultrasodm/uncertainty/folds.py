"""Folds of whole subjects, for the out-of-fold fits of the uncertainty estimators."""

from __future__ import annotations

import numpy as np


def subject_folds(keys: np.ndarray, n_folds: int) -> list[np.ndarray]:
    """Row masks of ``n_folds`` folds of whole subjects (the part of a scan key before ``__``),
    dealt round-robin over the sorted subjects; fewer folds when there are fewer subjects."""
    subjects = np.array([str(k).partition("__")[0] for k in keys])
    names = sorted(set(subjects))
    k = min(int(n_folds), len(names))
    return [np.isin(subjects, names[i::k]) for i in range(k)]
