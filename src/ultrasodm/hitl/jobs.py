"""The jobs of the HITL rules (rules/hitl.smk): each reads its files, calls the pure functions of
this package and writes its outputs atomically. One function per rule."""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np
import pandas as pd

from ultrasodm.core.geometry import global_to_local
from ultrasodm.core.rulekit import step
from ultrasodm.core.utils import atomic_path, set_threads, write_json
from ultrasodm.hitl.intervals import (
    apply_scan_intervals,
    calibrate_scan_intervals,
    check_scales,
    interval_report,
    scan_table,
)
from ultrasodm.hitl.reacquisition import reacquired_local_error
from ultrasodm.uncertainty.calibration import local_point_error
from ultrasodm.uncertainty.conformal import SCALES
from ultrasodm.uncertainty.estimators import ACQUISITION
from ultrasodm.uncertainty.gate import Thresholds


def _write_csv(df: pd.DataFrame, path) -> None:
    with atomic_path(path) as tmp:
        df.to_csv(tmp, index=False)


def _track(cfg: Mapping[str, Any], rule: str, variant: str | None, seed: int | None):
    """An MLflow run of this job (a do-nothing tracker when the config has no tracking section)."""
    import contextlib

    from ultrasodm.core.tracking import RunTracker, tracked_run

    if not cfg.get("tracking"):
        return contextlib.nullcontext(RunTracker())
    name = rule if variant is None else f"{rule} {variant} seed{seed}"
    return tracked_run(
        cfg["tracking"],
        run_name=name,
        rule=rule,
        stage="hitl",
        dataset=cfg["data"]["name"],
        config=cfg,
        variant=variant,
        seed=seed,
    )


# --------------------------------------------------------------------------- predict_uncertainty
def predict_uncertainty_job(cfg: Mapping[str, Any], model_path, files, out_path, split: str, threads: int = 1) -> dict:
    """Step ``predict_uncertainty`` (rule ``calibrate_uncertainty``): MC-dropout sliding-window
    prediction of one split."""
    from ultrasodm.predict.mc import mc_predict_split

    unc, predict = cfg["uncertainty"], cfg["training"]["predict"]
    return mc_predict_split(
        model_path,
        files,
        out_path,
        k=unc["k"],
        seed=unc["seed"],
        passes_per_call=unc["passes_per_call"],
        window=predict.get("window") or cfg["training"]["curriculum"]["end"],
        stride=predict.get("stride", 1),
        batch_size=predict.get("batch_size", 16),
        device=cfg.get("device", "cpu"),
        threads=threads,
        split=split,
    )


# --------------------------------------------------------------------------- calibrate_uncertainty
def calibrate_uncertainty_job(
    cfg: Mapping[str, Any],
    variant: str,
    seed: int,
    val_pred,
    val_cache,
    test_pred,
    test_cache,
    thresholds_out,
    report_out,
    frames_out,
    threads: int = 1,
    mc_thresholds_out=None,
    extra_metrics: Mapping[str, float] | None = None,
    prompt_thresholds_out=None,
    intervals_out=None,
    scans_out=None,
) -> dict:
    """Step ``calibrate_uncertainty`` (rule ``calibrate_uncertainty``, once per seed after
    ``compare_estimators``): tau1, tau2 on the validation split, their evaluation on the test split
    (``ultrasodm.uncertainty.calibration``); per-frame test table with each frame's level.

    ``val_pred`` / ``test_pred`` are gate files (``ultrasodm.hitl.compare``: sigma2 = the chosen
    estimator's score) or MC-dropout files. With ``mc_thresholds_out``, the paper's MC-dropout
    sigma^2 (``score_mc_dropout`` of the gate files) is calibrated too: the thresholds that
    ``ultrasodm predict --mc --calibration`` (which computes MC-dropout sigma^2) needs.
    ``extra_metrics`` (e.g. every estimator's AUROC of this seed) go into the same MLflow run.
    ``prompt_thresholds_out`` receives the prompts' gate (``prompt_gate``); ``intervals_out`` and
    ``scans_out`` the trajectory intervals (``trajectory_intervals``), whose test coverage goes into
    the report."""
    from ultrasodm.hitl.compare import gate_estimator
    from ultrasodm.hitl.frames import frame_table
    from ultrasodm.uncertainty.calibration import calibrate, evaluate_thresholds
    from ultrasodm.uncertainty.estimators import PAPER_ESTIMATOR, auroc_worst
    from ultrasodm.uncertainty.gate import LEVEL_NAMES, gate_levels, level_shares, save_thresholds

    set_threads(threads)
    cal = cfg["uncertainty"]["calibration"]
    q = cfg["uncertainty"]["estimators"]["worst_quantile"]
    estimator = gate_estimator(val_pred)
    val = frame_table(val_pred, val_cache)
    test = frame_table(test_pred, test_cache)

    def fit(column: str, name: str, rule: Mapping[str, Any] = cal):
        th = calibrate(val[column].to_numpy(), val["error_mm"].to_numpy(), rule, events=val["event"].to_numpy())
        th.details.update(
            variant=variant,
            seed=int(seed),
            k=cfg["uncertainty"]["k"],
            estimator=name,
            validation_shares=level_shares(gate_levels(val[column], th.tau1, th.tau2)),
        )
        return th

    th = fit("sigma2", estimator)
    save_thresholds(thresholds_out, th)
    if prompt_thresholds_out is not None:
        save_thresholds(prompt_thresholds_out, prompt_gate(cfg, val, th, fit))
    if mc_thresholds_out is not None:
        column = f"score_{PAPER_ESTIMATOR}" if f"score_{PAPER_ESTIMATOR}" in val else "sigma2"
        save_thresholds(mc_thresholds_out, fit(column, PAPER_ESTIMATOR) if estimator != PAPER_ESTIMATOR else th)
    report = evaluate_thresholds(test["sigma2"].to_numpy(), test["error_mm"].to_numpy(), th, cal["n_bins"])
    report.update(
        variant=variant,
        seed=int(seed),
        split="test",
        estimator=estimator,
        worst_quantile=q,
        auroc_worst=auroc_worst(test["sigma2"].to_numpy(), test["error_mm"].to_numpy(), q),
    )
    if intervals_out is not None:
        report["intervals"] = trajectory_intervals(
            cfg, variant, seed, estimator, val_pred, val_cache, test_pred, test_cache, intervals_out, scans_out
        )
    write_json(report_out, report)
    test["level"] = [LEVEL_NAMES[c] for c in gate_levels(test["sigma2"], th.tau1, th.tau2)]
    test["estimator"] = estimator
    _write_csv(test, frames_out)
    with _track(cfg, "calibrate_uncertainty", variant, int(seed)) as tracker:
        tracker.log_metrics(
            {
                f"test_{k}": v
                for k, v in report.items()
                if k in ("auroc_unacceptable", "auroc_critical_error", "auroc_worst", "spearman_rho", "tau1", "tau2")
                and v is not None
            }
        )
        tracker.log_metrics({f"test_share_{k}": v for k, v in report["shares"].items()})
        tracker.log_metrics({k: v for k, v in (extra_metrics or {}).items() if v is not None})
        tracker.log_artifact(thresholds_out)
        tracker.log_artifact(report_out)
    print(
        f"calibrate {variant} seed{seed} ({estimator}): tau1 {th.tau1:.4g} tau2 {th.tau2:.4g}; test AUROC "
        f"{report['auroc_unacceptable']} Spearman {report['spearman_rho']}",
        file=sys.stderr,
    )
    return report


