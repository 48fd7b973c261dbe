"""The ``acquisition`` uncertainty estimator: a classifier of acquisition failures on the frame
diagnostics, the event-aware score beside the model's own (MC dropout, ensemble, head).

The model estimators measure how unsure the network is of a pose; none of them looks at whether the
frame itself was acquired badly (lost contact, a slip, a fast sweep), and on the synthetic data the
pose error separates the injected event frames barely better than chance. This estimator scores
exactly that: per frame, the probability of an acquisition failure, ``1 - P(no event | x_t, x_{t-1})``,
from a multinomial logistic regression (scikit-learn, standardised inputs, balanced class weights) on
the causal relative diagnostics x_t of ``ultrasodm.uncertainty.diagnostics`` (each frame against the
median of the frames before it: no look-ahead, the same numbers offline and streaming), this frame's
and the one before it (``INPUTS``).

With ``spline_knots`` > 0 each standardised input first goes through a cubic B-spline basis
(``spline_basis``: uniform knots over the input's training range, constant beyond it), so the
regression is additive but not linear in each diagnostic: a 3x speed and a 1.3x speed are not
just more and less of one thing, and a frame can be suspect for being too dark or too bright. On
the default data (ba88632 run) that raised the test AUROC for event frames from 0.77 to 0.84 and the
gated prompt accuracy from 0.42 to 0.54 (config/README.md, ``spline_knots``). The basis is written here in numpy (the
Cox-de Boor recursion; tested equal to scikit-learn's ``SplineTransformer`` with constant extrapolation) so
that the saved classifier scores frames without scikit-learn, as the streaming loop needs.

It is fitted on the TRAIN split's frames and their simulator event codes only (the model's training
frames: no model output is needed, so nothing of validation or test enters the fit); the gate's
thresholds are calibrated on validation as for every estimator, and the test split is only scored.
The inputs are ratios and logs of ratios to the causal baseline (and the flow in mm), so they do not
depend on the image or flow resolution. Every estimator's frame 0 scores 0 (the reference frame).

The fitted classifier is saved as plain JSON (``save_classifier``: the input names, the scaler's
means and scales, the coefficients and intercepts, the diagnostics' history; no pickle) next to the
gate's thresholds, and ``load_classifier`` gives back an :class:`AcquisitionClassifier` that scores
frames with numpy alone: the streaming safety loop (``ultrasodm.hitl.stream``) gates on it."""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Mapping

import h5py
import numpy as np
import pandas as pd

from ultrasodm.core.errors import DataError
from ultrasodm.core.utils import write_json
from ultrasodm.uncertainty.diagnostics import relative_features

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
# its ratios shrink. Scratch on the 191fd7c run's data, 5 % false alarms on val: flagged frames of
# the events with a prompt val 0.755 -> 0.784, test 0.706 -> 0.824; 6-fold subject-grouped
# cross-validation on train: gated prompt accuracy 0.608 -> 0.645. The 7c7727d run, test: gated
# prompts 0.58 -> 0.68, rapid motion flagged 0.61 -> 0.86 (README).
PREVIOUS_PREFIX = "previous_"
INPUTS = FRAME_INPUTS + tuple(PREVIOUS_PREFIX + name for name in FRAME_INPUTS)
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
    first = np.zeros(len(x), dtype=bool)
    first[0] = True
    if scan_ids is not None:
        ids = np.asarray(scan_ids)
        first[1:] = ids[1:] != ids[:-1]
    out[first] = x[first]
    return out


def design_matrix(rel: Mapping[str, np.ndarray]) -> np.ndarray:
    """Relative diagnostics of consecutive frames from frame 1 (a dict, or a DataFrame of one or
    many scans, told apart by its ``key`` column) -> (n, len(INPUTS)): each frame's inputs, then
    its previous frame's (``previous_rows``)."""
    x = frame_design(rel)
    scan_ids = rel["key"] if isinstance(rel, pd.DataFrame) and "key" in rel.columns else None
    return np.hstack([x, previous_rows(x, None if scan_ids is None else scan_ids.to_numpy())])


def diagnostic_table(cache_path, flow_path, history: int = 30) -> pd.DataFrame:
    """key, frame (t >= 1), event and the relative diagnostics of every frame of a split."""
    from ultrasodm.data.preprocess import open_cache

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


