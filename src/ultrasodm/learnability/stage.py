"""The learnability stage: can anything learn the poses from these frames, before any network does?

Run on the preprocess caches and flow files of two splits (fit on ``train``, measured on ``val``),
no network, a minute or two on one core. Four parts, all in one long table
(``reports/tables/learnability.csv``, columns ``section, group, dof, metric, value, unit``):

1. ``audit``: the labels by protocol group (all, Par, Per, and each plane x direction): the global
   mean of the frame-to-frame parameters, the mean |per-scan mean| and the mean within-scan SD,
   per degree of freedom (degrees, mm). A global mean near 0 with large per-scan means says the
   direction of travel has to be read from the frames; a within-scan SD larger than the per-scan
   mean says frame-to-frame jitter dominates the point loss.
2. ``ceilings``: FD, DE (mm) and GPE score of simple predictions, through the project's metrics on
   the original image size: ``no_motion`` (identity), ``linear`` (the training set's mean local
   transform, the Linear row), ``scan_mean`` (each scan's own mean: the best constant motion),
   ``in_plane_perfect`` (a1, tx, ty true, a2, a3, tz at the training mean), ``smoothed_gt`` (the
   true parameters averaged over ``smooth_frames``: what a model blind to jitter could reach),
   ``probe``, ``probe_network`` and ``probe_window`` (below).
3. ``probe``: closed-form ridge regression from the pair features of ``features.py`` to the six
   parameters, fit on the training split, one per scanning plane (``per_plane``), its signed cues
   also averaged over ``direction_context`` pairs on each side: what the frames carry. R^2 per
   degree of freedom and plane on the evaluation split, and the FD of its chained prediction (a
   ceiling row). ``probe_window`` is the same map pooled over the planes and seeing only the
   ``context`` pairs on each side, about the networks' 7-frame window: what a linear map reads
   from a network's own window. ``probe_network`` is ``probe_window`` given, in addition, what the
   flow variants' flow context gives them (``network_context``: the signed cues averaged over the
   pairs ending at each pair, causal): the same information as a flow variant, the row to read the
   networks against (a network below it leaves information on the table that a linear map uses).
4. ``decorrelation``: 1 - NCC between frames i and i + lag (1..max_lag) at model resolution against
   the elevational displacement of the image centre between them, binned, per plane.

``compare`` rows (when ``compare_split`` is set, e.g. ``test``): the same ceilings, the probe
fitted on the fit split as before, on a second split, so that the networks' test results can be
read against them (nothing is chosen on it; the criterion stays on ``eval_split``).

``criterion`` rows: the (full) probe's FD over the no-motion FD per plane, passing when at most
``pass_ratio`` (0.5): a linear map of flow and similarity features must at least halve the drift
of not moving at all, or no network can be expected to learn from these frames in a few hundred steps.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Mapping, Sequence

import h5py
import numpy as np
import pandas as pd

from ultrasodm.core import geometry
from ultrasodm.core.errors import DataError
from ultrasodm.core.utils import atomic_path
from ultrasodm.data.preprocess import open_cache
from ultrasodm.learnability.features import feature_names, probe_features, scan_base_features, window_mean
from ultrasodm.learnability.figure import plot_learnability, table_markdown
from ultrasodm.learnability.probe import Ridge, fit_ridge, r2_score
from ultrasodm.metrics import trajectory_metrics, tusrec_metrics
from ultrasodm.priors.flow import ncc

DOFS = ("a1", "a2", "a3", "tx", "ty", "tz")
IN_PLANE = (0, 3, 4)  # a1 (rotation about the elevational axis z), tx, ty
DOF_UNITS = ("deg", "deg", "deg", "mm", "mm", "mm")
PLANES = ("Par", "Per")
CEILINGS = (
    "no_motion",
    "linear",
    "scan_mean",
    "in_plane_perfect",
    "smoothed_gt",
    "probe_window",
    "probe_network",
    "probe",
)
COLUMNS = ("section", "group", "dof", "metric", "value", "unit")
DEFAULTS = {
    "fit_split": "train",
    "eval_split": "val",
    "compare_split": None,
    "context": 2,
    "direction_context": 15,
    "per_plane": True,
    "network_context": 0,
    "ridge_alpha": 1.0e-2,
    "smooth_frames": 9,
    "pass_ratio": 0.5,
    "decorrelation": {"max_lag": 8, "bin_mm": 0.25, "max_mm": 3.0},
}


def protocol_parts(scan: str) -> tuple[str, str]:
    """(plane, direction) of a TUS-REC scan name such as ``LH_Par_C_DtP``; ``("other", "other")``
    for names that do not follow the protocol pattern."""
    parts = scan.split("_")
    plane = parts[1] if len(parts) >= 4 and parts[1] in PLANES else "other"
    direction = parts[3] if len(parts) >= 4 and parts[3] in ("DtP", "PtD") else "other"
    return plane, direction


def _to_units(params: np.ndarray) -> np.ndarray:
    """Parameters (..., 6) with the rotations in degrees (tables and audits)."""
    return np.asarray(params) * np.array([180 / np.pi] * 3 + [1.0] * 3)


# --------------------------------------------------------------------------- inputs
def load_scans(cache_path, flow_path) -> tuple[list[dict], dict]:
    """Every scan of a cache with its flow: ``[{key, scan, plane, direction, frames, global,
    local_params, flow}]`` and the geometry ``{S_orig, orig_size, image_size}``."""
    scans = []
    with open_cache(cache_path) as cache:
        geo = {"S_orig": cache.S_orig, "orig_size": cache.orig_size, "image_size": cache.image_size}
        try:
            flow_file = h5py.File(flow_path, "r")
        except OSError as exc:
            raise DataError(f"{flow_path}: cannot open flow file ({exc})") from None
        with flow_file:
            for key in cache.keys:
                if "scans" not in flow_file or key not in flow_file["scans"]:
                    raise DataError(f"{flow_path}: no flow for scan '{key}' of {cache_path}")
                item = cache.read(key, ["frames", "global", "local_params"])
                flow = flow_file["scans"][key]["flow"][()].astype(np.float32)
                if flow.shape != (item["n_frames"] - 1, 2, *cache.image_size):
                    raise DataError(
                        f"{flow_path}: scan '{key}' flow is {list(flow.shape)}, expected "
                        f"[{item['n_frames'] - 1}, 2, {cache.image_size[0]}, {cache.image_size[1]}]"
                    )
                plane, direction = protocol_parts(item["scan"])
                scans.append({**item, "plane": plane, "direction": direction, "flow": flow})
    if not scans:
        raise DataError(f"{cache_path}: no scans")
    return scans, geo


# --------------------------------------------------------------------------- 1. audit
def label_audit(scans: Sequence[Mapping]) -> list[dict]:
    """Rows of the label audit (module docstring, part 1)."""
    groups = {"all": list(scans)}
    for plane in PLANES:
        groups[plane] = [s for s in scans if s["plane"] == plane]
        for direction in ("DtP", "PtD"):
            groups[f"{plane}_{direction}"] = [s for s in scans if s["plane"] == plane and s["direction"] == direction]
    rows = []
    for group, members in groups.items():
        if not members:
            continue
        params = [_to_units(s["local_params"]) for s in members]
        pooled = np.concatenate(params)
        scan_means = np.stack([p.mean(axis=0) for p in params])
        within = np.stack([p.std(axis=0) for p in params])
        for d, (dof, unit) in enumerate(zip(DOFS, DOF_UNITS)):
            rows += [
                {
                    "section": "audit",
                    "group": group,
                    "dof": dof,
                    "metric": "global_mean",
                    "value": pooled[:, d].mean(),
                    "unit": f"{unit}/frame",
                },
                {
                    "section": "audit",
                    "group": group,
                    "dof": dof,
                    "metric": "mean_abs_scan_mean",
                    "value": np.abs(scan_means[:, d]).mean(),
                    "unit": f"{unit}/frame",
                },
                {
                    "section": "audit",
                    "group": group,
                    "dof": dof,
                    "metric": "within_scan_sd",
                    "value": within[:, d].mean(),
                    "unit": f"{unit}/frame",
                },
            ]
        rows.append(
            {
                "section": "audit",
                "group": group,
                "dof": "",
                "metric": "n_scans",
                "value": float(len(members)),
                "unit": "",
            }
        )
    return rows


# --------------------------------------------------------------------------- 2.-3. ceilings and probe
def chained_metrics(T_gt: np.ndarray, params: np.ndarray, geo: Mapping) -> dict:
    """FD, DE and GPE score of the prediction ``params`` (N-1, 6) chained from frame 0."""
    T_pred = geometry.chain_local(geometry.params_to_matrix(params))
    traj = trajectory_metrics(T_gt, T_pred, geo["S_orig"], geo["orig_size"])
    tus = tusrec_metrics(T_gt, T_pred, geo["S_orig"], geo["orig_size"])
    return {"FD": traj["FD"], "DE": traj["DE"], "GPE_score": tus["GPE_score"]}


def ceiling_predictions(scan: Mapping, train_mean: np.ndarray, smooth_frames: int) -> dict[str, np.ndarray]:
    """The simple predictions of one scan (every ceiling but the probe), local parameters (N-1, 6)."""
    y = np.asarray(scan["local_params"], dtype=np.float64)
    in_plane = np.broadcast_to(train_mean, y.shape).copy()
    in_plane[:, IN_PLANE] = y[:, IN_PLANE]
    return {
        "no_motion": np.zeros_like(y),
        "linear": np.broadcast_to(train_mean, y.shape).copy(),
        "scan_mean": np.broadcast_to(y.mean(axis=0), y.shape).copy(),
        "in_plane_perfect": in_plane,
        "smoothed_gt": window_mean(y, max(0, (int(smooth_frames) - 1) // 2)),
    }


def _base(scan: dict) -> np.ndarray:
    """The scan's pair features, computed once (both probes and both splits' rows use them)."""
    if "base" not in scan:
        scan["base"] = scan_base_features(scan["frames"], scan["flow"])
    return scan["base"]


@dataclass(frozen=True)
class Probe:
    """A linear probe fitted on the fit split: one ridge map per scanning plane (key ``Par`` /
    ``Per``) and one pooled over every scan (key ``all``, used for scans of another plane or when
    not ``per_plane``). Its features are the costly part: fitted once, it scores the evaluation
    split and the comparison split alike."""

    ridges: dict[str, Ridge]  # "all" | plane -> its ridge map
    context: int
    direction_context: int | None
    causal: bool  # direction_context: the pairs ending at each pair (True) or on each side
    train_mean: np.ndarray  # (6,) the fit split's mean local parameters (the Linear ceiling)
    n_features: int
    n_train_pairs: int

    def features(self, scan: dict) -> np.ndarray:
        return probe_features(_base(scan), self.context, self.direction_context, self.causal)

    def predict(self, scan: dict) -> np.ndarray:
        """Local parameters (N-1, 6) of one scan."""
        return self.ridges.get(scan["plane"], self.ridges["all"]).predict(self.features(scan))


def fit_probe(
    train: Sequence[dict],
    alpha: float,
    context: int,
    direction_context: int | None = None,
    per_plane: bool = False,
    causal: bool = False,
) -> Probe:
    def fit(scans):
        X = np.concatenate([probe_features(_base(s), context, direction_context, causal) for s in scans])
        return fit_ridge(X, np.concatenate([s["local_params"] for s in scans]), alpha), X.shape

    ridges = {}
    ridges["all"], (n_pairs, n_features) = fit(train)
    assert len(feature_names(context, direction_context)) == n_features
    if per_plane:
        for plane in PLANES:
            members = [s for s in train if s["plane"] == plane]
            if members:
                ridges[plane] = fit(members)[0]
    Y_mean = np.concatenate([s["local_params"] for s in train]).mean(axis=0)
    return Probe(ridges, int(context), direction_context, bool(causal), Y_mean, n_features, n_pairs)


def fit_probes(train: Sequence[dict], cfg: Mapping) -> dict[str, Probe]:
    """The three probes of the stage: ``probe`` (per plane, long direction context: the
    criterion), ``probe_window`` (pooled, the networks' window) and ``probe_network`` (pooled, the
    window and the causal ``network_context``: what a flow variant sees)."""
    alpha, context = float(cfg["ridge_alpha"]), int(cfg["context"])
    network_context = int(cfg.get("network_context") or 0)
    return {
        "probe": fit_probe(train, alpha, context, cfg.get("direction_context"), bool(cfg.get("per_plane", False))),
        "probe_window": fit_probe(train, alpha, context),
        "probe_network": fit_probe(train, alpha, context, network_context, causal=True),
    }


def probe_and_ceilings(probes: Mapping[str, Probe], evals: Sequence[dict], geo: Mapping, cfg: Mapping) -> list[dict]:
    """Rows of parts 2 and 3 (and the criterion rows) for the evaluation scans."""
    train_mean = probes["probe"].train_mean
    per_scan = []  # (plane, ceiling, metrics)
    preds, ys, planes = [], [], []
    for s in evals:
        candidates = ceiling_predictions(s, train_mean, cfg["smooth_frames"])
        for name, probe in probes.items():
            candidates[name] = probe.predict(s)
        for name in CEILINGS:
            per_scan.append((s["plane"], name, chained_metrics(s["global"], candidates[name], geo)))
        preds.append(candidates["probe"])
        ys.append(s["local_params"])
        planes.append(np.full(len(s["local_params"]), s["plane"]))
    rows = []
    groups = ["all"] + [p for p in PLANES if any(s["plane"] == p for s in evals)]
    fd = {}
    for group in groups:
        for name in CEILINGS:
            ms = [m for plane, c, m in per_scan if c == name and (group == "all" or plane == group)]
            for metric, unit in (("FD", "mm"), ("DE", "mm"), ("GPE_score", "")):
                value = float(np.mean([m[metric] for m in ms]))
                rows.append(
                    {"section": "ceilings", "group": group, "dof": name, "metric": metric, "value": value, "unit": unit}
                )
                if metric == "FD":
                    fd[(group, name)] = value
    pred, y, plane = np.concatenate(preds), np.concatenate(ys), np.concatenate(planes)
    for group in groups:
        sel = np.ones(len(y), bool) if group == "all" else plane == group
        for dof, r2 in zip(DOFS, r2_score(y[sel], pred[sel])):
            rows.append(
                {"section": "probe", "group": group, "dof": dof, "metric": "R2", "value": float(r2), "unit": ""}
            )
    rows.append(
        {
            "section": "probe",
            "group": "all",
            "dof": "",
            "metric": "n_features",
            "value": float(probes["probe"].n_features),
            "unit": "",
        }
    )
    rows.append(
        {
            "section": "probe",
            "group": "all",
            "dof": "",
            "metric": "n_train_pairs",
            "value": float(probes["probe"].n_train_pairs),
            "unit": "",
        }
    )
    for group in groups[1:]:
        ratio = fd[(group, "probe")] / fd[(group, "no_motion")]
        rows.append(
            {
                "section": "criterion",
                "group": group,
                "dof": "probe/no_motion",
                "metric": "FD_ratio",
                "value": ratio,
                "unit": "",
            }
        )
        rows.append(
            {
                "section": "criterion",
                "group": group,
                "dof": "probe/no_motion",
                "metric": "pass",
                "value": float(ratio <= cfg["pass_ratio"]),
                "unit": f"FD_ratio <= {cfg['pass_ratio']}",
            }
        )
    return rows


# --------------------------------------------------------------------------- 4. decorrelation
def decorrelation_curve(
    scans: Sequence[Mapping], geo: Mapping, max_lag: int, bin_mm: float, max_mm: float
) -> list[dict]:
    """1 - NCC (inside the fan, at model resolution) between frames i and i + lag against the
    elevational displacement |z| of the image centre between them (mm, from the labels), binned,
    per plane. Works on any data with labels, real or simulated."""
    centre = geo["S_orig"] @ geometry.image_points(geo["orig_size"], "centre")[:, 0]  # image mm, (4,)
    edges = np.arange(0.0, max_mm + 1e-9, bin_mm)
    rows = []
    for plane in PLANES:
        dz, dec = [], []
        for s in (s for s in scans if s["plane"] == plane):
            f, G = s["frames"], np.asarray(s["global"])
            mask = (f > 0).all(axis=0)
            for lag in range(1, max_lag + 1):
                T = np.linalg.inv(G[:-lag]) @ G[lag:]  # T_{i<-i+lag}
                dz.append(np.abs((T @ centre)[:, 2]))
                dec.append([1.0 - ncc(f[i][mask], f[i + lag][mask]) for i in range(len(f) - lag)])
        if not dz:
            continue
        dz, dec = np.concatenate(dz), np.concatenate(dec)
        idx = np.digitize(dz, edges) - 1
        for b in range(len(edges) - 1):
            sel = idx == b
            if sel.any():
                rows.append(
                    {
                        "section": "decorrelation",
                        "group": plane,
                        "dof": f"{0.5 * (edges[b] + edges[b + 1]):.3f}",
                        "metric": "one_minus_ncc",
                        "value": float(dec[sel].mean()),
                        "unit": f"n={int(sel.sum())}",
                    }
                )
    return rows


# --------------------------------------------------------------------------- the whole stage
def learnability_rows(
    fit_cache, fit_flow, eval_cache, eval_flow, cfg: Mapping | None = None, compare_cache=None, compare_flow=None
) -> list[dict]:
    """Every row of the learnability table (module docstring): audit of the fit split's labels,
    ceilings, probe and criterion on the evaluation split, decorrelation on the evaluation split,
    and, given ``compare_cache`` / ``compare_flow``, the ceilings on that split (section ``compare``)."""
    cfg = {**DEFAULTS, **dict(cfg or {})}
    dec = {**DEFAULTS["decorrelation"], **dict(cfg.get("decorrelation") or {})}
    fit, geo = load_scans(fit_cache, fit_flow)
    evals, geo_eval = load_scans(eval_cache, eval_flow)
    if tuple(geo["orig_size"]) != tuple(geo_eval["orig_size"]) or not np.allclose(geo["S_orig"], geo_eval["S_orig"]):
        raise DataError(f"{eval_cache}: image size or S differs from {fit_cache}")
    rows = [{**r, "group": f"{cfg['fit_split']}:{r['group']}"} for r in label_audit(fit)]
    rows += [{**r, "group": f"{cfg['eval_split']}:{r['group']}"} for r in label_audit(evals)]
    probes = fit_probes(fit, cfg)
    rows += probe_and_ceilings(probes, evals, geo_eval, cfg)
    rows += decorrelation_curve(evals, geo_eval, int(dec["max_lag"]), float(dec["bin_mm"]), float(dec["max_mm"]))
    if compare_cache is not None:
        compare, geo_compare = load_scans(compare_cache, compare_flow)
        rows += [
            {**r, "section": "compare"}
            for r in probe_and_ceilings(probes, compare, geo_compare, cfg)
            if r["section"] == "ceilings"
        ]
    return rows


def run_learnability(
    fit_cache,
    fit_flow,
    eval_cache,
    eval_flow,
    csv_path,
    md_path,
    png_path,
    cfg: Mapping | None = None,
    compare_cache=None,
    compare_flow=None,
) -> pd.DataFrame:
    """Workflow entry point: the table (CSV + Markdown) and the figure; returns the table."""
    cfg = {**DEFAULTS, **dict(cfg or {})}
    rows = learnability_rows(fit_cache, fit_flow, eval_cache, eval_flow, cfg, compare_cache, compare_flow)
    table = pd.DataFrame(rows, columns=list(COLUMNS))
    with atomic_path(csv_path) as tmp:
        table.to_csv(tmp, index=False, float_format="%.6g")
    with atomic_path(md_path) as tmp:
        Path(tmp).write_text(table_markdown(table, cfg))
    with atomic_path(png_path) as tmp:
        plot_learnability(table, tmp)
    return table