def trajectory_intervals(
    cfg: Mapping[str, Any],
    variant: str,
    seed,
    estimator: str,
    val_pred,
    val_cache,
    test_pred,
    test_cache,
    intervals_out,
    scans_out,
) -> dict:
    """Conformal intervals of each scan's FD and DE (``ultrasodm.hitl.intervals``): q per metric
    from the validation scans -> ``intervals_out`` (what ``ultrasodm predict`` applies); the test
    scans with their intervals -> ``scans_out`` (CSV). Returns the test coverage report."""
    icfg, evaluation = cfg["uncertainty"]["intervals"], cfg["evaluation"]
    val = scan_table(val_pred, val_cache, estimator, evaluation)
    check_scales(val, val_pred)
    calibration = calibrate_scan_intervals(val, float(icfg["alpha"]))
    write_json(
        intervals_out,
        {
            "variant": variant,
            "seed": int(seed),
            "estimator": estimator,
            "split": "val",
            "scales": SCALES,
            "metrics": calibration,
        },
    )
    test = apply_scan_intervals(scan_table(test_pred, test_cache, estimator, evaluation), calibration)
    _write_csv(test, scans_out)
    return interval_report(test, float(icfg["large_quantile"]))


def prompt_gate(cfg: Mapping[str, Any], val: pd.DataFrame, gate: Thresholds, fit) -> Thresholds:
    """The thresholds that decide which frames get an operator prompt. The gate (``gate``) says
    how far a frame's pose can be trusted; a prompt says what went wrong in the acquisition, and
    with ``hitl.prompts.gate: acquisition`` (synthetic data, the cascade among the candidates) it is
    the cascade's failure probability that decides, at most ``hitl.prompts.false_alarm_rates`` of
    the event-free validation frames (rule ``false_alarm``). Otherwise the gate's levels prompt.
    ``fit(column, name, calibration)``: the caller's calibration on the validation frames."""
    pcfg = cfg["hitl"]["prompts"]
    column = f"score_{ACQUISITION}"
    if pcfg["gate"] != ACQUISITION or column not in val:
        return gate
    rule = {**cfg["uncertainty"]["calibration"], "rule": "false_alarm", "false_alarm_rates": pcfg["false_alarm_rates"]}
    return fit(column, ACQUISITION, rule)


def predict_job(
    cfg: Mapping[str, Any],
    model_path,
    files: Mapping[str, Any],
    predictions_out: Mapping[str, Any],
    threads: int = 1,
) -> None:
    """Rule ``predict_uncertainty`` (one variant and seed): step ``predict_uncertainty`` of the
    validation and of the test split in one process (one start-up of torch); ``files`` /
    ``predictions_out`` keyed ``val``, ``test``."""
    for split in ("val", "test"):
        with step(f"predict_uncertainty {split}"):
            predict_uncertainty_job(cfg, model_path, files[split], predictions_out[split], split, threads=threads)