def fit_classifier(
    table: pd.DataFrame, seed: int = 0, C: float = 1.0, source: str = "training frames", spline_knots: int = 0
):
    """Multinomial logistic regression of the event code on ``design_matrix(table)`` (a fitted
    scikit-learn pipeline: scaler, [spline basis with ``spline_knots`` > 0,] regression).
    ``source`` names the data in the error raised when it has no events."""
    from sklearn.linear_model import LogisticRegression
    from sklearn.pipeline import make_pipeline
    from sklearn.preprocessing import StandardScaler

    y = table["event"].to_numpy(dtype=np.int64)
    if (y < 0).any() or not (y == 0).any() or not (y > 0).any():
        raise DataError(f"{source}: the acquisition estimator needs event-free frames and frames with events")
    steps = [StandardScaler()] + ([SplineFeatures(int(spline_knots))] if spline_knots else [])
    model = make_pipeline(
        *steps,
        LogisticRegression(C=float(C), class_weight="balanced", max_iter=5000, random_state=int(seed)),
    )
    model.fit(design_matrix(table), y)
    return model


def failure_probability(model, rel: Mapping[str, np.ndarray]) -> np.ndarray:
    """1 - P(no event) of every frame (the estimator's score)."""
    proba = model.predict_proba(design_matrix(rel))
    classes = list(model.classes_)
    return 1.0 - proba[:, classes.index(0)]


def scan_scores(model, table: pd.DataFrame) -> dict[str, np.ndarray]:
    """``{key: (N,) score}`` of the scans of a ``diagnostic_table`` (frame 0 = 0, as every estimator)."""
    p = failure_probability(model, table)
    out = {}
    for key, idx in table.groupby("key", sort=False).indices.items():
        frames = table["frame"].to_numpy()[idx]
        s = np.zeros(int(frames.max()) + 1)
        s[frames] = p[idx]
        out[str(key)] = s
    return out


def frame_scores(model, frames: np.ndarray, flow: np.ndarray, pixel_mm, history: int) -> np.ndarray:
    """(N,) score of one scan from its frames (N, h, w) at model resolution and flow (N-1, 2, h, w)
    in pixels (frame 0 = 0): what ``scan_scores`` gives a cached scan, for frames the pipeline has
    not cached (the re-rendered scans of the reacquisition)."""
    rel = relative_features(frames, np.asarray(flow, dtype=np.float32), history=history, pixel_mm=pixel_mm)
    p = failure_probability(model, {k: v[1:] for k, v in rel.items()})
    return np.r_[0.0, p]


# --------------------------------------------------------------------------- the saved classifier
FORMAT = "ultrasodm.acquisition-classifier/2"  # /2: the optional spline basis ("basis")
_FORMAT_LINEAR = "ultrasodm.acquisition-classifier/1"  # files before it: linear, still read


@dataclass(frozen=True)
class AcquisitionClassifier:
    """A fitted classifier as numbers: standardise with ``mean`` / ``scale``, expand by the spline
    basis when ``n_knots`` > 0 (range ``lo`` / ``hi`` per input), then a logistic (one row of
    ``coef``: two classes, scikit-learn's binary form) or softmax regression. It has
    the ``classes_`` / ``predict_proba`` of the scikit-learn pipeline, so ``failure_probability``
    and ``scan_scores`` take either."""

    inputs: tuple[str, ...]
    classes_: np.ndarray  # (n_classes,) event codes
    mean: np.ndarray  # (n_inputs,)
    scale: np.ndarray  # (n_inputs,)
    coef: np.ndarray  # (1 or n_classes, n_inputs)
    intercept: np.ndarray  # (1 or n_classes,)
    history: int = 30  # frames of the causal baseline of the diagnostics it was fitted on
    fit: Mapping[str, Any] | None = None  # what it was fitted on (documentation only)
    n_knots: int = 0  # 0: linear in the standardised inputs
    lo: np.ndarray | None = None  # (n_inputs,) the spline range, standardised units
    hi: np.ndarray | None = None

    @property
    def n_features(self) -> int:
        """Columns the regression sees."""
        return len(self.inputs) * (self.n_knots + SPLINE_DEGREE - 1 if self.n_knots else 1)

    def predict_proba(self, x: np.ndarray) -> np.ndarray:
        z = (np.asarray(x, dtype=np.float64) - self.mean) / self.scale
        if self.n_knots:
            z = spline_basis(z, self.lo, self.hi, self.n_knots)
        z = z @ self.coef.T + self.intercept
        if self.coef.shape[0] == 1:  # binary: P(class 1) = sigmoid(z)
            p1 = 1.0 / (1.0 + np.exp(-z[:, 0]))
            return np.column_stack([1.0 - p1, p1])
        z = z - z.max(axis=1, keepdims=True)
        e = np.exp(z)
        return e / e.sum(axis=1, keepdims=True)


