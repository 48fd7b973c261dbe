"""The inputs of the acquisition estimator (``ultrasodm.uncertainty.acquisition``): which relative
diagnostics of a frame it reads (``INPUTS``, ``CASCADE_INPUTS``), their design matrices (this frame's
and the one before it; against the causal and the held baseline), the cubic B-spline basis of each
standardised input (``spline_basis``, ``SplineFeatures``), and ``diagnostic_table``, the per-frame
diagnostics of a cached split that the estimator is fitted and scored on."""

from __future__ import annotations

from typing import Mapping

import h5py
import numpy as np
import pandas as pd

from ultrasodm.core.errors import DataError
from ultrasodm.data.preprocess import open_cache
from ultrasodm.uncertainty.diagnostics import RAW_FEATURES, RELATIVE_FEATURES, held_relative_features, relative_features

# The classifier's inputs from the relative diagnostics of a frame: logs of the ratio features (a
# darkening and a brightening of the same size weigh the same), signed and absolute side asymmetry and
# lateral jump (the side tells slip left from right and contact loss on either side), the absolute
# brightness change (a gain change goes either way), and the motion-compensated decorrelation, its
# level and against the baseline (the elevational speed: a rapid Per sweep, which the in-plane flow
# misses).
FRAME_INPUTS = (
    "side_asymmetry",
    "abs_side_asymmetry",
    "dx_jump",
    "abs_dx_jump",
    "log_brightness_ratio",
    "abs_log_brightness_ratio",
    "log_sharpness_ratio",
    "log_speed_ratio",
    "log_decorrelation_ratio",
    "log_elevational_decorrelation",
    "log_elevational_ratio",
)
# ... and the same of the frame before (causal: no look-ahead). An event lasts several frames
# (events.DURATIONS: 2-30), so the previous frame's diagnostics are evidence about this one, and
# they keep a burst flagged while the causal baseline, which takes in the burst's own frames, makes
# its ratios shrink (chosen by subject-grouped cross-validation on train: docs/experiments.md).
PREVIOUS_PREFIX = "previous_"
INPUTS = FRAME_INPUTS + tuple(PREVIOUS_PREFIX + name for name in FRAME_INPUTS)
# The cascade's second stage (``AcquisitionCascade``) reads the same inputs against a second, held
# baseline too: one that leaves out the frames the first stage (the classifier of ``INPUTS``) finds
# suspect. The running baseline takes in a long event's own frames, so the ratios of its later frames
# shrink (the expected prompt falls from an event's first frames to its later ones); the held one
# keeps the frames before the event. The first stage never reads the held
# baseline, so a frame it flags by mistake cannot make the next ones look suspect to it.
HELD_PREFIX = "held_"
_PAIR = FRAME_INPUTS + tuple(HELD_PREFIX + name for name in FRAME_INPUTS)
CASCADE_INPUTS = _PAIR + tuple(PREVIOUS_PREFIX + name for name in _PAIR)
_LOG_FLOOR = 1e-3
SPLINE_DEGREE = 3


def spline_basis(
    z: np.ndarray, lo: np.ndarray, hi: np.ndarray, n_knots: int, degree: int = SPLINE_DEGREE
) -> np.ndarray:
    """Cubic (``degree``) B-spline basis of every column of ``z`` (n, F): ``n_knots`` uniform knots
    from ``lo[j]`` to ``hi[j]`` (extended by ``degree`` knots on each side), values clipped to
    [lo, hi] (constant extrapolation). Returns (n, F * (n_knots + degree - 1)), column j's basis
    functions side by side; each column's functions sum to 1."""
    z = np.asarray(z, dtype=np.float64)
    n, n_inputs = z.shape
    if n_knots < 2:
        raise ValueError(f"spline basis needs >= 2 knots, got {n_knots}")
    out = []
    for j in range(n_inputs):
        step = (hi[j] - lo[j]) / (n_knots - 1)
        if not step > 0:  # a constant input: no basis functions carry anything
            out.append(np.zeros((n, n_knots + degree - 1)))
            continue
        t = lo[j] + step * np.arange(-degree, n_knots + degree)  # knots
        x = np.clip(z[:, j], lo[j], hi[j])[:, None]
        B = ((x >= t[None, :-1]) & (x < t[None, 1:])).astype(np.float64)  # degree 0
        B[x[:, 0] >= hi[j]] = 0.0
        B[x[:, 0] >= hi[j], degree + n_knots - 2] = 1.0  # x = hi: the last interval, closed on the right
        for d in range(1, degree + 1):  # Cox-de Boor
            left = (x - t[None, : -(d + 1)]) / (t[d:-1] - t[: -(d + 1)])
            right = (t[None, d + 1 :] - x) / (t[d + 1 :] - t[1:-d])
            B = left * B[:, :-1] + right * B[:, 1:]
        out.append(B)
    return np.hstack(out)


class SplineFeatures:
    """The ``spline_basis`` as a scikit-learn pipeline step (its range: the training data's). Duck-typed,
    not derived from scikit-learn's ``BaseEstimator``, so that importing this module (the streaming
    loop does) does not import scikit-learn; only ``fit_classifier`` does."""

    def __init__(self, n_knots: int = 4):
        self.n_knots = n_knots

    def fit(self, X, y=None):
        X = np.asarray(X, dtype=np.float64)
        self.lo_, self.hi_ = X.min(axis=0), X.max(axis=0)
        return self

    def transform(self, X):
        return spline_basis(X, self.lo_, self.hi_, self.n_knots)

    def fit_transform(self, X, y=None):
        return self.fit(X).transform(X)

    def get_params(self, deep=True):
        return {"n_knots": self.n_knots}

    def set_params(self, **params):
        self.n_knots = params.get("n_knots", self.n_knots)
        return self


