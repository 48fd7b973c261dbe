"""Step ``compare_estimators`` of rule ``calibrate_uncertainty`` (one job per variant, after every
seed's ``predict_uncertainty``): the uncertainty estimators of one variant compared on the same
frames (``ultrasodm.uncertainty.estimators``), the choice of the gate's estimator on VALIDATION,
and the gate files that carry its scores to the rest of the HITL stage.

Inputs: the MC-dropout predictions of every seed on the validation and test splits
(``results/uncertainty/{variant}/seed{s}/{split}.h5``: mu, sigma^2 and, for a heteroscedastic
variant, the aleatoric variance) and the two caches (ground truth); for the ``acquisition``
estimator (``ultrasodm.uncertainty.acquisition``) also the train cache and the three splits' flow: its
classifier is fitted on the train split's frames and events, then scores validation and test. Outputs:

- ``results/uncertainty/{variant}/estimators.json``: per split, estimator and seed the metrics
  (AUROC for the worst-decile frames, Spearman, reliability table), the per-estimator mean / SD
  over seeds, and ``chosen``;
- ``results/uncertainty/{variant}/seed{s}/gate_{split}.h5``: the layout of the MC-dropout file with
  ``sigma2`` = the chosen estimator's score and every estimator's ``score_<name>`` beside it
  (root attrs ``estimator``, ``variant``, ``seed``, ``split``); calibration, prompts, reacquisition
  and the report's figures read these, so all of them show the chosen estimator;
- with the acquisition estimator, ``results/uncertainty/{variant}/acquisition.json``: its fitted
  classifier (``ultrasodm.uncertainty.acquisition.save_classifier``), which the streaming safety loop
  (``ultrasodm.hitl.stream``) loads to score frames as they arrive.
"""

from __future__ import annotations

import sys
from typing import Any, Mapping

import h5py
import numpy as np
import pandas as pd

from ultrasodm.core.errors import DataError
from ultrasodm.core.utils import atomic_path, set_threads, write_json
from ultrasodm.hitl.frames import frame_table
from ultrasodm.hitl.prompts import PROMPT_OF_CAUSE
from ultrasodm.predict.mc import read_uncertainty_predictions
from ultrasodm.uncertainty.acquisition import fit_cascade
from ultrasodm.uncertainty.acquisition_features import diagnostic_table
from ultrasodm.uncertainty.acquisition_model import as_cascade, save_classifier
from ultrasodm.uncertainty.acquisition_model import scan_scores as acquisition_scan_scores
from ultrasodm.uncertainty.error_model import (
    DIAGNOSTIC_FEATURES,
    cross_fit,
    feature_matrix,
    fit_error_model,
    save_error_model,
)
from ultrasodm.uncertainty.estimators import (
    LABEL_FREE,
    MODEL_ESTIMATORS,
    PAPER_ESTIMATOR,
    available_estimators,
    choose_estimator,
    estimator_metrics,
    scan_scores,
)
from ultrasodm.uncertainty.folds import subject_folds

SPLITS = ("val", "test")


def _is_heteroscedastic(runs) -> bool:
    has = [all("aleatoric" in p for p in r.values()) for r in runs]
    if any(has) and not all(has):
        raise DataError("some seeds' predictions carry an aleatoric variance and some do not")
    return bool(has and all(has))