def uncertainty_job(
    cfg: Mapping[str, Any],
    variant: str,
    preds: Mapping[str, Mapping[str, Any]],
    caches: Mapping[str, Any],
    estimators_out,
    gate_outs: Mapping[str, Mapping[str, Any]],
    seed_outs: Mapping[str, Mapping[str, Any]],
    threads: int = 1,
    train_cache=None,
    flows: Mapping[str, Any] | None = None,
    classifier_out=None,
    error_model_out=None,
) -> dict:
    """Rule ``calibrate_uncertainty`` (one variant, all its seeds; the ensemble needs every seed's
    predictions): step ``compare_estimators`` (``ultrasodm.hitl.compare``: ``preds[split][seed]``
    MC-dropout files -> ``estimators_out`` and the gate files ``gate_outs[split][seed]``), then step
    ``calibrate_uncertainty`` of every seed on its gate files. ``seed_outs[name][seed]`` for name
    in ``thresholds``, ``mc_thresholds``, ``reports``, ``frames``; ``train_cache`` and
    ``flows[split]`` feed the acquisition estimator, ``classifier_out`` receives its fitted
    classifier (JSON); ``flows`` also feed the error model, ``error_model_out`` receives it. Returns the estimator comparison with the test report of each seed under
    ``calibration``."""
    from ultrasodm.hitl.compare import compare_estimators_job

    with step("compare_estimators"):
        comparison = compare_estimators_job(
            cfg,
            variant,
            preds,
            caches,
            estimators_out,
            gate_outs,
            threads=threads,
            train_cache=train_cache,
            flows=flows,
            classifier_out=classifier_out,
            error_model_out=error_model_out,
        )
    reports = {}
    for seed in preds["val"]:
        with step(f"calibrate_uncertainty seed{seed}"):
            reports[seed] = calibrate_uncertainty_job(
                cfg,
                variant,
                int(seed),
                gate_outs["val"][seed],
                caches["val"],
                gate_outs["test"][seed],
                caches["test"],
                seed_outs["thresholds"][seed],
                seed_outs["reports"][seed],
                seed_outs["frames"][seed],
                threads=threads,
                mc_thresholds_out=seed_outs["mc_thresholds"][seed],
                extra_metrics=estimator_metrics_of_seed(comparison, int(seed)),
                prompt_thresholds_out=seed_outs.get("prompt_thresholds", {}).get(seed),
                intervals_out=seed_outs.get("intervals", {}).get(seed),
                scans_out=seed_outs.get("scan_intervals", {}).get(seed),
            )
    return {**comparison, "calibration": reports}


def estimator_metrics_of_seed(comparison: Mapping[str, Any], seed: int) -> dict[str, float]:
    """``{split}_{metric}_{estimator}`` (AUROC for the worst frames, Spearman) of one seed from an
    estimator comparison (``compare_estimators_job``): the MLflow metrics of that seed's run."""
    out = {}
    for split, per_est in comparison["splits"].items():
        for name, rows in per_est.items():
            for row in rows:
                if row["seed"] == seed:
                    out.update({f"{split}_{m}_{name}": row[m] for m in ("auroc_worst", "spearman")})
    return out


def summarize_uncertainty_job(
    reports: Mapping[str, str],
    table_out,
    png_out,
    pdf_out,
    estimators: Sequence[str] = (),
    costs: Sequence[str] = (),
    estimators_out=None,
    risk_outs: Sequence[str] = (),
) -> pd.DataFrame:
    """Rule ``summarize_uncertainty``: one row per (variant, seed) test report of the calibrated gate
    plus the mean and SD over seeds; the table of every estimator (``estimators``: the variants'
    ``estimators.json``, with the streaming cost per frame of ``costs``: the estimator benchmark's
    JSON files) and the reliability diagram of every estimator (the gate's framed); without
    estimator comparisons, the gate's reliability figure alone (one curve per seed)."""
    from ultrasodm.hitl.figures import (
        estimator_reliability_figure,
        reliability_figure,
        risk_coverage_figure,
        save_figure,
    )

    loaded = {name: json.loads(Path(p).read_text()) for name, p in reports.items()}
    rows = []
    for name, rep in loaded.items():
        rows.append(
            {
                "variant": rep["variant"],
                "seed": rep["seed"],
                "estimator": rep.get("estimator", "mc_dropout"),
                "auroc_worst": rep.get("auroc_worst"),
                "n_frames": rep["n_frames"],
                "tau1": rep["tau1"],
                "tau2": rep["tau2"],
                "acceptable_error_mm": rep["acceptable_error_mm"],
                "critical_error_mm": rep["critical_error_mm"],
                "auroc_unacceptable": rep["auroc_unacceptable"],
                "auroc_critical_error": rep["auroc_critical_error"],
                "spearman_rho": rep["spearman_rho"],
                "gate_sensitivity": rep["gate_sensitivity"],
                "gate_specificity": rep["gate_specificity"],
                "selective_risk_ratio": rep.get("selective_risk_ratio"),
                **{
                    f"{m}_interval_{k}": rep["intervals"][m][k]
                    for m in rep.get("intervals", {})
                    for k in ("coverage", "adaptivity", "mean_width")
                },
                **{f"share_{k}": v for k, v in rep["shares"].items()},
                **{f"error_{k}_mm": v for k, v in rep["mean_error_by_level_mm"].items()},
            }
        )
    table = pd.DataFrame(rows)
    numeric = table.drop(columns=["variant", "seed", "estimator"]).apply(pd.to_numeric, errors="coerce")
    for stat in ("mean", "std"):
        agg = getattr(numeric.groupby(table["variant"]), stat)().reset_index()
        agg["seed"] = stat if stat == "mean" else "sd"
        agg["estimator"] = agg["variant"].map(dict(zip(table["variant"], table["estimator"])))
        table = pd.concat([table, agg], ignore_index=True)
    _write_csv(table, table_out)
    comparisons = {c["variant"]: c for c in (json.loads(Path(p).read_text()) for p in estimators)}
    if estimators_out is not None:
        _write_csv(estimator_table(comparisons, [json.loads(Path(p).read_text()) for p in costs]), estimators_out)
    if comparisons:
        by_variant: dict[str, list] = {}
        for r in loaded.values():
            by_variant.setdefault(r["variant"], []).append(r)
        fig = estimator_reliability_figure(comparisons, by_variant)
    else:
        variants = sorted({r["variant"] for r in loaded.values()})
        gates = sorted({r.get("estimator", "mc_dropout") for r in loaded.values()})
        fig = reliability_figure(
            {f"{r['variant']} seed {r['seed']}": r for r in loaded.values()},
            title=f"Reliability on the test split ({', '.join(variants)})",
            estimator=gates[0] if len(gates) == 1 else "the gate's estimator",
        )
    save_figure(fig, png_out, pdf_out)
    if risk_outs:
        with_curve = {f"{r['variant']} seed {r['seed']}": r for r in loaded.values() if "risk_coverage" in r}
        gates = sorted({r.get("estimator", "mc_dropout") for r in loaded.values()})
        save_figure(risk_coverage_figure(with_curve, gates[0] if len(gates) == 1 else "gate score"), *risk_outs)
    return table


