"""The jobs of the HITL rules (rules/hitl.smk): each reads its files, calls the pure functions of
this package and writes its outputs atomically. One function per rule."""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Any, Mapping

import numpy as np
import pandas as pd

from ultrasodm.core.rulekit import step
from ultrasodm.core.utils import atomic_path, set_threads, write_json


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
) -> dict:
    """Step ``calibrate_uncertainty`` (its rule's last): tau1, tau2 on the validation split, their evaluation on the
    test split (``ultrasodm.uncertainty.calibration``); per-frame test table with each frame's level."""
    from ultrasodm.hitl.frames import frame_table
    from ultrasodm.uncertainty.calibration import calibrate, evaluate_thresholds
    from ultrasodm.uncertainty.gate import LEVEL_NAMES, gate_levels, level_shares, save_thresholds

    set_threads(threads)
    cal = cfg["uncertainty"]["calibration"]
    val = frame_table(val_pred, val_cache)
    th = calibrate(val["sigma2"].to_numpy(), val["error_mm"].to_numpy(), cal)
    th.details.update(
        variant=variant,
        seed=int(seed),
        k=cfg["uncertainty"]["k"],
        validation_shares=level_shares(gate_levels(val["sigma2"], th.tau1, th.tau2)),
    )
    save_thresholds(thresholds_out, th)
    test = frame_table(test_pred, test_cache)
    report = evaluate_thresholds(test["sigma2"].to_numpy(), test["error_mm"].to_numpy(), th, cal["n_bins"])
    report.update(variant=variant, seed=int(seed), split="test")
    write_json(report_out, report)
    test["level"] = [LEVEL_NAMES[c] for c in gate_levels(test["sigma2"], th.tau1, th.tau2)]
    _write_csv(test, frames_out)
    with _track(cfg, "calibrate_uncertainty", variant, int(seed)) as tracker:
        tracker.log_metrics(
            {
                f"test_{k}": v
                for k, v in report.items()
                if k in ("auroc_unacceptable", "auroc_critical_error", "spearman_rho", "tau1", "tau2") and v is not None
            }
        )
        tracker.log_metrics({f"test_share_{k}": v for k, v in report["shares"].items()})
        tracker.log_artifact(thresholds_out)
        tracker.log_artifact(report_out)
    print(
        f"calibrate {variant} seed{seed}: tau1 {th.tau1:.4g} tau2 {th.tau2:.4g}; test AUROC "
        f"{report['auroc_unacceptable']} Spearman {report['spearman_rho']}",
        file=sys.stderr,
    )
    return report


def uncertainty_job(
    cfg: Mapping[str, Any],
    variant: str,
    seed: int,
    model_path,
    files: Mapping[str, Any],
    predictions_out: Mapping[str, Any],
    thresholds_out,
    report_out,
    frames_out,
    threads: int = 1,
) -> dict:
    """Rule ``calibrate_uncertainty``: its steps in one process (one start-up of torch and MLflow):
    ``predict_uncertainty`` of the validation and the test split (``files`` / ``predictions_out``
    keyed ``val``, ``test``), then ``calibrate_uncertainty_job``. Returns the test report."""
    for split in ("val", "test"):
        with step(f"predict_uncertainty {split}"):
            predict_uncertainty_job(cfg, model_path, files[split], predictions_out[split], split, threads=threads)
    with step("calibrate_uncertainty"):
        return calibrate_uncertainty_job(
            cfg,
            variant,
            seed,
            predictions_out["val"],
            files["val"].cache,
            predictions_out["test"],
            files["test"].cache,
            thresholds_out,
            report_out,
            frames_out,
            threads=threads,
        )