def compare_estimators_job(
    cfg: Mapping[str, Any],
    variant: str,
    preds: Mapping[str, Mapping[str, str]],
    caches: Mapping[str, str],
    report_out,
    gate_outs: Mapping[str, Mapping[str, str]],
    threads: int = 1,
    train_cache=None,
    flows: Mapping[str, str] | None = None,
    classifier_out=None,
    error_model_out=None,
) -> dict:
    """``preds[split][seed]`` MC-dropout prediction files, ``caches[split]`` cache files,
    ``gate_outs[split][seed]`` the gate files to write; ``train_cache`` and ``flows[split]`` (train,
    val, test) for the acquisition estimator (without them it is not a candidate), whose fitted
    classifier goes to ``classifier_out`` (JSON); the flows also give the error model its
    diagnostics, and its fitted model goes to ``error_model_out``. Returns the report
    (estimators.json)."""
    set_threads(threads)
    ecfg = cfg["uncertainty"]["estimators"]
    q, n_bins = float(ecfg["worst_quantile"]), int(cfg["uncertainty"]["calibration"]["n_bins"])
    seeds = list(preds["val"])
    if list(preds["test"]) != seeds:
        raise DataError(f"variant {variant}: validation seeds {seeds} and test seeds {list(preds['test'])} differ")
    runs = {split: [read_uncertainty_predictions(preds[split][s]) for s in seeds] for split in SPLITS}
    hetero = _is_heteroscedastic(runs["val"] + runs["test"])
    acquisition = train_cache is not None and flows is not None
    names = available_estimators(ecfg["candidates"], len(seeds), hetero, acquisition, diagnostics=flows is not None)
    # the frame diagnostics of each split, computed once: both the error model and the cascade read them
    diag = {}
    if flows is not None and ({"error_model", "acquisition"} & set(names)):
        history = int(cfg["hitl"]["prompts"]["history"])
        diag = {split: diagnostic_table(caches[split], flows[split], history) for split in SPLITS}
    acq_scores = _acquisition_scores(cfg, train_cache, flows, diag) if "acquisition" in names else {}
    # each seed's frames with their errors, read once (key, frame, sigma2, error_mm, event, ...)
    tables = {(split, seed): frame_table(preds[split][seed], caches[split]) for split in SPLITS for seed in seeds}
    err_scores = (
        _error_model_scores(ecfg["error_model"], tables, preds, diag, seeds, error_model_out, history)
        if "error_model" in names
        else {}
    )
    if not names:
        names = [PAPER_ESTIMATOR]  # nothing else is possible: the paper's estimator is always there
    metrics: dict[str, dict[str, list]] = {split: {n: [] for n in names} for split in SPLITS}
    scores: dict[tuple[str, str], dict] = {}
    for split in SPLITS:
        for i, seed in enumerate(seeds):
            table = tables[(split, seed)]
            keys = list(dict.fromkeys(table["key"]))
            try:
                per_est = scan_scores(runs[split], i, [n for n in names if n in MODEL_ESTIMATORS])
            except ValueError as exc:
                raise DataError(f"{preds[split][seed]}: {exc}") from None
            if acq_scores:
                per_est["acquisition"] = _matched(acq_scores[split], runs[split][i], preds[split][seed])
            if err_scores:
                per_est["error_model"] = _matched(err_scores[split][seed], runs[split][i], preds[split][seed])
            per_est = {n: per_est[n] for n in names}  # the candidates' order
            scores[(split, seed)] = per_est
            err = table["error_mm"].to_numpy()
            events = table["event"].to_numpy()
            events = events if (events >= 0).all() else None
            for name in names:
                s = np.concatenate([per_est[name][k][1:] for k in keys])  # the table's frame order
                metrics[split][name].append({"seed": int(seed), **estimator_metrics(s, err, q, n_bins, events)})
    # the gate's estimator: the best label-free one on validation (the cascade reads simulator
    # labels; it is scored beside them and names the causes of the prompts)
    gate_names = [n for n in names if n in LABEL_FREE] or [PAPER_ESTIMATOR]
    chosen = choose_estimator({n: metrics["val"][n] for n in gate_names if n in metrics["val"]}, ecfg["select"])
    report = {
        "variant": variant,
        "seeds": [int(s) for s in seeds],
        "heteroscedastic": hetero,
        "criterion": ecfg["select"],
        "worst_quantile": q,
        "estimators": names,
        "paper": PAPER_ESTIMATOR,
        "chosen": chosen,
        "splits": metrics,
        "summary": summary_rows(metrics, chosen),
    }
    if err_scores:
        report["error_model"] = err_scores["fit"]
    elif error_model_out is not None:
        raise DataError(f"{error_model_out}: asked for, but the error model is no candidate of {variant}")
    if acq_scores:
        report["acquisition"] = acq_scores["fit"]
        if classifier_out is not None:
            save_classifier(classifier_out, acq_scores["classifier"])
    elif classifier_out is not None:
        raise DataError(f"{classifier_out}: asked for, but the acquisition estimator is no candidate of {variant}")
    write_json(report_out, report)
    for (split, seed), per_est in scores.items():
        _write_gate_file(gate_outs[split][seed], runs[split][seeds.index(seed)], per_est, chosen, variant, seed, split)
    print(
        f"estimators {variant}: chosen {chosen} by validation {ecfg['select']}; "
        + ", ".join(
            f"{r['estimator']} {r['split']} {r['auroc_worst_mean']}"
            for r in report["summary"]
            if r["auroc_worst_mean"] is not None
        ),
        file=sys.stderr,
    )
    return report