def estimator_table(comparisons: Mapping[str, Mapping], costs: Sequence[Mapping] = ()) -> pd.DataFrame:
    """One row per (variant, estimator, split): AUROC for the worst frames and Spearman (mean, SD
    over seeds), whether it feeds the gate / is the paper's, and its measured streaming cost."""
    from ultrasodm.uncertainty.estimators import LABELS

    cost = {(c["variant"], e["estimator"]): e for c in costs for e in c["estimators"]}
    rows = []
    for variant, comp in comparisons.items():
        for r in comp["summary"]:
            c = cost.get((variant, r["estimator"]), {})
            rows.append(
                {
                    "variant": variant,
                    "estimator": r["estimator"],
                    "label": LABELS.get(r["estimator"], r["estimator"]),
                    "split": r["split"],
                    "gate": r["chosen"],
                    "paper": r["estimator"] == comp["paper"],
                    "seeds": r["seeds"],
                    "auroc_worst_mean": r["auroc_worst_mean"],
                    "auroc_worst_sd": r["auroc_worst_sd"],
                    "spearman_mean": r["spearman_mean"],
                    "spearman_sd": r["spearman_sd"],
                    "auroc_flag_mean": r.get("auroc_flag_mean"),
                    "auroc_flag_sd": r.get("auroc_flag_sd"),
                    "auroc_event_mean": r.get("auroc_event_mean"),
                    "selected_by": f"validation {comp['criterion']}",
                    "forward_passes_per_frame": c.get("forward_passes"),
                    "stream_ms_per_frame_p50": c.get("ms_per_frame_p50"),
                    "stream_ms_per_frame_p90": c.get("ms_per_frame_p90"),
                }
            )
    return pd.DataFrame(rows)


