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

The estimator is a cascade of two such regressions (``AcquisitionCascade``, ``fit_cascade``). The
causal baseline takes in a long event's own frames, so the later frames of a long contact loss or
rapid sweep stop standing out. Stage 1, the regression above, decides which frames a second, held
baseline leaves out (P(event) >= ``hold_probability``); stage 2 reads each frame's diagnostics
against both baselines (``CASCADE_INPUTS``). Stage 2 is trained on the held baseline that stage 1's
out-of-fold scores make (folds of whole subjects), so it learns from stage 1's real mistakes; stage 1
never reads the held baseline, so a frame flagged by mistake cannot keep the next ones flagged
(chosen by subject-grouped cross-validation on train: docs/experiments.md). A third regression, the cause stage, reads the
same inputs as stage 2 and names the cause of a frame that has one (``fit_cause``): the operator
prompts of ``ultrasodm.hitl.prompts`` come from it.

With ``spline_knots`` > 0 each standardised input first goes through a cubic B-spline basis
(``spline_basis``: uniform knots over the input's training range, constant beyond it), so the
regression is additive but not linear in each diagnostic: a 3x speed and a 1.3x speed are not
just more and less of one thing, and a frame can be suspect for being too dark or too bright
(docs/experiments.md, ``spline_knots``). The basis is written here in numpy (the Cox-de Boor
recursion; tested equal to scikit-learn's ``SplineTransformer`` with constant extrapolation) so that
the saved classifier scores frames without scikit-learn, as the streaming loop needs.

It is fitted on the TRAIN split's frames and their simulator event codes only (the model's training
frames: no model output is needed, so nothing of validation or test enters the fit). It reads
simulator labels, so it never gates the poses: it is scored beside the label-free estimators,
decides which frames get a prompt (its own thresholds, calibrated on validation:
``hitl.uncertainty_jobs.prompt_gate``) and names their cause; the test split is only scored.
The inputs are ratios and logs of ratios to the causal baseline (and the flow in mm), so they do not
depend on the image or flow resolution. Every estimator's frame 0 scores 0 (the reference frame).

The fitted cascade is saved as plain JSON (``save_classifier``: per stage the input names, the
scaler's means and scales, the coefficients and intercepts; the diagnostics' history and
``hold_probability``; no pickle) next to the gate's thresholds, and ``load_classifier`` gives back an
:class:`AcquisitionCascade` (of :class:`AcquisitionClassifier` stages; a two-stage file of an
earlier version without the cause stage, a single-stage one as one classifier) that scores frames
with numpy alone: the streaming safety loop (``ultrasodm.hitl.stream``) gates and prompts on it."""

from __future__ import annotations

import json
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any, Mapping

import h5py
import numpy as np
import pandas as pd

from ultrasodm.core.errors import DataError
from ultrasodm.core.utils import write_json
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
    y = table["event"].to_numpy(dtype=np.int64)
    if not _has_both_classes(y):
        raise DataError(f"{source}: the acquisition estimator needs event-free frames and frames with events")
    return _fit_logistic(design_matrix(table), y, seed, C, spline_knots)


def _has_both_classes(y: np.ndarray) -> bool:
    """Event codes a classifier can be fitted on: all known (>= 0), some event-free, some events."""
    return not (y < 0).any() and (y == 0).any() and (y > 0).any()


def _fit_logistic(x: np.ndarray, y: np.ndarray, seed: int, C: float, spline_knots: int, class_weight="balanced"):
    from sklearn.linear_model import LogisticRegression
    from sklearn.pipeline import make_pipeline
    from sklearn.preprocessing import StandardScaler

    steps = [StandardScaler()] + ([SplineFeatures(int(spline_knots))] if spline_knots else [])
    model = make_pipeline(
        *steps,
        LogisticRegression(C=float(C), class_weight=class_weight, max_iter=5000, random_state=int(seed)),
    )
    return model.fit(x, y)


def _no_event_complement(model, x: np.ndarray) -> np.ndarray:
    proba = model.predict_proba(x)
    return 1.0 - proba[:, list(model.classes_).index(0)]


def failure_probability(model, rel: Mapping[str, np.ndarray]) -> np.ndarray:
    """1 - P(no event) of every frame (the estimator's score); ``model`` a classifier of ``INPUTS``
    or an :class:`AcquisitionCascade`."""
    if isinstance(model, AcquisitionCascade):
        return model.failure_probability(rel)
    return _no_event_complement(model, design_matrix(rel))


def subject_folds(keys: np.ndarray, n_folds: int) -> list[np.ndarray]:
    """Row masks of ``n_folds`` folds of whole subjects (the part of a scan key before ``__``),
    dealt round-robin over the sorted subjects; fewer folds when there are fewer subjects."""
    subjects = np.array([str(k).partition("__")[0] for k in keys])
    names = sorted(set(subjects))
    k = min(int(n_folds), len(names))
    return [np.isin(subjects, names[i::k]) for i in range(k)]


def fit_cascade(
    table: pd.DataFrame,
    seed: int = 0,
    C: float = 1.0,
    source: str = "training frames",
    spline_knots: int = 0,
    hold_probability: float = 0.5,
    n_folds: int = 6,
    history: int = 30,
    cause_codes: tuple[int, ...] = (),
):
    """The stages of the cascade, fitted on ``table`` (a ``diagnostic_table``): (stage 1, stage 2,
    the cause stage, what the fit saw).

    Stage 1 is ``fit_classifier``. Stage 2 learns from the held baseline as it will be at run time,
    mistakes included: the frames it leaves out are those that stage 1, fitted without the frame's
    subject (``subject_folds``), gives P(event) >= ``hold_probability``. A fold whose other subjects
    hold no events (tiny data) is scored by the stage 1 of every subject instead.

    The cause stage (None without ``cause_codes``, or without frames of them) names the cause of a
    frame that has one: a regression of the event code on the same inputs as stage 2 (so the same
    held baseline, mistakes included), fitted on the frames whose code is one of ``cause_codes``
    alone and without class weights, so that it weighs the causes as they come (``fit_cause``).
    What the fit saw: ``folds``, ``folds_out_of_fold`` (those scored out of fold),
    ``held_out_share`` (the share of the training frames the held baseline left out) and
    ``cause_frames`` (the frames of each cause)."""
    stage1 = fit_classifier(table, seed, C, source, spline_knots)
    x = design_matrix(table)
    out_of_fold = _no_event_complement(stage1, x)
    folds = subject_folds(table["key"].to_numpy(), n_folds)
    y = table["event"].to_numpy(dtype=np.int64)
    n_own = 0
    for held_out in folds if len(folds) > 1 else []:
        rest = ~held_out
        if not _has_both_classes(y[rest]):
            continue
        # whole subjects left out, so the rows of a scan stay together: x's rows are the fold's design
        fold_model = _fit_logistic(x[rest], y[rest], seed, C, spline_knots)
        out_of_fold[held_out] = _no_event_complement(fold_model, x[held_out])
        n_own += 1
    include = out_of_fold < float(hold_probability)
    held = held_features(table, include, history)
    x2 = cascade_design(table, held)
    stage2 = _fit_logistic(x2, y, seed, C, spline_knots)
    fit = {"folds": len(folds), "folds_out_of_fold": n_own, "held_out_share": float(1.0 - include.mean())}
    cause = None
    if cause_codes:
        cause = fit_cause(x2, y, cause_codes, seed, C, spline_knots)
        fit["cause_frames"] = {str(int(c)): int((y == c).sum()) for c in cause_codes}
    return stage1, stage2, cause, fit


def fit_cause(x: np.ndarray, y: np.ndarray, cause_codes: tuple[int, ...], seed: int, C: float, spline_knots: int):
    """The cause stage of ``fit_cascade`` on its stage-2 design ``x`` and event codes ``y``: a
    fitted pipeline; when the frames hold one cause alone, an :class:`AcquisitionClassifier` of
    that one class (it names it always); None when they hold none (tiny data: no cause to learn).

    Without class weights: stage 2 weighs the classes alike, to find the rare ones among the many
    event-free frames, but a cause named for a flagged frame is right as often as the causes it
    tells apart come; balanced weights named many a rapid sweep a slip (subject-grouped
    cross-validation on train: docs/experiments.md, ``hitl.prompts.generator``)."""
    rows = np.isin(y, np.asarray(cause_codes, dtype=np.int64))
    present = sorted({int(c) for c in y[rows]})
    if not present:
        return None
    if len(present) == 1:
        n = x.shape[1]
        return AcquisitionClassifier(
            CASCADE_INPUTS, np.array(present), np.zeros(n), np.ones(n), np.zeros((1, n)), np.zeros(1)
        )
    return _fit_logistic(x[rows], y[rows], seed, C, spline_knots, class_weight=None)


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
CASCADE_FORMAT = "ultrasodm.acquisition-classifier/4"  # /4: AcquisitionCascade with its cause stage
_FORMAT_TWO_STAGES = "ultrasodm.acquisition-classifier/3"  # /3: the cascade before the cause stage, still read
_FORMAT_LINEAR = "ultrasodm.acquisition-classifier/1"  # files before it: linear, still read


@dataclass(frozen=True)
class AcquisitionClassifier:
    """A fitted classifier as numbers: standardise with ``mean`` / ``scale``, expand by the spline
    basis when ``n_knots`` > 0 (range ``lo`` / ``hi`` per input), then a logistic (one row of
    ``coef``: two classes, scikit-learn's binary form) or softmax regression. It has
    the ``classes_`` / ``predict_proba`` of the scikit-learn pipeline, so ``failure_probability``
    and ``scan_scores`` take either. A classifier of one class (the cascade's cause stage on
    frames of one cause) gives it probability 1."""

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
        if len(self.classes_) == 1:  # a cause stage fitted on frames of one cause: that one, always
            return np.ones((len(x), 1))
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


def as_classifier(
    model, history: int, fit: Mapping[str, Any] | None = None, inputs: tuple[str, ...] = INPUTS
) -> AcquisitionClassifier:
    """The numbers of a ``fit_classifier`` pipeline (scaler, [spline basis,] logistic regression)
    whose design has the columns ``inputs``."""
    scaler, logreg = model[0], model[-1]
    basis = model[1] if len(model) == 3 else None
    return AcquisitionClassifier(
        inputs=tuple(inputs),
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


@dataclass(frozen=True)
class AcquisitionCascade:
    """The acquisition estimator: stage 1 (a classifier of ``INPUTS``) decides which frames the held
    baseline leaves out (P(event) >= ``hold_probability``); stage 2 (a classifier of
    ``CASCADE_INPUTS``) scores each frame from both baselines. Scores relative diagnostics with their
    raw columns (``diagnostic_table``, ``diagnostics.relative_features``)."""

    stage1: AcquisitionClassifier
    stage2: AcquisitionClassifier
    hold_probability: float = 0.5
    fit: Mapping[str, Any] | None = None
    cause: AcquisitionClassifier | None = None  # names the cause of a flagged frame (``fit_cause``)

    @property
    def history(self) -> int:
        return self.stage1.history

    def held_diagnostics(self, rel: Mapping[str, np.ndarray]) -> dict[str, np.ndarray]:
        """The frames' diagnostics against the held baseline, which leaves out the frames stage 1
        finds suspect."""
        first = _no_event_complement(self.stage1, design_matrix(rel))
        return held_features(rel, first < self.hold_probability, self.history)

    def failure_probability(self, rel: Mapping[str, np.ndarray]) -> np.ndarray:
        return self.score_with_held(rel, self.held_diagnostics(rel))

    def score_with_held(self, rel: Mapping[str, np.ndarray], held: Mapping[str, np.ndarray]) -> np.ndarray:
        """Stage 2 of frames whose held diagnostics are known (the stream keeps its own)."""
        return _no_event_complement(self.stage2, cascade_design(rel, held))

    def cause_probabilities(self, rel: Mapping[str, np.ndarray], held: Mapping[str, np.ndarray]) -> np.ndarray:
        """(n, len(cause.classes_)): P(cause | the frame has one) of every frame, from its
        diagnostics against both baselines (``held``: ``held_diagnostics``, or the stream's)."""
        if self.cause is None:
            raise ValueError("this acquisition cascade has no cause stage")
        return self.cause.predict_proba(cascade_design(rel, held))


def as_cascade(stage1, stage2, history: int, hold_probability: float, fit=None, cause=None) -> AcquisitionCascade:
    """The numbers of the pipelines of ``fit_cascade`` (``cause``: its cause stage, or None)."""
    if isinstance(cause, AcquisitionClassifier):  # one cause: no pipeline
        cause = replace(cause, history=int(history), fit=dict(fit or {}))
    elif cause is not None:
        cause = as_classifier(cause, history, fit, CASCADE_INPUTS)
    return AcquisitionCascade(
        as_classifier(stage1, history, fit),
        as_classifier(stage2, history, fit, CASCADE_INPUTS),
        float(hold_probability),
        dict(fit or {}),
        cause,
    )


def _stage_json(clf: AcquisitionClassifier) -> dict:
    return {
        "inputs": list(clf.inputs),
        "classes": [int(c) for c in clf.classes_],
        "scaler": {"mean": clf.mean.tolist(), "scale": clf.scale.tolist()},
        "coef": clf.coef.tolist(),
        "intercept": clf.intercept.tolist(),
        "basis": None
        if not clf.n_knots
        else {
            "kind": "bspline",
            "degree": SPLINE_DEGREE,
            "n_knots": int(clf.n_knots),
            "lo": clf.lo.tolist(),
            "hi": clf.hi.tolist(),
        },
    }


def save_classifier(path, clf) -> None:
    """Write ``clf`` (a classifier, or an :class:`AcquisitionCascade`) as JSON (atomically:
    ``core.utils.write_json``)."""
    if isinstance(clf, AcquisitionCascade):
        write_json(
            path,
            {
                "format": CASCADE_FORMAT,
                "estimator": "acquisition",
                "history": int(clf.history),
                "hold_probability": float(clf.hold_probability),
                "fit": dict(clf.fit or {}),
                "stage1": _stage_json(clf.stage1),
                "stage2": _stage_json(clf.stage2),
                "cause": None if clf.cause is None else _stage_json(clf.cause),
            },
        )
        return
    write_json(
        path,
        {
            "format": FORMAT,
            "estimator": "acquisition",
            **_stage_json(clf),
            "history": int(clf.history),
            "fit": dict(clf.fit or {}),
        },
    )


def load_classifier(path) -> AcquisitionClassifier | AcquisitionCascade:
    """Read a file of ``save_classifier``; a missing, malformed or mismatched file raises DataError."""
    path = Path(path)
    try:
        obj = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise DataError(f"{path}: cannot read the acquisition classifier ({exc})") from None
    known = (CASCADE_FORMAT, _FORMAT_TWO_STAGES, FORMAT, _FORMAT_LINEAR)
    if not isinstance(obj, dict) or obj.get("format") not in known:
        raise DataError(f"{path}: not an acquisition classifier file (format {CASCADE_FORMAT} expected)")
    if obj["format"] in (FORMAT, _FORMAT_LINEAR):
        return _stage_from_json(obj, path, INPUTS, obj.get("history"), obj.get("fit"))
    try:
        hold = float(obj["hold_probability"])
        stages = obj["stage1"], obj["stage2"]
        cause = obj["cause"] if obj["format"] == CASCADE_FORMAT else None  # /4 names it, null or not
    except (KeyError, TypeError, ValueError) as exc:
        raise DataError(f"{path}: not a valid acquisition classifier ({exc!r} missing or malformed)") from None
    if not 0.0 < hold < 1.0:
        raise DataError(f"{path}: hold_probability {hold} is not in (0, 1)")
    history, fit = obj.get("history"), obj.get("fit")
    return AcquisitionCascade(
        _stage_from_json(stages[0], path, INPUTS, history, fit),
        _stage_from_json(stages[1], path, CASCADE_INPUTS, history, fit),
        hold,
        fit or {},
        None if cause is None else _stage_from_json(cause, path, CASCADE_INPUTS, history, fit, causes=True),
    )


def _stage_from_json(obj, path, inputs: tuple[str, ...], history, fit, causes: bool = False) -> AcquisitionClassifier:
    """One classifier of a classifier file, checked against the ``inputs`` this version gives it
    (``causes``: the cause stage, whose classes are event codes without the event-free 0)."""
    if not isinstance(obj, dict) or tuple(obj.get("inputs", ())) != inputs:
        got = obj.get("inputs") if isinstance(obj, dict) else obj
        raise DataError(f"{path}: classifier inputs {got} are not this version's {list(inputs)}")
    try:
        basis = obj.get("basis")
        if basis is not None and (basis.get("kind") != "bspline" or int(basis.get("degree", -1)) != SPLINE_DEGREE):
            raise ValueError(f"basis {basis.get('kind')} of degree {basis.get('degree')} is not a cubic bspline")
        clf = AcquisitionClassifier(
            inputs=inputs,
            classes_=np.asarray(obj["classes"], dtype=np.int64),
            mean=np.asarray(obj["scaler"]["mean"], dtype=np.float64),
            scale=np.asarray(obj["scaler"]["scale"], dtype=np.float64),
            coef=np.atleast_2d(np.asarray(obj["coef"], dtype=np.float64)),
            intercept=np.atleast_1d(np.asarray(obj["intercept"], dtype=np.float64)),
            history=int(history),
            fit=fit or {},
            n_knots=int(basis["n_knots"]) if basis else 0,
            lo=np.asarray(basis["lo"], dtype=np.float64) if basis else None,
            hi=np.asarray(basis["hi"], dtype=np.float64) if basis else None,
        )
    except (KeyError, TypeError, ValueError) as exc:
        raise DataError(f"{path}: not a valid acquisition classifier ({exc})") from None
    n, k = len(inputs), len(clf.classes_)
    rows = 1 if k <= 2 else k
    classes_ok = (0 not in clf.classes_ and k >= 1) if causes else (0 in clf.classes_ and k >= 2)
    if (
        clf.mean.shape != (n,)
        or clf.scale.shape != (n,)
        or clf.coef.shape != (rows, clf.n_features)
        or (clf.n_knots and (clf.n_knots < 2 or clf.lo.shape != (n,) or clf.hi.shape != (n,)))
        or clf.intercept.shape != (rows,)
        or not classes_ok
        or not all(np.isfinite(a).all() for a in (clf.mean, clf.scale, clf.coef, clf.intercept))
        or (clf.scale <= 0).any()
    ):
        raise DataError(
            f"{path}: acquisition classifier arrays do not fit {n} inputs and classes {[int(c) for c in clf.classes_]}"
        )
    return clf