def summary_rows(metrics: Mapping[str, Mapping[str, list]], chosen: str) -> list[dict]:
    """One row per (split, estimator): mean and SD over seeds of AUROC (worst) and Spearman."""
    rows = []
    for split, per_est in metrics.items():
        for name, per_seed in per_est.items():
            row = {"split": split, "estimator": name, "chosen": name == chosen, "seeds": len(per_seed)}
            for m in ("auroc_worst", "spearman", "auroc_flag", "auroc_event"):
                vals = [r[m] for r in per_seed if r.get(m) is not None]
                row[f"{m}_mean"] = float(np.mean(vals)) if vals else None
                row[f"{m}_sd"] = float(np.std(vals, ddof=1)) if len(vals) > 1 else (0.0 if vals else None)
            rows.append(row)
    return rows


def _error_model_scores(ecfg: Mapping[str, Any], frame_tables, preds, diag, seeds, model_out, history: int) -> dict:
    """The label-free error model (``ultrasodm.uncertainty.error_model``) of one variant, from
    each seed's ``frame_tables[(split, seed)]`` and the splits' diagnostics ``diag``:
    ``{split: {seed: {key: (N,) score}}}``; validation frames get their out-of-fold (subject folds)
    scores, test frames those of the model fitted on every validation frame of every seed, which
    ``model_out`` receives."""
    tables = {
        split: [_with_diagnostics(frame_tables[(split, s)], diag[split], preds[split][s]) for s in seeds]
        for split in SPLITS
    }
    val = pd.concat(tables["val"], ignore_index=True)
    windows = ecfg["context_windows"]
    x_val = np.concatenate([feature_matrix(t, windows) for t in tables["val"]])
    oof = cross_fit(x_val, val["error_mm"].to_numpy(), val["key"].to_numpy(), ecfg)
    model = fit_error_model(
        x_val, val["error_mm"].to_numpy(), ecfg, source=f"{len(seeds)} seeds' validation predictions"
    )
    # what scoring a new scan needs besides the features: the diagnostics' baseline history
    model.fit.update(
        folds=len(subject_folds(val["key"].to_numpy(), int(ecfg["folds"]))), config=dict(ecfg), history=int(history)
    )
    out: dict[str, Any] = {split: {} for split in SPLITS}
    bounds = np.cumsum([0] + [len(t) for t in tables["val"]])
    for i, seed in enumerate(seeds):
        out["val"][seed] = _per_scan(tables["val"][i], oof[bounds[i] : bounds[i + 1]])
        out["test"][seed] = _per_scan(tables["test"][i], model.score(feature_matrix(tables["test"][i], windows)))
    if model_out is not None:
        save_error_model(model_out, model)
    out["fit"] = model.fit
    return out


def _with_diagnostics(table: pd.DataFrame, diag: pd.DataFrame, path) -> pd.DataFrame:
    """A prediction's frame table with the split's diagnostics beside it (the same frames, in order)."""
    if len(table) != len(diag) or not (
        (table["key"].to_numpy() == diag["key"].to_numpy()).all()
        and (table["frame"].to_numpy() == diag["frame"].to_numpy()).all()
    ):
        raise DataError(f"{path}: its frames are not those of the split's diagnostics")
    extra = [c for c in DIAGNOSTIC_FEATURES if c not in table]
    return pd.concat([table.reset_index(drop=True), diag[extra].reset_index(drop=True)], axis=1)


