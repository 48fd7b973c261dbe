"""Per-frame table of a split: the evidence every HITL evaluation reads.

One row per frame t >= 1 of every scan (frame 0 is the reference and has no local pose):
key, frame, gate_score (the score that gates: the chosen estimator's in a gate file, MC-dropout
sigma^2 in an MC-dropout file), mc_sigma2 (the MC-dropout sigma^2), mu_0..mu_5 (the
predicted local parameters, where the file has them), error_mm (``calibration.local_point_error`` of
the predicted mu against the ground truth, original-image mm), ``score_<estimator>`` of every compared estimator when the file is
a gate file (``ultrasodm.hitl.compare``), event (simulator code, or -1 when the data carry none) and, when
a flow file is given, the relative diagnostics of ``ultrasodm.uncertainty.diagnostics``.
"""

from __future__ import annotations

import h5py
import numpy as np
import pandas as pd

from ultrasodm.core.errors import DataError
from ultrasodm.core.geometry import global_to_local
from ultrasodm.data.preprocess import open_cache
from ultrasodm.predict.mc import read_uncertainty_predictions
from ultrasodm.uncertainty.calibration import local_point_error
from ultrasodm.uncertainty.diagnostics import relative_features


def _flow_of(f: h5py.File | None, path, key: str, n_frames: int) -> np.ndarray | None:
    if f is None:
        return None
    if key not in f.get("scans", {}):
        raise DataError(f"{path}: no flow for scan {key}")
    flow = f["scans"][key]["flow"][()].astype(np.float32)  # (N-1, 2, h, w)
    if len(flow) != n_frames - 1:
        raise DataError(f"{path}: scan {key} has {len(flow)} flow pairs for {n_frames} frames")
    return flow


def frame_table(pred_path, cache_path, flow_path=None, history: int = 30) -> pd.DataFrame:
    """Rows for every frame t >= 1 of the split (see the module docstring)."""
    preds = read_uncertainty_predictions(pred_path)
    rows = []
    flow_file = h5py.File(flow_path, "r") if flow_path is not None else None
    try:
        with open_cache(cache_path) as cache:
            missing = [k for k in cache.keys if k not in preds]
            if missing:
                raise DataError(f"{pred_path}: no prediction for scan(s) {', '.join(missing[:5])} of {cache_path}")
            for key in cache.keys:
                scan = cache.read(key, ("global", "events", "frames"))
                p = preds[key]
                n = scan["n_frames"]
                if p["global_pred"].shape != scan["global"].shape:
                    raise DataError(f"{pred_path}: scan {key} has {len(p['global_pred'])} frames, the cache {n}")
                err = local_point_error(
                    global_to_local(p["global_pred"]), global_to_local(scan["global"]), cache.S_orig, cache.orig_size
                )  # (N-1,)
                events = scan["events"] if scan["events"] is not None else np.full(n, -1)
                table = {
                    "key": key,
                    "frame": np.arange(1, n),
                    # the score that gates: the chosen estimator's in a gate file, else MC dropout's
                    "gate_score": p.get("gate_score", p.get("sigma2"))[1:],
                    "error_mm": err,
                    "event": np.asarray(events, dtype=np.int64)[1:],
                    # every estimator's score where the file is a gate file (ultrasodm.hitl.compare)
                    **{name: v[1:] for name, v in p.items() if name.startswith("score_")},
                    # the MC-dropout sigma^2 whichever estimator gates (the error model reads it)
                    "mc_sigma2": p.get("score_mc_dropout", p.get("sigma2"))[1:],
                }
                if "local_params_pred" in p:  # the predicted local motion mu_t (rad, mm)
                    table.update({f"mu_{i}": p["local_params_pred"][:, i] for i in range(6)})
                flow = _flow_of(flow_file, flow_path, key, n)
                if flow is not None:
                    pixel_mm = (cache.S_model[0, 0], cache.S_model[1, 1])  # mm per model-resolution pixel
                    feats = relative_features(scan["frames"], flow, history=history, pixel_mm=pixel_mm)
                    table.update({name: v[1:] for name, v in feats.items()})
                rows.append(pd.DataFrame(table))
    finally:
        if flow_file is not None:
            flow_file.close()
    return pd.concat(rows, ignore_index=True)
