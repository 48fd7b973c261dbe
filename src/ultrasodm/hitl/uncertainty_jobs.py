"""The jobs of the uncertainty rules (rules/hitl.smk): ``predict_uncertainty`` (MC-dropout prediction
of the validation and test splits), ``calibrate_uncertainty`` (the estimators compared, the gate's
thresholds, the prompts' gate and the trajectory intervals of every seed) and ``summarize_uncertainty``."""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Any, Mapping, Sequence

import pandas as pd

from ultrasodm.core.rulekit import step
from ultrasodm.core.utils import set_threads, write_json
from ultrasodm.hitl.compare import compare_estimators_job, gate_estimator
from ultrasodm.hitl.frames import frame_table
from ultrasodm.hitl.intervals import (
    apply_scan_intervals,
    calibrate_scan_intervals,
    check_scales,
    interval_report,
    scan_table,
)
from ultrasodm.hitl.jobkit import track, write_csv
from ultrasodm.predict.mc import mc_predict_split
from ultrasodm.training.plan import predict_window
from ultrasodm.uncertainty.calibration import calibrate, evaluate_thresholds
from ultrasodm.uncertainty.conformal import SCALES
from ultrasodm.uncertainty.estimators import ACQUISITION, LABELS, PAPER_ESTIMATOR, auroc_worst
from ultrasodm.uncertainty.gate import LEVEL_NAMES, Thresholds, gate_levels, level_shares, save_thresholds


def predict_uncertainty_job(cfg: Mapping[str, Any], model_path, files, out_path, split: str, threads: int = 1) -> dict:
    """Step ``predict_uncertainty`` (rule ``calibrate_uncertainty``): MC-dropout sliding-window
    prediction of one split."""
    unc, predict = cfg["uncertainty"], cfg["training"]["predict"]
    return mc_predict_split(
        model_path,
        files,
        out_path,
        k=unc["k"],
        seed=unc["seed"],
        passes_per_call=unc["passes_per_call"],
        window=predict_window(cfg),
        stride=predict.get("stride", 1),
        batch_size=predict.get("batch_size", 16),
        device=cfg.get("device", "cpu"),
        threads=threads,
        split=split,
    )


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

    ``val_pred`` / ``test_pred`` are gate files (``ultrasodm.hitl.compare``: ``gate_score`` = the chosen
    estimator's score) or MC-dropout files. With ``mc_thresholds_out``, the paper's MC-dropout
    sigma^2 (``score_mc_dropout`` of the gate files) is calibrated too: the thresholds that
    ``ultrasodm predict --mc --calibration`` (which computes MC-dropout sigma^2) needs.
    ``extra_metrics`` (e.g. every estimator's AUROC of this seed) go into the same MLflow run.
    ``prompt_thresholds_out`` receives the prompts' gate (``prompt_gate``); ``intervals_out`` and
    ``scans_out`` the trajectory intervals (``trajectory_intervals``), whose test coverage goes into
    the report."""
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

    th = fit("gate_score", estimator)
    save_thresholds(thresholds_out, th)
    if prompt_thresholds_out is not None:
        save_thresholds(prompt_thresholds_out, prompt_gate(cfg, val, th, fit))
    if mc_thresholds_out is not None:
        column = f"score_{PAPER_ESTIMATOR}" if f"score_{PAPER_ESTIMATOR}" in val else "gate_score"
        save_thresholds(mc_thresholds_out, fit(column, PAPER_ESTIMATOR) if estimator != PAPER_ESTIMATOR else th)
    report = evaluate_thresholds(test["gate_score"].to_numpy(), test["error_mm"].to_numpy(), th, cal["n_bins"])
    report.update(
        variant=variant,
        seed=int(seed),
        split="test",
        estimator=estimator,
        worst_quantile=q,
        auroc_worst=auroc_worst(test["gate_score"].to_numpy(), test["error_mm"].to_numpy(), q),
    )
    if intervals_out is not None:
        report["intervals"] = trajectory_intervals(
            cfg, variant, seed, estimator, val_pred, val_cache, test_pred, test_cache, intervals_out, scans_out
        )
    write_json(report_out, report)
    test["level"] = [LEVEL_NAMES[c] for c in gate_levels(test["gate_score"], th.tau1, th.tau2)]
    test["estimator"] = estimator
    write_csv(test, frames_out)
    with track(cfg, "calibrate_uncertainty", variant, int(seed)) as tracker:
        tracker.log_metrics(
            {
                f"test_{k}": v
                for k, v in report.items()
                if k
                in (
                    "auroc_unacceptable",
                    "auroc_critical_error",
                    "auroc_worst",
                    "spearman_rho",
                    "tau1",
                    "tau2",
                    "gate_sensitivity",
                    "selective_risk_ratio",
                )
                and v is not None
            }
        )
        tracker.log_metrics({f"test_share_{k}": v for k, v in report["shares"].items()})
        # the trajectory intervals' coverage and adaptivity on the test scans
        tracker.log_metrics(
            {
                f"test_interval_{m}_{k}": r[k]
                for m, r in report.get("intervals", {}).items()
                for k in ("coverage", "adaptivity")
                if r[k] is not None
            }
        )
        if intervals_out is not None:
            tracker.log_artifact(intervals_out)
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
    write_csv(test, scans_out)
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
    # here, not at the top: it loads matplotlib, which importing this module does not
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
    write_csv(table, table_out)
    comparisons = {c["variant"]: c for c in (json.loads(Path(p).read_text()) for p in estimators)}
    if estimators_out is not None:
        write_csv(estimator_table(comparisons, [json.loads(Path(p).read_text()) for p in costs]), estimators_out)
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