def _per_scan(table: pd.DataFrame, score: np.ndarray) -> dict[str, np.ndarray]:
    """``{key: (N,) score}`` from per-row scores of frames t >= 1 (frame 0, the reference: 0)."""
    out = {}
    for key, idx in table.groupby("key", sort=False).indices.items():
        s = np.zeros(int(table["frame"].to_numpy()[idx].max()) + 1)
        s[table["frame"].to_numpy()[idx]] = score[idx]
        out[str(key)] = s
    return out


def _acquisition_scores(cfg: Mapping[str, Any], train_cache, flows: Mapping[str, str], diag) -> dict:
    """The acquisition cascade, with the cause stage the prompts name, fitted on the train split:
    its scores ``{split: {key: (N,)}}`` of validation and test, under ``fit`` what it was fitted on
    and under ``classifier`` its numbers (``acquisition.AcquisitionCascade``: what scored
    validation and test, and what is saved)."""
    acfg = cfg["uncertainty"]["estimators"]["acquisition"]
    history = int(cfg["hitl"]["prompts"]["history"])
    train = diagnostic_table(train_cache, flows["train"], history)
    knots = int(acfg.get("spline_knots", 0))
    hold = float(acfg["hold_probability"])
    stage1, stage2, cause, cascade_fit = fit_cascade(
        train,
        seed=int(acfg["seed"]),
        C=float(acfg["C"]),
        source=str(train_cache),
        spline_knots=knots,
        hold_probability=hold,
        n_folds=int(acfg["hold_folds"]),
        history=history,
        cause_codes=tuple(PROMPT_OF_CAUSE),  # the causes the operator prompts name
    )
    counts = train["event"].value_counts().sort_index()
    fit = {
        "split": "train",
        "frames": int(len(train)),
        "event_frames": {str(int(k)): int(v) for k, v in counts.items()},
        "C": float(acfg["C"]),
        "spline_knots": knots,
        "seed": int(acfg["seed"]),
        "history": history,
        "hold_probability": hold,
        **cascade_fit,
    }
    # the saved numbers score validation and test, so the file reproduces the gate files exactly
    clf = as_cascade(stage1, stage2, history, hold, fit, cause)
    out: dict[str, Any] = {split: acquisition_scan_scores(clf, diag[split]) for split in SPLITS}
    out["fit"], out["classifier"] = fit, clf
    return out


def _matched(by_key: Mapping[str, np.ndarray], run: Mapping[str, Mapping], path) -> dict[str, np.ndarray]:
    """The acquisition scores of the scans of one prediction file, checked against its frame counts."""
    out = {}
    for key, p in run.items():
        if key not in by_key or len(by_key[key]) != len(p["global_pred"]):
            raise DataError(f"{path}: scan {key} has no diagnostics of as many frames in the cache and flow")
        out[key] = by_key[key]
    return out


def _write_gate_file(path, run: Mapping[str, Mapping], per_est: Mapping, chosen: str, variant, seed, split) -> None:
    with atomic_path(path) as tmp, h5py.File(tmp, "w") as f:
        f.attrs.update(estimator=chosen, variant=variant, seed=int(seed), split=split)
        for key, p in run.items():
            g = f.create_group(f"scans/{key}")
            g["global_pred"] = p["global_pred"]
            if "local_params_pred" in p:
                g["local_params_pred"] = p["local_params_pred"]
            g["gate_score"] = per_est[chosen][key]
            for name, by_key in per_est.items():
                g[f"score_{name}"] = by_key[key]


def gate_estimator(path) -> str:
    """The estimator whose scores a gate file's ``sigma2`` holds (an MC-dropout file: the paper's)."""
    with h5py.File(path, "r") as f:
        return str(f.attrs.get("estimator", PAPER_ESTIMATOR))