def frame_design(rel: Mapping[str, np.ndarray]) -> np.ndarray:
    """Relative diagnostics (a dict or DataFrame of ``diagnostics.RELATIVE_FEATURES``) -> the
    frames' own inputs (n, len(FRAME_INPUTS))."""

    def log(name):
        return np.log(np.clip(np.asarray(rel[name], dtype=np.float64), _LOG_FLOOR, None))

    asym = np.asarray(rel["side_asymmetry"], dtype=np.float64)
    dx = np.asarray(rel["dx_jump"], dtype=np.float64)
    cols = {
        "side_asymmetry": asym,
        "abs_side_asymmetry": np.abs(asym),
        "dx_jump": dx,
        "abs_dx_jump": np.abs(dx),
        "log_brightness_ratio": log("brightness_ratio"),
        "abs_log_brightness_ratio": np.abs(log("brightness_ratio")),
        "log_sharpness_ratio": log("sharpness_ratio"),
        "log_speed_ratio": log("speed_ratio"),
        "log_decorrelation_ratio": log("decorrelation_ratio"),
        "log_elevational_decorrelation": log("elevational_decorrelation"),
        "log_elevational_ratio": log("elevational_ratio"),
    }
    x = np.column_stack([cols[k] for k in FRAME_INPUTS])
    if not np.isfinite(x).all():
        raise ValueError("diagnostic features are not finite")
    return x


def previous_rows(x: np.ndarray, scan_ids: np.ndarray | None = None) -> np.ndarray:
    """Row i -> row i - 1 of the same scan (rows of a scan consecutive, in frame order); the first
    row of a scan (frame 1: frame 0 has no flow) takes its own."""
    out = np.empty_like(x)
    if len(x) == 0:
        return out
    out[1:] = x[:-1]
    first = _first_rows(len(x), scan_ids)
    out[first] = x[first]
    return out


def _first_rows(n: int, scan_ids: np.ndarray | None) -> np.ndarray:
    """(n,) bool: the first row of each scan (rows of a scan consecutive; no ids: one scan)."""
    first = np.zeros(n, dtype=bool)
    if n:
        first[0] = True
    if scan_ids is not None and n:
        ids = np.asarray(scan_ids)
        first[1:] = ids[1:] != ids[:-1]
    return first


def design_matrix(rel: Mapping[str, np.ndarray]) -> np.ndarray:
    """Relative diagnostics of consecutive frames from frame 1 (a dict, or a DataFrame of one or
    many scans, told apart by its ``key`` column) -> (n, len(INPUTS)): each frame's inputs, then
    its previous frame's (``previous_rows``)."""
    x = frame_design(rel)
    return np.hstack([x, previous_rows(x, _scan_ids(rel))])


def _scan_ids(rel) -> np.ndarray | None:
    return rel["key"].to_numpy() if isinstance(rel, pd.DataFrame) and "key" in rel.columns else None


def held_features(rel: Mapping[str, np.ndarray], include: np.ndarray, history: int) -> dict[str, np.ndarray]:
    """The relative diagnostics against the held baseline (``diagnostics.held_relative_features``)
    of the frames of ``rel`` (from frame 1: its raw diagnostics; one scan, or many told apart by
    ``key``), the baseline of each scan taking in the frames with ``include`` true."""
    include = np.asarray(include, dtype=bool)
    n = len(include)
    starts = list(np.flatnonzero(_first_rows(n, _scan_ids(rel))))
    out = {k: np.zeros(n) for k in RELATIVE_FEATURES}
    for a, b in zip(starts, [*starts[1:], n]):
        held = held_relative_features({k: np.asarray(rel[k])[a:b] for k in RAW_FEATURES}, include[a:b], history)
        for k in RELATIVE_FEATURES:
            out[k][a:b] = held[k]
    return out


def cascade_design(rel: Mapping[str, np.ndarray], held: Mapping[str, np.ndarray]) -> np.ndarray:
    """(n, len(CASCADE_INPUTS)): each frame's inputs against the running and the held baseline,
    then its previous frame's."""
    x = np.hstack([frame_design(rel), frame_design(held)])
    return np.hstack([x, previous_rows(x, _scan_ids(rel))])


def diagnostic_table(cache_path, flow_path, history: int = 30) -> pd.DataFrame:
    """key, frame (t >= 1), event and the relative diagnostics of every frame of a split."""
    rows = []
    with open_cache(cache_path) as cache, h5py.File(flow_path, "r") as flows:
        pixel_mm = (cache.S_model[0, 0], cache.S_model[1, 1])
        for key in cache.keys:
            scan = cache.read(key, ("frames", "events"))
            n = scan["n_frames"]
            if key not in flows.get("scans", {}):
                raise DataError(f"{flow_path}: no flow for scan {key}")
            flow = flows["scans"][key]["flow"][()].astype(np.float32)
            if len(flow) != n - 1:
                raise DataError(f"{flow_path}: scan {key} has {len(flow)} flow pairs for {n} frames")
            feats = relative_features(scan["frames"], flow, history=history, pixel_mm=pixel_mm)
            events = scan["events"] if scan["events"] is not None else np.full(n, -1)
            table = {"key": key, "frame": np.arange(1, n), "event": np.asarray(events, dtype=np.int64)[1:]}
            table.update({name: v[1:] for name, v in feats.items()})
            rows.append(pd.DataFrame(table))
    if not rows:
        raise DataError(f"{cache_path}: no scans")
    return pd.concat(rows, ignore_index=True)
