"""Apply a trained model to scans it has never seen: ``ultrasodm predict --checkpoint CKPT --data
ROOT --out DIR``, and the pipeline's ``apply_best_model`` rule (same functions, no second path).

Per scan of a TUS-REC root (either layout, ``ultrasodm.data.io.list_scans``), from the frames alone:

1. resize to the model resolution with ``ultrasodm.data.preprocess.resize_frames`` (what the cache holds);
2. the priors a variant reads, computed on the fly exactly as the pipeline precomputes them:
   optical flow (``ultrasodm.priors.flow``, stored as float16 there, so rounded to float16 here too),
   contrastive embeddings (``ultrasodm.priors.contrastive``) and DBSCAN groups (``ultrasodm.priors.grouping``);
3. sliding windows over the scan (``ultrasodm.predict.window``): the local 6-DoF of every pair, mean over
   the windows covering it, chained into global transforms T_{0<-i};
4. with ``mc > 0``: K MC-dropout passes per window (``ultrasodm.uncertainty.mc_dropout``); mu replaces
   the deterministic prediction and sigma_t^2 is averaged over the windows covering the pair like
   mu;
5. with a calibration JSON (``ultrasodm.uncertainty.gate``) each frame also gets its gate level, from
   the score of the estimator the thresholds were calibrated for: MC dropout's sigma_t^2 (needs
   ``mc > 0``) or the acquisition classifier's failure probability (needs the classifier file,
   ``ultrasodm.uncertainty.acquisition``; the frame diagnostics need the pixel size, read from the
   root's calibration file) or the label-free error model's predicted error (needs its file,
   ``ultrasodm.uncertainty.error_model``, MC dropout and the same diagnostics). The other estimators
   (the seed ensemble, the heteroscedastic head) are not computed here;
6. with an intervals JSON (``ultrasodm.uncertainty.conformal``, of the gate's estimator) each scan
   gets the upper ends of its conformal intervals [0, upper] of FD and DE (mm), written as scan
   attributes and summary columns beside its prediction.

Output folder ``DIR``::

    predictions.h5   /scans/<key>/global_pred       float64 [N,4,4]  T_{0<-i}
                     /scans/<key>/local_params_pred float64 [N-1,6]
                     /scans/<key>/sigma2            float64 [N]      (with --mc; frame 0: 0)
                     /scans/<key>/gate_score        float64 [N]      (acquisition gate: failure probability;
                                                                     error-model gate: predicted error, mm)
                     /scans/<key>/level             int8    [N]      (with --calibration)
                     scan attrs subject, scan, n_frames, image_size (H, W original)
                                [, FD_upper, DE_upper, FD_scale, DE_scale] (with --intervals)
                     root attrs variant, checkpoint, window, stride, mc_samples, mc_seed, image_size
                     [, tau1, tau2, gate_estimator]
    summary.csv      one row per scan: key, n_frames, seconds, frames_per_s, [sigma2 stats,
                     share of safe / caution / critical frames, FD_upper, DE_upper]

(the layout of ``results/predictions/...`` in docs/design.md, so ``ultrasodm export`` reads both).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path
from typing import Any, Mapping, Sequence

import h5py
import numpy as np
import pandas as pd

from ultrasodm.core.config import read_yaml_mapping
from ultrasodm.core.errors import DataError
from ultrasodm.core.tracking import tracked_run
from ultrasodm.core.utils import atomic_path, set_threads
from ultrasodm.data import io
from ultrasodm.data.validate import validated_refs
from ultrasodm.metrics import summarise, write_per_scan_table, write_summary
from ultrasodm.models.variants import has_stage
from ultrasodm.predict.scan import (  # the predictor of one scan, shared with the HITL stage
    APPLY_GATES,
    ApplySettings,
    ScanPrediction,
    ScanPredictor,
    model_pixel_mm,
    settings_from_config,
)
from ultrasodm.submission.layout import PREDICTIONS_FILE, SUMMARY_FILE
from ultrasodm.submission.score import SCORE_COLUMNS, score_dir
from ultrasodm.uncertainty.gate import level_shares, load_thresholds


# --------------------------------------------------------------------------- a dataset root
def summary_row(key: str, pred: ScanPrediction) -> dict:
    """One row of summary.csv."""
    n = len(pred.global_pred)
    row: dict[str, Any] = {
        "key": key,
        "n_frames": n,
        "seconds": round(pred.seconds, 4),
        "frames_per_s": round(n / pred.seconds, 2) if pred.seconds > 0 else None,
    }
    if pred.sigma2 is not None:
        s = pred.sigma2[1:]
        row.update(sigma2_mean=float(s.mean()), sigma2_median=float(np.median(s)), sigma2_max=float(s.max()))
    if pred.level is not None:
        row.update({f"share_{name}": v for name, v in level_shares(pred.level[1:]).items()})
    if pred.intervals is not None:  # the conformal bounds the scan's FD and DE stay under (1 - alpha)
        row.update({k: pred.intervals[k] for k in ("FD_upper", "DE_upper")})
    return row


def select_refs(
    data_root, subjects: Sequence[str] | None = None, keys: Sequence[str] | None = None
) -> list[io.ScanRef]:
    """The scans of ``data_root`` (sorted) of the given subjects ("050" or 50) and scan keys."""
    refs = io.list_scans(data_root)
    if subjects is not None:
        wanted = {f"{int(s):03d}" for s in subjects}
        refs = [r for r in refs if f"{int(r.subject):03d}" in wanted]
        if not refs:
            raise DataError(f"{data_root}: no scans of subjects {sorted(wanted)}")
    if keys is not None:
        known = {r.key for r in refs}
        absent = [k for k in keys if k not in known]
        if absent:
            raise DataError(
                f"{data_root}: scan '{absent[0]}' not found"
                + (f" (and {len(absent) - 1} more)" if len(absent) > 1 else "")
            )
        wanted_keys = set(keys)
        refs = [r for r in refs if r.key in wanted_keys]
    return refs


def predict_root(
    checkpoint: str | os.PathLike,
    data_root: str | os.PathLike,
    out_dir: str | os.PathLike,
    settings: ApplySettings,
    *,
    device: str = "cpu",
    subjects: Sequence[str] | None = None,
    keys: Sequence[str] | None = None,
    threads: int | None = None,
    progress: bool = True,
) -> pd.DataFrame:
    """Predict every scan of ``data_root`` (only those of ``subjects`` and, when given, only the
    scan ``keys``); write ``out_dir/predictions.h5`` and ``out_dir/summary.csv`` (atomically);
    return the summary."""
    if threads is not None:
        set_threads(threads)
    refs = select_refs(data_root, subjects, keys)
    predictor = ScanPredictor(checkpoint, settings, device)
    out_dir = Path(out_dir)
    rows = []
    bar = None
    if progress:
        # here, not at the top: tqdm loads only for the callers that need it
        from tqdm import tqdm

        # one tick per window, so a single 1600-frame scan shows its progress too
        total = sum(predictor.n_windows(io.frames_shape(ref)[0]) for ref in refs)
        bar = tqdm(total=total, desc=f"predict {predictor.variant}", unit="window", file=sys.stderr)
    with atomic_path(out_dir / PREDICTIONS_FILE) as tmp, h5py.File(tmp, "w") as f:
        f.attrs.update(
            variant=predictor.variant,
            checkpoint=str(checkpoint),
            data_root=str(data_root),
            window=predictor.window,
            stride=settings.stride,
            mc_samples=settings.mc_samples,
            mc_seed=settings.mc_seed,
            image_size=np.asarray(predictor.image_size, dtype=np.int64),
            device=str(predictor.device),
        )
        if predictor.thresholds is not None:
            f.attrs.update(
                tau1=predictor.thresholds.tau1,
                tau2=predictor.thresholds.tau2,
                gate_estimator=predictor.gate_estimator,
            )
        if predictor.intervals is not None:
            f.attrs.update(interval_alpha=float(predictor.intervals["metrics"]["FD"]["alpha"]))
        needs_pixel_mm = predictor.classifier is not None or predictor.error_model is not None
        S = io.read_calib(io.calib_path(data_root))[0] if needs_pixel_mm else None
        for ref in refs:
            frames = io.read_frames(ref.frames_path)  # (N, H, W) uint8, original size
            if bar is not None:
                bar.set_postfix_str(ref.key)
            pixel_mm = None if S is None else model_pixel_mm(S, frames.shape[1:], predictor.image_size)
            pred = predictor.predict(frames, ref.key, progress=bar, pixel_mm=pixel_mm)
            g = f.create_group(f"scans/{ref.key}")
            g.attrs.update(
                subject=ref.subject,
                scan=ref.scan,
                n_frames=len(frames),
                image_size=np.asarray(frames.shape[1:], dtype=np.int64),
            )
            g.create_dataset("global_pred", data=pred.global_pred, track_times=False)
            g.create_dataset("local_params_pred", data=pred.local_params, track_times=False)
            if pred.sigma2 is not None:
                g.create_dataset("sigma2", data=pred.sigma2, track_times=False)
            if pred.level is not None:
                g.create_dataset("level", data=pred.level.astype(np.int8), track_times=False)
            if pred.gate_score is not None and predictor.gate_estimator != "mc_dropout":  # else it is sigma2
                g.create_dataset("gate_score", data=pred.gate_score, track_times=False)
            if pred.intervals is not None:  # the scan's intervals [0, upper] of FD and DE (mm)
                g.attrs.update(pred.intervals)
            rows.append(summary_row(ref.key, pred))
    if bar is not None:
        bar.close()
    table = pd.DataFrame(rows)
    with atomic_path(out_dir / SUMMARY_FILE) as tmp:
        table.to_csv(tmp, index=False)
    return table


def read_prediction_file(path: str | os.PathLike) -> dict[str, dict[str, np.ndarray]]:
    """{key: {"global_pred", ["sigma2", "level", "gate_score"]}} of a prediction file (this module's or the
    ``predict_scans`` rule's)."""
    path = Path(path)
    if path.is_dir():
        path = path / PREDICTIONS_FILE
    if not path.exists():
        raise DataError(f"{path}: prediction file not found")
    try:
        f = h5py.File(path, "r")
    except OSError as exc:
        raise DataError(f"{path}: cannot open as HDF5 ({exc})") from None
    with f:
        if "scans" not in f:
            raise DataError(f"{path}: no /scans group (not a prediction file)")
        out = {}
        for key, g in f["scans"].items():
            if "global_pred" not in g:
                raise DataError(f"{path}: scan {key} has no 'global_pred'")
            out[key] = {name: g[name][()] for name in ("global_pred", "sigma2", "level", "gate_score") if name in g}
    return out


# --------------------------------------------------------------------------- the pipeline's rules
def split_keys(split_path, split: str, report_path=None) -> tuple[list[str], list[str] | None]:
    """Subjects of ``split`` (split.json) and, with the validation report, the keys of its valid
    scans (bad scans skipped by ``data.skip_bad_scans`` stay out, as in the preprocess cache)."""
    splits = json.loads(Path(split_path).read_text())
    if split not in splits:
        raise DataError(f"{split_path}: no split named '{split}'")
    subjects = [str(s) for s in splits[split]]
    if report_path is None:
        return subjects, None

    report = json.loads(Path(report_path).read_text())
    wanted = {f"{int(s):03d}" for s in subjects}
    return subjects, [r.key for r in validated_refs(report) if f"{int(r.subject):03d}" in wanted]


def apply_best_model(
    cfg: Mapping[str, Any],
    variant: str,
    best_path,
    model_paths: Mapping[str, str | os.PathLike],
    data_root,
    split_path,
    split: str,
    out_dir,
    *,
    report_path=None,
    encoder=None,
    calibrations: Mapping[str, str | os.PathLike] | None = None,
    mc_calibrations: Mapping[str, str | os.PathLike] | None = None,
    acquisition=None,
    error_model=None,
    intervals: Mapping[str, str | os.PathLike] | None = None,
    threads: int = 1,
) -> pd.DataFrame:
    """Step ``apply_best_model`` (of the rule of that name): predict the ``split`` scans of the raw dataset root with the seed
    chosen by ``selection.select_best_seed`` (``best_path``), through ``predict_root`` exactly as the
    command line does. MC-dropout (uncertainty.k passes) for the variants whose ``stages`` name
    ``uncertainty`` when ``apply.uncertainty`` is on, and gate levels from the chosen
    seed's thresholds when ``calibrations`` ``{seed: thresholds.json}`` are given: the gate's
    estimator when it is one that applies here (``APPLY_GATES``; the acquisition estimator with its
    classifier file ``acquisition``, the error model with its file ``error_model``), else MC
    dropout's (``mc_calibrations``, the same form); with ``intervals`` ``{seed: intervals.json}``
    the chosen seed's trajectory intervals when they are of the estimator that gates here."""
    best = json.loads(Path(best_path).read_text())
    seed = str(best["seed"])
    if seed not in model_paths:
        raise DataError(f"{best_path}: seed {seed} has no model among {sorted(model_paths)}")
    subjects, keys = split_keys(split_path, split, report_path)
    mc = bool((cfg.get("apply") or {}).get("uncertainty", True)) and has_stage(cfg, variant, "uncertainty")
    calibration = gate_calibration(seed, calibrations, mc_calibrations, best_path) if mc else None
    interval_file = None
    if calibration is not None and intervals and seed in intervals:
        gate = load_thresholds(calibration).details.get("estimator", "mc_dropout")
        if json.loads(Path(intervals[seed]).read_text()).get("estimator") == gate:
            interval_file = intervals[seed]
    settings = settings_from_config(
        cfg,
        mc=mc,
        encoder=encoder,
        calibration=calibration,
        acquisition=acquisition if mc else None,
        error_model=error_model if mc else None,
        intervals=interval_file,
    )
    return predict_root(
        model_paths[seed],
        data_root,
        out_dir,
        settings,
        device=cfg.get("device", "cpu"),
        subjects=subjects,
        keys=keys,
        threads=threads,
    )


def gate_calibration(seed: str, calibrations, mc_calibrations, where) -> str | os.PathLike | None:
    """The thresholds file ``seed``'s gate uses here: its chosen estimator's (``calibrations``)
    when ``APPLY_GATES`` has it, else MC dropout's (``mc_calibrations``); None without either."""
    if not calibrations and not mc_calibrations:
        return None
    chosen, mc = (calibrations or {}).get(seed), (mc_calibrations or {}).get(seed)
    if chosen is not None and load_thresholds(chosen).details.get("estimator", "mc_dropout") in APPLY_GATES:
        return chosen
    if mc is None:
        known = sorted({*(calibrations or {}), *(mc_calibrations or {})})
        raise DataError(f"{where}: no gate thresholds for seed {seed} that apply here (seeds with thresholds: {known})")
    return mc


def score_apply_job(
    cfg: Mapping[str, Any],
    variant: str,
    split: str,
    best_path,
    pred_path,
    export_dir,
    data_root,
    out_csv,
    out_json,
    threads: int = 1,
) -> dict:
    """Step ``score_exports`` (rule ``apply_best_model``): score the export of every predicted scan (all must be there), write
    the per-scan CSV and the summary (+ variant, seed, split), log the means to MLflow."""
    set_threads(threads)
    best = json.loads(Path(best_path).read_text())
    expected = sorted(read_prediction_file(pred_path))
    chunk = int((cfg.get("evaluation") or {}).get("chunk_frames") or 4)
    table, missing = score_dir(export_dir, data_root, chunk_frames=chunk, expected=expected)
    if missing:
        raise DataError(f"{export_dir}: no export of predicted scan(s) {', '.join(missing[:3])}")

    write_per_scan_table(table.to_dict("records"), out_csv)
    summary = write_summary(
        out_json,
        summarise(table),
        variant=variant,
        seed=int(best["seed"]),
        split=split,
        selected_by={k: best[k] for k in ("metric", "value", "rule")},
    )
    with tracked_run(
        cfg.get("tracking"),
        run_name=f"apply {variant} seed{best['seed']}",
        rule="score_exports",
        stage="apply",
        variant=variant,
        seed=int(best["seed"]),
        dataset=(cfg.get("data") or {}).get("name", ""),
        config=cfg,
    ) as tracker:
        tracker.log_metrics(
            {f"apply_{split}_{name}": m["mean"] for name, m in summary["metrics"].items() if m["mean"] is not None}
        )
        tracker.log_artifact(out_csv)
    return summary


def tabulate_scores(summaries: Mapping[str, str | os.PathLike], out_csv) -> pd.DataFrame:
    """Rule ``tabulate_apply_scores``: one row per variant from the ``score_exports`` summaries: the seed applied, how it was
    chosen, and mean / SD over scans of GPE, GLE, LPE, LLE, their scores and final_score."""
    rows = []
    for variant, path in summaries.items():
        doc = json.loads(Path(path).read_text())
        row: dict[str, Any] = {
            "variant": variant,
            "seed": doc.get("seed"),
            "n_scans": doc.get("n_scans"),
            "selected_by": (doc.get("selected_by") or {}).get("metric"),
        }
        for name in SCORE_COLUMNS:
            m = (doc.get("metrics") or {}).get(name) or {}
            row[f"{name}_mean"] = m.get("mean")
            row[f"{name}_sd"] = m.get("sd")
        rows.append(row)
    table = pd.DataFrame(rows)
    with atomic_path(out_csv) as tmp:
        table.to_csv(tmp, index=False)
    return table


# --------------------------------------------------------------------------- command line
def load_config_file(path: str | os.PathLike | None) -> dict:
    """A pipeline config YAML as written (its flow / grouping / preprocess / uncertainty sections are
    used; no defaults filled: the command line's own defaults apply to what it leaves out)."""
    return {} if path is None else read_yaml_mapping(path)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--checkpoint", required=True, help="trained model.pt (results/models/<variant>/seed<s>/model.pt)"
    )
    parser.add_argument("--data", required=True, help="TUS-REC dataset root (training or validation/test layout)")
    parser.add_argument("--out", required=True, help="output folder (predictions.h5, summary.csv)")
    parser.add_argument(
        "--mc", type=int, default=0, metavar="K", help="MC-dropout passes (0: deterministic, no sigma^2)"
    )
    parser.add_argument(
        "--mc-seed",
        type=int,
        default=None,
        help="seed of the MC-dropout passes (default: the config's uncertainty.seed, else 0)",
    )
    parser.add_argument(
        "--calibration",
        default=None,
        help="gate thresholds JSON (tau1, tau2): adds per-frame levels (MC dropout's need --mc, the acquisition "
        "estimator's --acquisition)",
    )
    parser.add_argument(
        "--acquisition",
        default=None,
        help="the acquisition classifier JSON (results/uncertainty/<variant>/acquisition.json): gates on it",
    )
    parser.add_argument(
        "--error-model",
        default=None,
        help="the label-free error model (results/uncertainty/<variant>/error_model.pkl): gates on it (needs --mc)",
    )
    parser.add_argument(
        "--intervals",
        default=None,
        help="conformal intervals JSON (results/uncertainty/<variant>/seed<s>/intervals.json): each scan's FD and "
        "DE upper bounds beside its prediction (needs the --calibration of the same estimator)",
    )
    parser.add_argument("--device", default="cpu", choices=["cpu", "cuda", "auto"])
    parser.add_argument(
        "--image-size",
        type=int,
        nargs=2,
        metavar=("H", "W"),
        default=None,
        help="model resolution (default: the config's preprocess.image_size or the checkpoint's)",
    )
    parser.add_argument(
        "--config", default=None, help="pipeline config YAML the model was trained with (flow, grouping, preprocess)"
    )
    parser.add_argument("--encoder", default=None, help="contrastive frame encoder (variants with priors)")
    parser.add_argument("--window", type=int, default=None, help="frames per window (default: the checkpoint's)")
    parser.add_argument(
        "--stride", type=int, default=None, help="window stride in frames (default: the config's, else 1)"
    )
    parser.add_argument(
        "--batch-size", type=int, default=None, help="windows per forward pass (default: the config's, else 16)"
    )
    parser.add_argument("--subjects", nargs="+", default=None, help="only these subject ids (e.g. 050 051)")
    parser.add_argument("--threads", type=int, default=None, help="torch / OpenCV threads")


def main(args: argparse.Namespace) -> int:
    cfg = load_config_file(args.config)
    settings = settings_from_config(
        cfg,
        mc=args.mc > 0,
        image_size=tuple(args.image_size) if args.image_size else None,
        window=args.window,
        stride=args.stride,
        batch_size=args.batch_size,
        mc_samples=args.mc,
        mc_seed=args.mc_seed,
        encoder=args.encoder,
        calibration=args.calibration,
        acquisition=args.acquisition,
        error_model=args.error_model,
        intervals=args.intervals,
    )
    table = predict_root(
        args.checkpoint, args.data, args.out, settings, device=args.device, subjects=args.subjects, threads=args.threads
    )
    print(table.to_string(index=False, float_format=lambda v: f"{v:.4g}"))
    print(f"wrote {Path(args.out) / PREDICTIONS_FILE} and {Path(args.out) / SUMMARY_FILE}", file=sys.stderr)
    return 0