def as_classifier(model, history: int, fit: Mapping[str, Any] | None = None) -> AcquisitionClassifier:
    """The numbers of a ``fit_classifier`` pipeline (scaler, logistic regression)."""
    scaler, logreg = model[0], model[-1]
    basis = model[1] if len(model) == 3 else None
    return AcquisitionClassifier(
        inputs=INPUTS,
        classes_=np.asarray(logreg.classes_, dtype=np.int64),
        mean=np.asarray(scaler.mean_, dtype=np.float64),
        scale=np.asarray(scaler.scale_, dtype=np.float64),
        coef=np.asarray(logreg.coef_, dtype=np.float64),
        intercept=np.asarray(logreg.intercept_, dtype=np.float64),
        history=int(history),
        fit=dict(fit or {}),
        n_knots=int(basis.n_knots) if basis is not None else 0,
        lo=np.asarray(basis.lo_, dtype=np.float64) if basis is not None else None,
        hi=np.asarray(basis.hi_, dtype=np.float64) if basis is not None else None,
    )


def save_classifier(path, clf: AcquisitionClassifier) -> None:
    """Write ``clf`` as JSON (atomically: ``core.utils.write_json``)."""
    write_json(
        path,
        {
            "format": FORMAT,
            "estimator": "acquisition",
            "inputs": list(clf.inputs),
            "classes": [int(c) for c in clf.classes_],
            "scaler": {"mean": clf.mean.tolist(), "scale": clf.scale.tolist()},
            "coef": clf.coef.tolist(),
            "intercept": clf.intercept.tolist(),
            "history": int(clf.history),
            "fit": dict(clf.fit or {}),
            "basis": None
            if not clf.n_knots
            else {
                "kind": "bspline",
                "degree": SPLINE_DEGREE,
                "n_knots": int(clf.n_knots),
                "lo": clf.lo.tolist(),
                "hi": clf.hi.tolist(),
            },
        },
    )


def load_classifier(path) -> AcquisitionClassifier:
    """Read a file of ``save_classifier``; a missing, malformed or mismatched file raises DataError."""
    path = Path(path)
    try:
        obj = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise DataError(f"{path}: cannot read the acquisition classifier ({exc})") from None
    if not isinstance(obj, dict) or obj.get("format") not in (FORMAT, _FORMAT_LINEAR):
        raise DataError(f"{path}: not an acquisition classifier file (format {FORMAT} expected)")
    if tuple(obj.get("inputs", ())) != INPUTS:
        raise DataError(f"{path}: classifier inputs {obj.get('inputs')} are not this version's {list(INPUTS)}")
    try:
        basis = obj.get("basis")
        if basis is not None and (basis.get("kind") != "bspline" or int(basis.get("degree", -1)) != SPLINE_DEGREE):
            raise ValueError(f"basis {basis.get('kind')} of degree {basis.get('degree')} is not a cubic bspline")
        clf = AcquisitionClassifier(
            inputs=INPUTS,
            classes_=np.asarray(obj["classes"], dtype=np.int64),
            mean=np.asarray(obj["scaler"]["mean"], dtype=np.float64),
            scale=np.asarray(obj["scaler"]["scale"], dtype=np.float64),
            coef=np.atleast_2d(np.asarray(obj["coef"], dtype=np.float64)),
            intercept=np.atleast_1d(np.asarray(obj["intercept"], dtype=np.float64)),
            history=int(obj["history"]),
            fit=obj.get("fit") or {},
            n_knots=int(basis["n_knots"]) if basis else 0,
            lo=np.asarray(basis["lo"], dtype=np.float64) if basis else None,
            hi=np.asarray(basis["hi"], dtype=np.float64) if basis else None,
        )
    except (KeyError, TypeError, ValueError) as exc:
        raise DataError(f"{path}: not a valid acquisition classifier ({exc})") from None
    n, k = len(INPUTS), len(clf.classes_)
    rows = 1 if k == 2 else k
    if (
        clf.mean.shape != (n,)
        or clf.scale.shape != (n,)
        or clf.coef.shape != (rows, clf.n_features)
        or (clf.n_knots and (clf.n_knots < 2 or clf.lo.shape != (n,) or clf.hi.shape != (n,)))
        or clf.intercept.shape != (rows,)
        or 0 not in clf.classes_
        or not all(np.isfinite(a).all() for a in (clf.mean, clf.scale, clf.coef, clf.intercept))
        or (clf.scale <= 0).any()
    ):
        raise DataError(f"{path}: acquisition classifier arrays do not fit {n} inputs and classes {list(clf.classes_)}")
    return clf