# --------------------------------------------------------------------------- evaluate_prompts
def evaluate_prompts_job(
    cfg: Mapping[str, Any],
    variant: str,
    seed: int,
    test_pred,
    test_cache,
    test_flow,
    thresholds_path,
    confusion_out,
    summary_out,
    frames_out,
    threads: int = 1,
    classifier=None,
) -> dict:
    """Rule ``evaluate_prompts``: prompts of every test frame (``ultrasodm.hitl.prompts``) against
    the injected events. Modes: ``gated``, the generator's prompts at caution / critical (as the
    paper; config ``hitl.prompts.generator``: ``learned`` names the cause stage's most probable
    cause and needs the acquisition file ``classifier``, ``rules`` the diagnostic rules); with the
    learned generator ``gated_rules``, the rules under the same gate (a row beside it); and
    ``ungated``, the diagnostic rules on every frame, to separate the rules from the gate."""
    from ultrasodm.core.errors import DataError
    from ultrasodm.hitl.frames import frame_table
    from ultrasodm.hitl.prompts import (
        NO_PROMPT,
        accuracy_by_position,
        confusion_matrix,
        event_positions,
        prompt_accuracy,
        rules_of,
        scan_prompts,
    )
    from ultrasodm.uncertainty.gate import LEVEL_NAMES, gate_levels, load_thresholds

    set_threads(threads)
    pcfg = cfg["hitl"]["prompts"]
    generator = pcfg["generator"]
    th = load_thresholds(thresholds_path)
    table = frame_table(test_pred, test_cache, test_flow, history=pcfg["history"])
    if (table["event"] < 0).all():
        raise DataError(f"{test_cache}: no simulator events: prompt accuracy needs the synthetic data")
    # the prompts' gate (hitl.jobs.prompt_gate): the acquisition cascade's score, or the gate's
    summary = {"variant": variant, "seed": int(seed), "n_frames": len(table), "generator": generator}
    summary["estimator"] = th.details.get("estimator", "mc_dropout")  # whose score gates the prompts
    column = f"score_{summary['estimator']}"
    levels = gate_levels(table[column if column in table else "sigma2"].to_numpy(), th.tau1, th.tau2)
    rules = summary["rules"] = rules_of(pcfg)
    table["event_frame"] = event_positions(table["event"].to_numpy(), table["key"].to_numpy())
    learned = _learned_prompts(classifier, table, levels, pcfg["history"]) if generator == "learned" else None
    if generator == "learned" and learned is None:  # tiny data: the train split had no frame of a cause
        summary["generator"] = "rules"
        summary["generator_note"] = f"{classifier}: no cause stage (no cause in the train split): the rules prompt"
        print(summary["generator_note"], file=sys.stderr)
    gated_rules = scan_prompts(table, levels, rules, gated=True)
    modes = {"gated": gated_rules} if learned is None else {"gated": learned, "gated_rules": gated_rules}
    modes["ungated"] = scan_prompts(table, levels, rules, gated=False)
    summary["modes"] = list(modes)
    long_rows = []
    for mode, prompts in modes.items():
        table[f"prompt_{mode}"] = [NO_PROMPT if p is None else p for p in prompts]
        mat, rows, cols = confusion_matrix(table["event"].to_numpy(), prompts)
        summary[mode] = prompt_accuracy(mat)
        summary[mode]["by_event_frame"] = accuracy_by_position(
            table["event"].to_numpy(), prompts, table["event_frame"].to_numpy()
        )
        long_rows += [
            {"mode": mode, "event": r, "prompt": c, "count": int(mat[i, j])}
            for i, r in enumerate(rows)
            for j, c in enumerate(cols)
        ]
    table["level"] = [LEVEL_NAMES[c] for c in levels]
    table["estimator"] = summary["estimator"]
    _write_csv(pd.DataFrame(long_rows), confusion_out)
    _write_csv(table, frames_out)
    write_json(summary_out, summary)
    with _track(cfg, "evaluate_prompts", variant, int(seed)) as tracker:
        tracker.log_params({"prompt_generator": summary["generator"]})
        tracker.log_metrics(
            {
                f"prompt_{mode}_{k}": summary[mode][k]
                for mode in modes
                for k in ("accuracy", "accuracy_when_prompted", "false_prompt_rate")
                if summary[mode][k] is not None
            }
        )
        tracker.log_artifact(confusion_out)
        tracker.log_artifact(summary_out)
    print(
        f"prompts {variant} seed{seed} ({summary['generator']}): accuracy gated {summary['gated']['accuracy']}, "
        f"ungated {summary['ungated']['accuracy']}",
        file=sys.stderr,
    )
    return summary


def _learned_prompts(classifier, table: pd.DataFrame, levels: np.ndarray, history: int) -> list | None:
    """The learned generator's gated prompts of a ``frame_table``: the cause stage of the acquisition
    file ``classifier`` over the frames' diagnostics against both baselines (None when the cascade
    has no cause stage: its train split held no frame of a cause)."""
    from ultrasodm.core.errors import DataError
    from ultrasodm.hitl.prompts import cause_prompts
    from ultrasodm.uncertainty.acquisition import AcquisitionCascade, load_classifier

    if classifier is None:
        raise DataError("hitl.prompts.generator 'learned' needs the acquisition classifier file")
    clf = load_classifier(classifier)
    if not isinstance(clf, AcquisitionCascade):
        raise DataError(f"{classifier}: a single-stage classifier file, which has no cause stage for the prompts")
    if clf.cause is None:
        return None
    if clf.history != int(history):
        raise DataError(f"{classifier}: fitted on a diagnostics history of {clf.history}, not {history}")
    proba = clf.cause_probabilities(table, clf.held_diagnostics(table))
    return cause_prompts(proba, clf.cause.classes_, levels)


# Panel titles of the prompt figure per mode of ``evaluate_prompts_job``, with the gate's name.
_MODE_TITLES = {
    "gated": "gated: prompts at caution / critical (the paper), {generator}, gate score of {gates}",
    "gated_rules": "the diagnostic rules under the same gate",
    "ungated": "ungated: the diagnostic rules on every frame",
}
_GENERATOR_NAMES = {"learned": "the learned causes", "rules": "the diagnostic rules"}


