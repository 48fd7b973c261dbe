"""MC-dropout prediction of whole scans (step ``predict_uncertainty`` of rule ``calibrate_uncertainty``).

The sliding window is the inference module's (``ultrasodm.predict.window.predict_scan_params``): each
window of T frames gets K MC-dropout passes (``uncertainty.mc_dropout_predict``), giving per pair
the predictive mean mu (6) and sigma^2; a pair covered by several windows gets the mean of the
windows' mu and the mean of their sigma^2, i.e. sigma^2 is the expected spread of one window's
estimate (the quantity the streaming gate sees), not the (smaller) spread of the average. The N-1
mu are chained into T_{0<-i}. Every window batch is drawn with the same MC seed, as
``ultrasodm.submission.apply`` does, so ``ultrasodm predict --mc`` gives the same numbers for the same frames.

Output (the layout of ``results/predictions`` plus sigma^2, docs/design.md)::

    /scans/<key>/global_pred        float64 [N,4,4]  T_{0<-i} chained from mu
    /scans/<key>/local_params_pred  float64 [N-1,6]  mu of T_{t-1<-t}
    /scans/<key>/sigma2             float64 [N]      sigma_t^2, frame 0: 0
    /scans/<key>/aleatoric          float64 [N]      heteroscedastic variants only: the head's
                                                     predicted variance, summed over the 6 DoF
                                                     (same units as sigma_t^2), one deterministic
                                                     pass per window; frame 0: 0
    root attrs variant, split, window, stride, mc_samples, mc_seed, model
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import h5py
import numpy as np
import torch

from ultrasodm.core.errors import DataError
from ultrasodm.core.utils import atomic_path, resolve_device, set_threads
from ultrasodm.core.windows import parse_window
from ultrasodm.models.registry import load_model
from ultrasodm.uncertainty.heteroscedastic import aleatoric_sigma2
from ultrasodm.uncertainty.mc_dropout import mc_dropout_predict, scan_sigma2


def mc_predict_split(
    model_path: str | Path,
    files,
    out_path: str | Path,
    *,
    k: int,
    seed: int,
    passes_per_call: int | None = None,
    window: int | None = None,
    stride: int = 1,
    batch_size: int = 16,
    device: str = "cpu",
    threads: int = 1,
    split: str = "",
) -> dict:
    """Predict every scan of a split (``training.data.SplitFiles``) with K MC-dropout passes per
    window; write the file described in the module docstring. Returns a small summary."""
    # here, not at the top: it loads OpenCV, which importing this module does not
    from ultrasodm.predict.window import params_to_global, predict_scan_params
    from ultrasodm.training.data import load_split

    set_threads(threads)
    dev = resolve_device(device)
    model, record = load_model(model_path, map_location=dev)
    model.to(dev).eval()
    spec = record["spec"]
    if spec["model"] != "network":
        raise DataError(f"{model_path}: variant '{record['variant']}' has no network, hence no MC-dropout")
    files = files.for_spec(spec)
    data = load_split(files, in_memory=False)  # read scan by scan (predict_scans)
    T = parse_window(window or record.get("window", 7))  # frames, or the whole scan (as predict_scans)
    hetero = bool(spec.get("heteroscedastic", False))

    def predict(batch: dict) -> torch.Tensor:
        batch = {name: v for name, v in batch.items() if name not in ("local", "local_params")}
        mu, sigma2 = mc_dropout_predict(model, batch, k, seed, passes_per_call)  # (b, T-1, 6), (b, T-1)
        cols = [mu, sigma2.unsqueeze(-1)]
        if hetero:
            cols.append(aleatoric_sigma2(model, batch).unsqueeze(-1))
        return torch.cat(cols, dim=-1)  # (b, T-1, 7 or 8)

    t0 = time.perf_counter()
    n_frames = 0
    with atomic_path(out_path) as tmp, h5py.File(tmp, "w") as f:
        f.attrs.update(
            variant=record["variant"],
            split=split,
            window=T,
            stride=int(stride),
            mc_samples=int(k),
            mc_seed=int(seed),
            model=str(model_path),
            heteroscedastic=hetero,
        )
        for scan in data.scans:
            merged = predict_scan_params(predict, scan.loaded(), data.has, T, stride, batch_size, dev)  # (N-1, 7)
            g = f.create_group(f"scans/{scan.key}")
            g["local_params_pred"] = merged[:, :6]
            g["global_pred"] = params_to_global(merged[:, :6])
            g["sigma2"] = scan_sigma2(merged[:, 6])
            if hetero:
                g["aleatoric"] = scan_sigma2(merged[:, 7])
            n_frames += scan.n_frames
    seconds = time.perf_counter() - t0
    print(
        f"MC-dropout ({k} passes) predicted {len(data.scans)} scans ({n_frames} frames) of {files.cache} "
        f"in {seconds:.1f} s",
        file=sys.stderr,
    )
    return {"scans": len(data.scans), "frames": n_frames, "window": T, "k": int(k), "seconds": round(seconds, 2)}


def read_uncertainty_predictions(path: str | Path) -> dict[str, dict[str, np.ndarray]]:
    """``{key: {"global_pred": (N,4,4), "sigma2": (N,)}}`` of a file written by ``mc_predict_split``,
    or ``{key: {"global_pred", "gate_score": (N,), "score_<name>": (N,) of every estimator}}`` of a
    gate file (``ultrasodm.hitl.compare``: ``gate_score`` is the chosen estimator's), plus
    ``local_params_pred`` (N-1, 6) and ``aleatoric`` (N,) where the file has them."""
    path = Path(path)
    if not path.exists():
        raise DataError(f"{path}: prediction file not found")
    out = {}
    with h5py.File(path, "r") as f:
        if "scans" not in f:
            raise DataError(f"{path}: no /scans group")
        for key, g in f["scans"].items():
            if "global_pred" not in g or ("sigma2" not in g and "gate_score" not in g):
                raise DataError(
                    f"{path}: scan {key} lacks global_pred, or sigma2 and gate_score (not an MC-dropout or gate file)"
                )
            out[key] = {
                name: g[name][()]
                for name in g
                if name in ("global_pred", "sigma2", "gate_score", "local_params_pred", "aleatoric")
                or name.startswith("score_")
            }
    return out
