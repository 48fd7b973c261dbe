"""Score TUS-REC exports (``ultrasodm.submission.export``) against the ground truth of a dataset root:
``ultrasodm score --pred DIR --data ROOT``.

Per scan, the four challenge errors in mm (metrics.md, "Official TUS-REC metrics"),

    GPE = mean over i >= 1 and all pixels p of || D_G^gt(i, p) - GP(i, p) ||    (LPE with LP)
    GLE = mean over landmarks of || D_G^gt(l) - GL(l) ||                         (LLE with LL)

and their TUS-REC2025 normalised scores X_score = 1 - X / X_identity with ``final_score`` their
mean (``ultrasodm.metrics.tusrec.normalised_score``). The ground-truth DDFs come from the data's
``tforms`` and ``calib_matrix.csv`` through the same ``ddf_chunks`` / ``landmark_ddf`` as the
export and ``tusrec_metrics``; the exported arrays are read ``chunk_frames`` frames at a time, so
scoring a 1600-frame full-size scan needs memory for a few frames only. Only the export files and
the data are needed: a user can check a submission without the pipeline.
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path
from typing import Iterable, Sequence

import h5py
import numpy as np
import pandas as pd

from ultrasodm.core.errors import DataError
from ultrasodm.core.geometry import global_to_local, global_transforms
from ultrasodm.core.utils import write_json
from ultrasodm.data import io
from ultrasodm.metrics import DEFAULT_CHUNK_FRAMES, ddf_chunks, landmark_ddf, summarise, write_per_scan_table
from ultrasodm.metrics.tusrec import SCORED, scores_from_errors
from ultrasodm.submission.export import list_exports, open_export

SCORE_COLUMNS = [*SCORED, *(f"{n}_score" for n in SCORED), "final_score"]


# --------------------------------------------------------------------------- pure scoring
def _pixel_errors(
    gt_chunks: Iterable[tuple[slice, np.ndarray]], pred: h5py.Dataset | np.ndarray
) -> tuple[float, float]:
    """(mean ||D_gt - D_pred||, mean ||D_gt||) over frames and pixels; ``pred`` [N-1, 3, P] is read
    one chunk of rows at a time (an h5py dataset is never loaded whole)."""
    err_sum = identity_sum = 0.0
    count = 0
    for rows, d_gt in gt_chunks:  # (n, 3, P) float64
        d_pred = np.asarray(pred[rows], dtype=np.float64)  # (n, 3, P)
        identity_sum += np.sqrt(np.einsum("nkp,nkp->np", d_gt, d_gt)).sum()
        diff = np.subtract(d_gt, d_pred, out=d_pred)
        err_sum += np.sqrt(np.einsum("nkp,nkp->np", diff, diff)).sum()
        count += diff.shape[0] * diff.shape[2]
    return err_sum / count, identity_sum / count


def _landmark_errors(d_gt: np.ndarray, d_pred: np.ndarray) -> tuple[float, float]:
    """(mean ||D_gt - D_pred||, mean ||D_gt||) over landmarks; both (3, L)."""
    d_pred = np.asarray(d_pred, dtype=np.float64)
    return float(np.linalg.norm(d_gt - d_pred, axis=0).mean()), float(np.linalg.norm(d_gt, axis=0).mean())


def score_export(
    export_file: str | os.PathLike,
    T_gt,
    S,
    image_size: Sequence[int],
    landmarks=None,
    *,
    chunk_frames: int = DEFAULT_CHUNK_FRAMES,
) -> dict:
    """TUS-REC errors and normalised scores of one exported scan against ground-truth global
    transforms ``T_gt`` (N, 4, 4) T_{0<-i}, the ORIGINAL ``S`` and ``image_size`` (H, W).

    Returns the keys of ``ultrasodm.metrics.tusrec_metrics`` (``GPE, LPE[, GLE, LLE]``, each
    ``_identity`` and ``_score``, ``final_score``), so the two can be compared one to one."""
    T_gt = np.asarray(T_gt, dtype=np.float64)
    H, W = int(image_size[0]), int(image_size[1])
    local_gt = global_to_local(T_gt)  # (N-1, 4, 4)
    with open_export(export_file) as ex:
        path = ex.path
        if ex.n_ddf_frames != T_gt.shape[0] - 1 or ex.n_pixels != H * W:
            raise DataError(
                f"{path}: 'GP' is [{ex.n_ddf_frames},3,{ex.n_pixels}], the scan needs "
                f"[{T_gt.shape[0] - 1},3,{H * W}] ({T_gt.shape[0]} frames of {H} x {W})"
            )
        errors = {
            "GPE": _pixel_errors(ddf_chunks(T_gt, S, (H, W), chunk_frames, kind="global", dtype=np.float64), ex["GP"]),
            "LPE": _pixel_errors(
                ddf_chunks(local_gt, S, (H, W), chunk_frames, kind="local", dtype=np.float64), ex["LP"]
            ),
        }
        n_lm = 0 if landmarks is None else len(landmarks)
        if n_lm:
            if ex.n_landmarks != n_lm:
                raise DataError(f"{path}: 'GL' holds {ex.n_landmarks} landmarks, the scan has {n_lm}")
            gl_gt = landmark_ddf(T_gt, S, landmarks, kind="global", image_size=(H, W), dtype=np.float64)
            ll_gt = landmark_ddf(local_gt, S, landmarks, kind="local", image_size=(H, W), dtype=np.float64)
            errors["GLE"] = _landmark_errors(gl_gt, ex["GL"][()])
            errors["LLE"] = _landmark_errors(ll_gt, ex["LL"][()])
    if not all(np.isfinite(e) for e, _ in errors.values()):
        raise DataError(f"{path}: the export contains NaN or infinite values")
    return scores_from_errors(errors)


# --------------------------------------------------------------------------- dataset level
def scan_truth(ref: io.ScanRef, C: np.ndarray) -> tuple[np.ndarray, tuple[int, int], np.ndarray | None]:
    """Ground truth of one scan: global transforms (N, 4, 4), image size (H, W), landmarks or None."""
    n, H, W = io.frames_shape(ref)
    tforms = io.read_tforms(ref.tforms_path)
    if len(tforms) != n:
        raise DataError(f"{ref.tforms_path}: 'tforms' has {len(tforms)} rows, 'frames' has {n}")
    landmarks = io.read_landmarks(ref.landmarks_path).get(ref.scan) if ref.landmarks_path else None
    return global_transforms(tforms, C), (H, W), landmarks


def score_dir(
    pred_dir: str | os.PathLike,
    data_root: str | os.PathLike,
    *,
    out_csv: str | os.PathLike | None = None,
    out_json: str | os.PathLike | None = None,
    chunk_frames: int = DEFAULT_CHUNK_FRAMES,
    expected: Sequence[str] | None = None,
    progress: bool = False,
) -> tuple[pd.DataFrame, list[str]]:
    """Score every export ``<pred_dir>/<key>.h5`` against scan ``key`` of ``data_root`` (either
    layout). Returns (per-scan table: ``key`` + ``SCORE_COLUMNS`` + identity errors, sorted by key;
    keys of the ``expected`` scans, default every scan of the data, without an export). An export of
    a scan the data lack is a DataError.
    ``out_csv`` / ``out_json`` also write the table and its mean/SD summary."""
    exports = list_exports(pred_dir)
    if not exports:
        raise DataError(f"{pred_dir}: no export files (<key>.h5)")
    refs = {ref.key: ref for ref in io.list_scans(data_root)}
    unknown = [k for k in exports if k not in refs]
    if unknown:
        raise DataError(
            f"{exports[unknown[0]]}: scan '{unknown[0]}' is not in {data_root}"
            + (f" (and {len(unknown) - 1} more)" if len(unknown) > 1 else "")
        )
    S, C = io.read_calib(io.calib_path(data_root))  # ORIGINAL S: the exports are at full size
    rows = []
    keys = list(exports)
    if progress:
        # here, not at the top: tqdm loads only for the callers that need it
        from tqdm import tqdm

        keys = tqdm(keys, desc="score", unit="scan", file=sys.stderr)
    for key in keys:
        T_gt, size, landmarks = scan_truth(refs[key], C)
        metrics = score_export(exports[key], T_gt, S, size, landmarks, chunk_frames=chunk_frames)
        rows.append({"key": key, **metrics})
    missing = [k for k in (refs if expected is None else expected) if k not in exports]
    table = pd.DataFrame(rows)
    ordered = ["key", *[c for c in SCORE_COLUMNS if c in table.columns]]
    table = table[ordered + [c for c in table.columns if c not in ordered]]
    if out_csv is not None:
        write_per_scan_table(table.to_dict("records"), out_csv)
    if out_json is not None:
        write_json(
            out_json,
            {"pred_dir": str(pred_dir), "data_root": str(data_root), "missing_exports": missing, **summarise(table)},
        )
    return table, missing


def format_table(table: pd.DataFrame) -> str:
    """The per-scan table plus a ``mean`` row, as fixed-width text for the terminal."""
    cols = [c for c in SCORE_COLUMNS if c in table.columns]
    shown = table[["key", *cols]].copy()
    mean = {"key": "mean", **{c: table[c].mean() for c in cols}}
    shown = pd.concat([shown, pd.DataFrame([mean])], ignore_index=True)
    return shown.to_string(index=False, float_format=lambda v: f"{v:.4f}")


# --------------------------------------------------------------------------- command line
def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--pred", required=True, help="folder of export files <key>.h5 (ultrasodm export)")
    parser.add_argument("--data", required=True, help="TUS-REC dataset root with the ground truth (either layout)")
    parser.add_argument("--out", default=None, help="per-scan CSV to write (default: <pred>/scores.csv)")
    parser.add_argument(
        "--chunk-frames", type=int, default=DEFAULT_CHUNK_FRAMES, help="frames per DDF chunk (memory vs speed)"
    )


def main(args: argparse.Namespace) -> int:
    out_csv = Path(args.out) if args.out else Path(args.pred) / "scores.csv"
    table, missing = score_dir(
        args.pred,
        args.data,
        out_csv=out_csv,
        out_json=out_csv.with_suffix(".json"),
        chunk_frames=args.chunk_frames,
        progress=True,
    )
    print(format_table(table))
    if missing:
        print(f"note: {len(missing)} scan(s) of {args.data} have no export (first: {missing[0]})", file=sys.stderr)
    print(f"wrote {out_csv}", file=sys.stderr)
    return 0