def plot_prompts_job(
    confusions: Mapping[str, str], summaries: Mapping[str, str], table_out, png_out, pdf_out
) -> pd.DataFrame:
    """Rule ``plot_prompt_confusion``: confusion matrices summed over seeds (one panel per mode of
    ``evaluate_prompts_job``) and a table of the accuracies per seed with their mean and SD."""
    from ultrasodm.hitl.figures import confusion_figure, save_figure
    from ultrasodm.hitl.prompts import EVENT_NAMES, NO_PROMPT, PROMPTS, band_label

    counts = pd.concat([pd.read_csv(p) for p in confusions.values()], ignore_index=True)
    cols = [NO_PROMPT, *PROMPTS]
    loaded = [json.loads(Path(p).read_text()) for p in summaries.values()]
    gates = ", ".join(sorted({f"{s['variant']}: {_gate_name(s.get('estimator', 'mc_dropout'))}" for s in loaded}))
    generators = ", ".join(sorted({_GENERATOR_NAMES[s.get("generator", "rules")] for s in loaded}))
    modes = [m for m in _MODE_TITLES if any(m in s.get("modes", ("gated", "ungated")) for s in loaded)]
    panels = []
    for mode in modes:
        pivot = (
            counts[counts["mode"] == mode]
            .groupby(["event", "prompt"])["count"]
            .sum()
            .unstack(fill_value=0)
            .reindex(index=list(EVENT_NAMES), columns=cols, fill_value=0)
        )
        title = _MODE_TITLES[mode].format(generator=generators, gates=gates)
        panels.append((f"{title}; test frames of all seeds", pivot.to_numpy()))
    save_figure(confusion_figure(panels, list(EVENT_NAMES), cols), png_out, pdf_out)
    rows = []
    for s in loaded:
        for mode in (m for m in modes if m in s):
            row = {
                "variant": s["variant"],
                "seed": s["seed"],
                "estimator": s.get("estimator", "mc_dropout") if mode != "ungated" else "none",
                "mode": mode,
                "generator": s.get("generator", "rules") if mode == "gated" else "rules",
                **{k: s[mode][k] for k in ("accuracy", "accuracy_when_prompted", "false_prompt_rate")},
            }
            row.update(
                {
                    f"{ev}_expected_share": v["share_expected_prompt"]
                    for ev, v in s[mode]["per_event"].items()
                    if v["expected_prompt"]
                }
            )
            # the expected prompt's share by the frame's place in its event
            row.update(
                {
                    f"event_frames_{band_label(b)}_expected_share": b["share_expected_prompt"]
                    for b in s[mode]["by_event_frame"]
                }
            )
            rows.append(row)
    table = pd.DataFrame(rows)
    stats = table.drop(columns=["seed"]).groupby(["variant", "estimator", "mode", "generator"])
    mean, sd = stats.mean(numeric_only=True).reset_index(), stats.std(numeric_only=True).reset_index()
    mean["seed"], sd["seed"] = "mean", "sd"
    table = pd.concat([table, mean, sd], ignore_index=True)
    _write_csv(table, table_out)
    return table


def _gate_name(estimator: str) -> str:
    """The gate's estimator and its quantity, as the figures name it."""
    from ultrasodm.uncertainty.estimators import LABELS, score_quantity

    return f"{LABELS.get(estimator, estimator)} ({score_quantity(estimator)})"


# --------------------------------------------------------------------------- explain_saliency
# Which flagged frames the example figure shows first: one of each injected event, then the most
# uncertain of the rest.
_EXAMPLE_ORDER = ("poor_contact", "rapid_motion", "slip_left", "slip_right", "gain", "none")


def pick_examples(frames: pd.DataFrame, n: int) -> pd.DataFrame:
    """Up to ``n`` caution / critical frames: the most uncertain frame of each event kind (in
    ``_EXAMPLE_ORDER``), then the most uncertain remaining ones. When the gate flagged no frame at
    all, the most uncertain frames stand in (their level, "safe", is shown in the figure)."""
    from ultrasodm.hitl.prompts import EVENT_NAMES

    flagged = frames[frames["level"] != "safe"]
    if flagged.empty:
        flagged = frames
    flagged = flagged.sort_values("sigma2", ascending=False, kind="stable")
    picked = []
    for name in _EXAMPLE_ORDER:
        hit = flagged[flagged["event"] == EVENT_NAMES.index(name)] if name in EVENT_NAMES else flagged.iloc[:0]
        if len(hit) and len(picked) < n:
            picked.append(hit.index[0])
    for i in flagged.index:
        if len(picked) >= n:
            break
        if i not in picked:
            picked.append(i)
    return flagged.loc[picked]


def explain_saliency_job(
    cfg: Mapping[str, Any],
    variant: str,
    seed: int,
    model_path,
    files,
    frames_csv,
    png_out,
    pdf_out,
    threads: int = 1,
) -> list[dict]:
    """Rule ``explain_saliency``: pose saliency and uncertainty heatmap of example caution /
    critical test frames (``ultrasodm.hitl.saliency``), as one figure. The maps explain the pose
    regressor (its MC-dropout sigma^2); the frames' level and score are the gate's estimator's
    (``estimator`` of the per-frame table), and the figure says so when that is not MC dropout."""
    from ultrasodm.core.errors import DataError
    from ultrasodm.hitl.figures import saliency_figure, save_figure
    from ultrasodm.hitl.prompts import EVENT_NAMES
    from ultrasodm.hitl.saliency import explain_frame
    from ultrasodm.models.registry import load_model
    from ultrasodm.training.data import load_split

    set_threads(threads)
    scfg, unc = cfg["hitl"]["saliency"], cfg["uncertainty"]
    model, record = load_model(model_path)
    spec = record["spec"]
    files = files.for_spec(spec)
    data = load_split(files)
    scans = {s.key: s for s in data.scans}
    table = pd.read_csv(frames_csv)
    examples = pick_examples(table, scfg["n_examples"])
    if examples.empty:
        raise DataError(f"{frames_csv}: no frames to explain")
    from ultrasodm.uncertainty.estimators import score_symbol

    T = int(cfg["training"]["predict"].get("window") or cfg["training"]["curriculum"]["end"])
    estimator = str(table["estimator"].iloc[0]) if "estimator" in table else "mc_dropout"
    symbol = score_symbol(estimator)
    shown = []
    for _, row in examples.iterrows():
        t = int(row["frame"])
        ex = explain_frame(model, scans[row["key"]], data.has, t, T, scfg["ig_steps"], unc["k"], unc["seed"])
        event = EVENT_NAMES[int(row["event"])] if 0 <= int(row["event"]) < len(EVENT_NAMES) else "n/a"
        prompt = row.get("prompt_gated", "")
        shown.append(
            {
                "frame": ex["frame"],
                "saliency": ex["saliency"],
                "heatmap": ex["heatmap"],
                "title": f"{row['key']} #{t}\nevent: {event}\n{row['level']}, {symbol}={row['sigma2']:.3g}\n{prompt}",
                "key": row["key"],
                "t": t,
                "event": event,
                "level": row["level"],
                "sigma2_window": ex["sigma2"],
            }
        )
    save_figure(saliency_figure(shown, estimator), png_out, pdf_out)
    return [{k: v for k, v in ex.items() if k in ("key", "t", "event", "level", "sigma2_window")} for ex in shown]