def summarize_uncertainty_job(reports: Mapping[str, str], table_out, png_out, pdf_out) -> pd.DataFrame:
    """Rule ``summarize_uncertainty``: one row per (variant, seed) test report plus the mean and SD
    over seeds; the reliability figure (one curve per seed)."""
    from ultrasodm.hitl.figures import reliability_figure, save_figure

    loaded = {name: json.loads(Path(p).read_text()) for name, p in reports.items()}
    rows = []
    for name, rep in loaded.items():
        rows.append(
            {
                "variant": rep["variant"],
                "seed": rep["seed"],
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
                **{f"share_{k}": v for k, v in rep["shares"].items()},
                **{f"error_{k}_mm": v for k, v in rep["mean_error_by_level_mm"].items()},
            }
        )
    table = pd.DataFrame(rows)
    numeric = table.drop(columns=["variant", "seed"]).apply(pd.to_numeric, errors="coerce")
    for stat in ("mean", "std"):
        agg = getattr(numeric.groupby(table["variant"]), stat)().reset_index()
        agg["seed"] = stat if stat == "mean" else "sd"
        table = pd.concat([table, agg], ignore_index=True)
    _write_csv(table, table_out)
    variants = sorted({r["variant"] for r in loaded.values()})
    fig = reliability_figure(
        {f"{r['variant']} seed {r['seed']}": r for r in loaded.values()},
        title=f"Reliability on the test split ({', '.join(variants)})",
    )
    save_figure(fig, png_out, pdf_out)
    return table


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
) -> dict:
    """Rule ``evaluate_prompts``: prompts of every test frame (``ultrasodm.hitl.prompts``) against
    the injected events, gated (prompts only at caution / critical, as the paper) and ungated (the
    diagnostic rules on every frame, to separate the rules from the gate)."""
    from ultrasodm.core.errors import DataError
    from ultrasodm.hitl.frames import frame_table
    from ultrasodm.hitl.prompts import NO_PROMPT, confusion_matrix, prompt_accuracy, scan_prompts
    from ultrasodm.uncertainty.gate import LEVEL_NAMES, gate_levels, load_thresholds

    set_threads(threads)
    pcfg = cfg["hitl"]["prompts"]
    th = load_thresholds(thresholds_path)
    table = frame_table(test_pred, test_cache, test_flow, history=pcfg["history"])
    if (table["event"] < 0).all():
        raise DataError(f"{test_cache}: no simulator events: prompt accuracy needs the synthetic data")
    levels = gate_levels(table["sigma2"].to_numpy(), th.tau1, th.tau2)
    rules = {k: v for k, v in pcfg.items() if k != "history"}
    long_rows, summary = [], {"variant": variant, "seed": int(seed), "n_frames": len(table), "rules": rules}
    for mode, gated in (("gated", True), ("ungated", False)):
        prompts = scan_prompts(table, levels, rules, gated=gated)
        table[f"prompt_{mode}"] = [NO_PROMPT if p is None else p for p in prompts]
        mat, rows, cols = confusion_matrix(table["event"].to_numpy(), prompts)
        summary[mode] = prompt_accuracy(mat)
        long_rows += [
            {"mode": mode, "event": r, "prompt": c, "count": int(mat[i, j])}
            for i, r in enumerate(rows)
            for j, c in enumerate(cols)
        ]
    table["level"] = [LEVEL_NAMES[c] for c in levels]
    _write_csv(pd.DataFrame(long_rows), confusion_out)
    _write_csv(table, frames_out)
    write_json(summary_out, summary)
    with _track(cfg, "evaluate_prompts", variant, int(seed)) as tracker:
        tracker.log_metrics(
            {
                f"prompt_{mode}_{k}": summary[mode][k]
                for mode in ("gated", "ungated")
                for k in ("accuracy", "accuracy_when_prompted", "false_prompt_rate")
                if summary[mode][k] is not None
            }
        )
        tracker.log_artifact(confusion_out)
        tracker.log_artifact(summary_out)
    print(
        f"prompts {variant} seed{seed}: accuracy gated {summary['gated']['accuracy']}, "
        f"ungated {summary['ungated']['accuracy']}",
        file=sys.stderr,
    )
    return summary


