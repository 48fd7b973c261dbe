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

The modules beside this one: ``acquisition_features`` (the inputs and their designs, the spline
basis, ``diagnostic_table``) and ``acquisition_model`` (the fitted cascade as numbers, saved as
plain JSON and scored with numpy alone, as the streaming safety loop needs)."""

from __future__ import annotations

import numpy as np
import pandas as pd

from ultrasodm.core.errors import DataError
from ultrasodm.uncertainty.acquisition_features import (
    CASCADE_INPUTS,
    SplineFeatures,
    cascade_design,
    design_matrix,
    held_features,
)
from ultrasodm.uncertainty.acquisition_model import AcquisitionClassifier, _no_event_complement
from ultrasodm.uncertainty.folds import subject_folds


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
    # here, not at the top: scikit-learn loads only for the callers that need it
    from sklearn.linear_model import LogisticRegression
    from sklearn.pipeline import make_pipeline
    from sklearn.preprocessing import StandardScaler

    steps = [StandardScaler()] + ([SplineFeatures(int(spline_knots))] if spline_knots else [])
    model = make_pipeline(
        *steps,
        LogisticRegression(C=float(C), class_weight=class_weight, max_iter=5000, random_state=int(seed)),
    )
    return model.fit(x, y)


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