# --------------------------------------------------------------------------- reacquire_critical
def reacquire_job(
    cfg: Mapping[str, Any],
    variant: str,
    seed: int,
    model_path,
    thresholds_path,
    test_cache,
    encoder_path,
    table_out,
    summary_out,
    threads: int = 1,
    frames_csv=None,
    classifier_path=None,
    error_model_path=None,
) -> dict:
    """Rule ``reacquire_critical``: closed-loop reacquisition of the test scans
    (``ultrasodm.hitl.reacquisition``); per scan and condition FD, DE and the re-rendered frames.

    With ``frames_csv`` (the calibration's per-frame test table: key, frame, level of the chosen
    estimator) the critical frames are that table's; otherwise the predictor's MC-dropout levels.
    The critical frames after re-rendering (``critical_frames``) are the gate's estimator's, from
    the predictor's own gate (``submission.apply.ScanPredictor``): MC dropout's levels, or, for
    the acquisition estimator, its saved classifier (``classifier_path``) on the diagnostics of the
    frames the predictor resized and the flow it computed, for the error model its saved model
    (``error_model_path``) on those and the predictor's MC dropout; for the other estimators (which
    need every seed's network) that column is empty."""
    import zlib

    from ultrasodm.data import io
    from ultrasodm.data.preprocess import open_cache
    from ultrasodm.hitl.reacquisition import CONDITIONS, critical_frames, random_frames, replace_frames, true_poses
    from ultrasodm.metrics import trajectory_metrics
    from ultrasodm.simulate import load_phantom, render
    from ultrasodm.submission.apply import APPLY_GATES, ScanPredictor, model_pixel_mm, select_refs, settings_from_config
    from ultrasodm.training.data import evenly_spaced
    from ultrasodm.uncertainty.gate import load_thresholds

    set_threads(threads)
    root = cfg["data"]["root"]
    thresholds = load_thresholds(thresholds_path)
    estimator = thresholds.details.get("estimator", "mc_dropout")
    needs = {"acquisition": classifier_path, "error_model": error_model_path}  # the file each gate reads
    gated = estimator in APPLY_GATES and (estimator not in needs or needs[estimator] is not None)
    settings = settings_from_config(
        cfg,
        mc=True,
        calibration=thresholds_path if gated else None,
        acquisition=classifier_path if estimator == "acquisition" else None,
        error_model=error_model_path if estimator == "error_model" else None,
        encoder=encoder_path,
    )
    listed = None
    if frames_csv is not None:
        listed = pd.read_csv(frames_csv, dtype={"key": str}, usecols=["key", "frame", "level"])
    predictor = ScanPredictor(model_path, settings, device=cfg.get("device", "cpu"))
    S, C = io.read_calib(io.calib_path(root))
    with open_cache(test_cache) as cache:
        keys, S_orig, orig_size = list(cache.keys), cache.S_orig, cache.orig_size
        gts = {k: cache.read(k, ("global",))["global"] for k in keys}
    # a bounded, evenly spread subset of the test scans (hitl.reacquisition.max_scans): each scan
    # costs a re-render and MC passes per condition, and the large held-out test set has 64
    max_scans = (cfg["hitl"]["reacquisition"] or {}).get("max_scans")
    if max_scans and max_scans < len(keys):
        keys = [keys[i] for i in evenly_spaced(len(keys), int(max_scans))]
    rows = []
    for ref in select_refs(root, keys=keys):
        scan = io.load_scan(ref)
        frames, n = scan.frames, len(scan.frames)
        pixel_mm = model_pixel_mm(S, frames.shape[1:], predictor.image_size)  # the acquisition gate's
        poses = true_poses(root, ref.subject, ref.scan, scan.tforms, C)
        phantom = load_phantom(root, ref.subject)
        before = predictor.predict(frames, key=ref.key, pixel_mm=pixel_mm)
        events = scan.events if scan.events is not None else np.zeros(n, np.uint8)
        if listed is not None:
            rows_of_scan = listed[(listed["key"] == ref.key) & (listed["level"] == "critical")]
            flagged = np.sort(rows_of_scan["frame"].to_numpy(dtype=int))
        else:
            flagged = critical_frames(before.level)
        chosen = {"before": np.zeros(0, int), "reacquired": flagged}
        chosen["random_control"] = random_frames(n, len(chosen["reacquired"]), zlib.crc32(f"{seed}/{ref.key}".encode()))
        chosen["all_events_removed"] = np.flatnonzero(events > 0)
        for condition in CONDITIONS:
            if condition == "random_control" and not cfg["hitl"]["reacquisition"]["random_control"]:
                continue
            idx = chosen[condition]
            if not len(idx):  # nothing re-rendered: the scan is the one already estimated
                scan_frames, pred = frames, before
            else:
                scan_frames = replace_frames(frames, idx, render(phantom, poses[idx], frames.shape[1:], S))
                pred = predictor.predict(scan_frames, key=ref.key, pixel_mm=pixel_mm)
            m = trajectory_metrics(gts[ref.key], pred.global_pred, S_orig, orig_size)
            local_gt = global_to_local(gts[ref.key])
            error_before = local_point_error(global_to_local(before.global_pred), local_gt, S_orig, orig_size)
            error_after = local_point_error(global_to_local(pred.global_pred), local_gt, S_orig, orig_size)
            pairs = idx[idx >= 1] - 1  # frame t's own pair T_{t-1<-t}
            rows.append(
                {
                    "variant": variant,
                    "seed": int(seed),
                    "estimator": estimator,
                    "key": ref.key,
                    "condition": condition,
                    "reacquired_frames": int(len(idx)),
                    "reacquired_event_frames": int(np.count_nonzero(events[idx])) if len(idx) else 0,
                    "critical_frames": _critical_after(pred),
                    "FD": m["FD"],
                    "DE": m["DE"],
                    "MD": m["MD"],
                    # the local error of the re-rendered frames' own pairs, before and after
                    "local_error_before_mm": float(error_before[pairs].mean()) if len(pairs) else None,
                    "local_error_after_mm": float(error_after[pairs].mean()) if len(pairs) else None,
                }
            )
        print(
            f"reacquire {ref.key}: {len(chosen['reacquired'])} critical frames, FD "
            + ", ".join(f"{r['condition']} {r['FD']:.2f}" for r in rows if r["key"] == ref.key),
            file=sys.stderr,
        )
    table = pd.DataFrame(rows)
    _write_csv(table, table_out)
    summary = {
        "variant": variant,
        "seed": int(seed),
        "estimator": estimator,
        "scans": int(table["key"].nunique()),
        "conditions": reacquisition_summary(table),
    }
    write_json(summary_out, summary)
    with _track(cfg, "reacquire_critical", variant, int(seed)) as tracker:
        tracker.log_metrics(
            {f"reacq_{c['condition']}_{m}": c[f"{m}_mean"] for c in summary["conditions"] for m in ("FD", "DE")}
        )
        tracker.log_artifact(table_out)
    return summary


