"""The jobs of the closed-loop reacquisition rules (rules/hitl.smk): ``reacquire_critical`` (the
simulator re-renders the critical frames, the scan is estimated again) and ``plot_reacquisition``."""

from __future__ import annotations

import sys
import zlib
from typing import Any, Mapping

import numpy as np
import pandas as pd

from ultrasodm.core.geometry import global_to_local
from ultrasodm.core.utils import set_threads, write_json
from ultrasodm.data import io
from ultrasodm.hitl.jobkit import gate_name, track, write_csv
from ultrasodm.hitl.reacquisition import (
    CONDITIONS,
    critical_frames,
    random_frames,
    reacquired_local_error,
    replace_frames,
    true_poses,
)
from ultrasodm.metrics import trajectory_metrics
from ultrasodm.uncertainty.calibration import local_point_error
from ultrasodm.uncertainty.gate import load_thresholds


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
    the predictor's own gate (``predict.scan.ScanPredictor``): MC dropout's levels, or, for
    the acquisition estimator, its saved classifier (``classifier_path``) on the diagnostics of the
    frames the predictor resized and the flow it computed, for the error model its saved model
    (``error_model_path``) on those and the predictor's MC dropout; for the other estimators (which
    need every seed's network) that column is empty."""

    # here, not at the top: it loads OpenCV, which importing this module does not
    from ultrasodm.data.preprocess import open_cache

    # here, not at the top: it loads torch and OpenCV, which importing this module does not
    from ultrasodm.predict.scan import APPLY_GATES, ScanPredictor, model_pixel_mm, settings_from_config

    # here, not at the top: it loads torch, which importing this module does not
    from ultrasodm.simulate import load_phantom, render

    # here, not at the top: it loads torch and OpenCV, which importing this module does not
    from ultrasodm.submission.apply import select_refs
    from ultrasodm.training.data import evenly_spaced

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
    write_csv(table, table_out)
    summary = {
        "variant": variant,
        "seed": int(seed),
        "estimator": estimator,
        "scans": int(table["key"].nunique()),
        "conditions": reacquisition_summary(table),
    }
    write_json(summary_out, summary)
    with track(cfg, "reacquire_critical", variant, int(seed)) as tracker:
        tracker.log_metrics(
            {f"reacq_{c['condition']}_{m}": c[f"{m}_mean"] for c in summary["conditions"] for m in ("FD", "DE")}
        )
        tracker.log_artifact(table_out)
    return summary


def _critical_after(pred) -> int | None:
    """Critical frames of a condition's scan (its raw frames, re-rendered ones in place) by the
    gate's estimator (None where the predictor does not gate)."""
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
    # here, not at the top: it loads matplotlib, which importing this module does not
    from ultrasodm.hitl.figures import reacquisition_figure, save_figure

    table = pd.concat([pd.read_csv(p) for p in tables.values()], ignore_index=True)
    summary = pd.DataFrame(reacquisition_summary(table))
    write_csv(summary, table_out)
    gates = ", ".join(
        sorted(
            {
                f"{v}: {gate_name(e)}"
                for v, e in zip(table["variant"], table.get("estimator", ["mc_dropout"] * len(table)))
            }
        )
    )
    save_figure(reacquisition_figure(summary.to_dict("records"), gates), png_out, pdf_out)
    return summary
