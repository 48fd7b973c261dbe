"""The job of rule ``apply_best_model``: one variant's whole submission path in one process.

Four steps of the pipeline, each a tested function of its own module, run in sequence and named in
the job's log (``ultrasodm.core.rulekit.step``), so the Python / torch / MLflow start-up (~10 s)
is paid once per variant instead of four times:

1. ``select_best_model``: the seed with the best validation metric (``selection.select_best_seed``);
2. ``apply_best_model``: that seed's model on the RAW held-out scans (``apply.apply_best_model``,
   the ``ultrasodm predict`` path);
3. ``export_predictions``: the TUS-REC arrays GP, GL, LP, LL (``export.export_predictions``,
   ``ultrasodm export``);
4. ``score_exports``: the TUS-REC errors and scores from the exported arrays
   (``apply.score_apply_job``, ``ultrasodm score``).

The export (~15 MB per synthetic scan) is written to a temporary folder beside the outputs and
deleted once scored, unless ``apply.keep_exports`` keeps it as ``export/``. Only a kept export is
compressed (``apply.compression``, see ``export_compression``).
"""

from __future__ import annotations

import os
import shutil
import tempfile
from pathlib import Path
from typing import Any, Mapping

from ultrasodm.core.rulekit import step
from ultrasodm.core.utils import set_threads, write_json
from ultrasodm.submission.apply import apply_best_model, score_apply_job
from ultrasodm.submission.export import export_predictions
from ultrasodm.submission.layout import EXPORT_DIR, PREDICTIONS_FILE
from ultrasodm.submission.selection import select_best_seed

PathLike = str | os.PathLike


def export_compression(apply_cfg: Mapping[str, Any]) -> str:
    """The HDF5 filter of the export: ``apply.compression`` when ``apply.keep_exports`` keeps it,
    else ``"none"``. An export deleted once scored gains nothing from being small, and the filters
    are lossless (the scores are the same); LZF packing and unpacking 2 x 8 scans of 120 x 160 DDFs
    was ~5 s of the ~17 s job in the default run (profiled, 2-core machine)."""
    return apply_cfg.get("compression", "none") if apply_cfg.get("keep_exports") else "none"


def apply_variant_job(
    cfg: Mapping[str, Any],
    variant: str,
    split: str,
    val_summaries: Mapping[str, PathLike],
    model_paths: Mapping[str, PathLike],
    data_root: PathLike,
    split_path: PathLike,
    best_out: PathLike,
    out_dir: PathLike,
    scores_csv: PathLike,
    scores_json: PathLike,
    *,
    report_path: PathLike | None = None,
    encoder: PathLike | None = None,
    calibrations: Mapping[str, PathLike] | None = None,
    mc_calibrations: Mapping[str, PathLike] | None = None,
    acquisition: PathLike | None = None,
    error_model: PathLike | None = None,
    intervals: Mapping[str, PathLike] | None = None,
    threads: int = 1,
) -> dict:
    """Select, predict, export and score one variant on ``split``; ``val_summaries`` and
    ``model_paths`` are keyed by seed. Writes ``best_out`` (the choice), ``out_dir/predictions.h5``
    and ``summary.csv``, ``scores_csv`` / ``scores_json`` (and ``out_dir/export/`` with
    ``apply.keep_exports``). Returns the score summary."""
    apply_cfg = cfg.get("apply") or {}
    set_threads(threads)
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    with step("select_best_model"):
        best = select_best_seed(val_summaries, apply_cfg.get("select_metric", "final_score"))
        write_json(best_out, {"variant": variant, **best})
    with step("apply_best_model"):
        apply_best_model(
            cfg,
            variant,
            best_out,
            model_paths,
            data_root,
            split_path,
            split,
            out_dir,
            report_path=report_path,
            encoder=encoder,
            calibrations=calibrations,
            mc_calibrations=mc_calibrations,
            acquisition=acquisition,
            error_model=error_model,
            intervals=intervals,
            threads=threads,
        )
    predictions = out_dir / PREDICTIONS_FILE
    export_tmp = Path(tempfile.mkdtemp(prefix=f".{EXPORT_DIR}.", dir=out_dir))
    try:
        with step("export_predictions"):
            export_predictions(
                predictions,
                data_root,
                export_tmp,
                chunk_frames=int((cfg.get("evaluation") or {}).get("chunk_frames") or 4),
                compression=export_compression(apply_cfg),
            )
        with step("score_exports"):
            summary = score_apply_job(
                cfg, variant, split, best_out, predictions, export_tmp, data_root, scores_csv, scores_json, threads
            )
        if apply_cfg.get("keep_exports"):
            final = out_dir / EXPORT_DIR
            shutil.rmtree(final, ignore_errors=True)
            export_tmp.rename(final)  # the folder appears whole, once scored
    finally:
        shutil.rmtree(export_tmp, ignore_errors=True)
    return summary