def _critical_after(pred) -> int | None:
    """Critical frames of a condition's scan (its raw frames, re-rendered ones in place) by the
    gate's estimator (None where the predictor does not gate)."""
    from ultrasodm.hitl.reacquisition import critical_frames

    return int(len(critical_frames(pred.level))) if pred.level is not None else None


def reacquisition_summary(table: pd.DataFrame) -> list[dict]:
    """Per condition: mean and SD over scans of FD and DE, total re-rendered frames, the change of
    FD / DE against ``before`` (paired, per scan) and the local error of the re-rendered frames
    before and after (``reacquired_local_error``)."""
    out = []
    base = table[table["condition"] == "before"].set_index(["seed", "key"])
    for condition, g in table.groupby("condition", sort=False):
        row = {
            "condition": condition,
            "scans": int(len(g)),
            "reacquired_frames": int(g["reacquired_frames"].sum()),
            "reacquired_event_frames": int(g["reacquired_event_frames"].sum()),
            "critical_frames_after": int(g["critical_frames"].sum()) if g["critical_frames"].notna().any() else None,
        }
        paired = g.set_index(["seed", "key"])
        for m in ("FD", "DE"):
            row[f"{m}_mean"] = float(g[m].mean())
            row[f"{m}_sd"] = float(g[m].std(ddof=1)) if len(g) > 1 else 0.0
            delta = paired[m] - base.loc[paired.index, m]
            row[f"{m}_change_mean"] = float(delta.mean())
        row.update(reacquired_local_error(g))
        out.append(row)
    return out


def plot_reacquisition_job(tables: Mapping[str, str], table_out, png_out, pdf_out) -> pd.DataFrame:
    """Rule ``plot_reacquisition``: all seeds' per-scan tables -> summary table and figure."""
    from ultrasodm.hitl.figures import reacquisition_figure, save_figure

    table = pd.concat([pd.read_csv(p) for p in tables.values()], ignore_index=True)
    summary = pd.DataFrame(reacquisition_summary(table))
    _write_csv(summary, table_out)
    gates = ", ".join(
        sorted(
            {
                f"{v}: {_gate_name(e)}"
                for v, e in zip(table["variant"], table.get("estimator", ["mc_dropout"] * len(table)))
            }
        )
    )
    save_figure(reacquisition_figure(summary.to_dict("records"), gates), png_out, pdf_out)
    return summary