def plot_prompts_job(
    confusions: Mapping[str, str], summaries: Mapping[str, str], table_out, png_out, pdf_out
) -> pd.DataFrame:
    """Rule ``plot_prompt_confusion``: confusion matrices summed over seeds (gated / ungated) and a
    table of the accuracies per seed with their mean and SD."""
    from ultrasodm.hitl.figures import confusion_figure, save_figure
    from ultrasodm.hitl.prompts import EVENT_NAMES, NO_PROMPT, PROMPTS

    counts = pd.concat([pd.read_csv(p) for p in confusions.values()], ignore_index=True)
    cols = [NO_PROMPT, *PROMPTS]
    panels = []
    for mode in ("gated", "ungated"):
        pivot = (
            counts[counts["mode"] == mode]
            .groupby(["event", "prompt"])["count"]
            .sum()
            .unstack(fill_value=0)
            .reindex(index=list(EVENT_NAMES), columns=cols, fill_value=0)
        )
        title = (
            "gated: prompts at caution / critical (the paper)"
            if mode == "gated"
            else "ungated: the diagnostic rules on every frame"
        )
        panels.append((f"{title}; test frames of all seeds", pivot.to_numpy()))
    save_figure(confusion_figure(panels, list(EVENT_NAMES), cols), png_out, pdf_out)
    rows = []
    for name, path in summaries.items():
        s = json.loads(Path(path).read_text())
        for mode in ("gated", "ungated"):
            row = {
                "variant": s["variant"],
                "seed": s["seed"],
                "mode": mode,
                **{k: s[mode][k] for k in ("accuracy", "accuracy_when_prompted", "false_prompt_rate")},
            }
            row.update(
                {
                    f"{ev}_expected_share": v["share_expected_prompt"]
                    for ev, v in s[mode]["per_event"].items()
                    if v["expected_prompt"]
                }
            )
            rows.append(row)
    table = pd.DataFrame(rows)
    stats = table.drop(columns=["seed"]).groupby(["variant", "mode"])
    mean, sd = stats.mean(numeric_only=True).reset_index(), stats.std(numeric_only=True).reset_index()
    mean["seed"], sd["seed"] = "mean", "sd"
    table = pd.concat([table, mean, sd], ignore_index=True)
    _write_csv(table, table_out)
    return table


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
    critical test frames (``ultrasodm.hitl.saliency``), as one figure."""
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
    T = int(cfg["training"]["predict"].get("window") or cfg["training"]["curriculum"]["end"])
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
                "title": f"{row['key']} #{t}\nevent: {event}\n{row['level']}, $\\sigma^2$={row['sigma2']:.3g}\n{prompt}",
                "key": row["key"],
                "t": t,
                "event": event,
                "level": row["level"],
                "sigma2_window": ex["sigma2"],
            }
        )
    save_figure(saliency_figure(shown), png_out, pdf_out)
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
) -> dict:
    """Rule ``reacquire_critical``: closed-loop reacquisition of the test scans
    (``ultrasodm.hitl.reacquisition``); per scan and condition FD, DE and the re-rendered frames."""
    import zlib

    from ultrasodm.data import io
    from ultrasodm.data.preprocess import open_cache
    from ultrasodm.hitl.reacquisition import CONDITIONS, critical_frames, random_frames, replace_frames, true_poses
    from ultrasodm.metrics import trajectory_metrics
    from ultrasodm.simulate import load_phantom, render
    from ultrasodm.submission.apply import ScanPredictor, select_refs, settings_from_config

    set_threads(threads)
    root = cfg["data"]["root"]
    settings = settings_from_config(cfg, mc=True, calibration=thresholds_path, encoder=encoder_path)
    predictor = ScanPredictor(model_path, settings, device=cfg.get("device", "cpu"))
    S, C = io.read_calib(io.calib_path(root))
    with open_cache(test_cache) as cache:
        keys, S_orig, orig_size = list(cache.keys), cache.S_orig, cache.orig_size
        gts = {k: cache.read(k, ("global",))["global"] for k in keys}
    rows = []
    for ref in select_refs(root, keys=keys):
        scan = io.load_scan(ref)
        frames, n = scan.frames, len(scan.frames)
        poses = true_poses(root, ref.subject, ref.scan, scan.tforms, C)
        phantom = load_phantom(root, ref.subject)
        before = predictor.predict(frames, key=ref.key)
        events = scan.events if scan.events is not None else np.zeros(n, np.uint8)
        chosen = {
            "before": np.zeros(0, int),
            "reacquired": critical_frames(before.level),
        }
        chosen["random_control"] = random_frames(n, len(chosen["reacquired"]), zlib.crc32(f"{seed}/{ref.key}".encode()))
        chosen["all_events_removed"] = np.flatnonzero(events > 0)
        for condition in CONDITIONS:
            if condition == "random_control" and not cfg["hitl"]["reacquisition"]["random_control"]:
                continue
            idx = chosen[condition]
            if not len(idx):  # nothing re-rendered: the scan is the one already estimated
                pred = before
            else:
                clean = render(phantom, poses[idx], frames.shape[1:], S) if len(idx) else frames[:0]
                pred = predictor.predict(replace_frames(frames, idx, clean), key=ref.key)
            m = trajectory_metrics(gts[ref.key], pred.global_pred, S_orig, orig_size)
            rows.append(
                {
                    "variant": variant,
                    "seed": int(seed),
                    "key": ref.key,
                    "condition": condition,
                    "reacquired_frames": int(len(idx)),
                    "reacquired_event_frames": int(np.count_nonzero(events[idx])) if len(idx) else 0,
                    "critical_frames": int(len(critical_frames(pred.level))),
                    "FD": m["FD"],
                    "DE": m["DE"],
                    "MD": m["MD"],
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


def reacquisition_summary(table: pd.DataFrame) -> list[dict]:
    """Per condition: mean and SD over scans of FD and DE, total re-rendered frames, and the
    change of FD / DE against ``before`` (paired, per scan)."""
    out = []
    base = table[table["condition"] == "before"].set_index(["seed", "key"])
    for condition, g in table.groupby("condition", sort=False):
        row = {
            "condition": condition,
            "scans": int(len(g)),
            "reacquired_frames": int(g["reacquired_frames"].sum()),
            "reacquired_event_frames": int(g["reacquired_event_frames"].sum()),
            "critical_frames_after": int(g["critical_frames"].sum()),
        }
        paired = g.set_index(["seed", "key"])
        for m in ("FD", "DE"):
            row[f"{m}_mean"] = float(g[m].mean())
            row[f"{m}_sd"] = float(g[m].std(ddof=1)) if len(g) > 1 else 0.0
            delta = paired[m] - base.loc[paired.index, m]
            row[f"{m}_change_mean"] = float(delta.mean())
        out.append(row)
    return out


def plot_reacquisition_job(tables: Mapping[str, str], table_out, png_out, pdf_out) -> pd.DataFrame:
    """Rule ``plot_reacquisition``: all seeds' per-scan tables -> summary table and figure."""
    from ultrasodm.hitl.figures import reacquisition_figure, save_figure

    table = pd.concat([pd.read_csv(p) for p in tables.values()], ignore_index=True)
    summary = pd.DataFrame(reacquisition_summary(table))
    _write_csv(summary, table_out)
    save_figure(reacquisition_figure(summary.to_dict("records")), png_out, pdf_out)
    return summary
