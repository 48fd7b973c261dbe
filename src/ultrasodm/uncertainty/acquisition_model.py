"""The fitted acquisition estimator as numbers (``ultrasodm.uncertainty.acquisition`` fits it):
:class:`AcquisitionClassifier` stages and the :class:`AcquisitionCascade`, saved as plain JSON
(``save_classifier``: per stage the input names, the scaler's means and scales, the coefficients and
intercepts; the diagnostics' history and ``hold_probability``; no pickle) and read back
(``load_classifier``; a two-stage file of an earlier version without the cause stage, a single-stage
one as one classifier). They score frames with numpy alone (``failure_probability``,
``scan_scores``, ``frame_scores``), as the streaming safety loop (``ultrasodm.hitl.stream``) needs."""

from __future__ import annotations

import json
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any, Mapping

import numpy as np
import pandas as pd

from ultrasodm.core.errors import DataError
from ultrasodm.core.utils import write_json
from ultrasodm.uncertainty.acquisition_features import (
    CASCADE_INPUTS,
    INPUTS,
    SPLINE_DEGREE,
    cascade_design,
    design_matrix,
    held_features,
    spline_basis,
)
from ultrasodm.uncertainty.diagnostics import relative_features


def _no_event_complement(model, x: np.ndarray) -> np.ndarray:
    proba = model.predict_proba(x)
    return 1.0 - proba[:, list(model.classes_).index(0)]


def failure_probability(model, rel: Mapping[str, np.ndarray]) -> np.ndarray:
    """1 - P(no event) of every frame (the estimator's score); ``model`` a classifier of ``INPUTS``
    or an :class:`AcquisitionCascade`."""
    if isinstance(model, AcquisitionCascade):
        return model.failure_probability(rel)
    return _no_event_complement(model, design_matrix(rel))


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
