"""Motion groups (DBSCAN over frame embeddings), motion phases from the ground truth, and the check
of the paper's claim that embedding clusters are the forward / backward / transition phases.

Groups (paper, Algorithm "Contrastive Frame Grouping"): per scan,
``{G_k} = DBSCAN({e_t}, eps = tau_sim)``. They are soft priors for the models (fed to them as a
per-frame input), never a cut of the sequence.

``eps`` on unit embeddings: ``||a - b||^2 = 2 - 2 cos(a, b)``, so the default ``eps = 0.5`` (the
authors' value) links frames whose embeddings are within a squared distance of 0.25, i.e. cosine
>= 0.875 (about 29 degrees) -- the scale of the triplet margin alpha = 0.2, the smallest gap the
loss enforces between a positive and a negative.

Motion phases (our rule; the paper does not define them): project the frame-to-frame displacement
of the image centre onto the scan's main sweep direction (first principal axis of the centre's
path, oriented along the net displacement), smooth the per-frame speed with a centred moving
average of ``phase_smooth`` frames, and call a frame

- ``transition`` if ``|v| <= phase_speed_frac * median(|v|)`` (near-zero speed: pauses, reversals),
- ``forward`` if ``v`` is above that, ``backward`` if below minus that.
"""

from __future__ import annotations

import math
import sys
from typing import Any, Mapping, Sequence

import h5py
import numpy as np
import pandas as pd
from scipy.ndimage import uniform_filter1d
from sklearn.cluster import DBSCAN
from sklearn.decomposition import PCA
from sklearn.metrics import adjusted_rand_score

from ultrasodm.core.errors import DataError
from ultrasodm.core.tracking import tracked_run
from ultrasodm.core.utils import atomic_path, write_json
from ultrasodm.data.preprocess import open_cache

FORWARD, BACKWARD, TRANSITION = 0, 1, 2
PHASE_NAMES = ("forward", "backward", "transition")
PHASE_RULE = (
    "v = frame-to-frame displacement of the image centre projected on the first principal axis of "
    "its path (oriented along the net displacement), centred moving average of phase_smooth frames; "
    "transition if |v| <= phase_speed_frac * median(|v|), else forward (v > 0) or backward (v < 0)"
)
# eps values of the sensitivity check: is the answer a matter of tau_sim? (0.05: most frames noise;
# 1.2: cosine >= 0.28, nearly everything linked)
EPS_GRID = (0.05, 0.1, 0.2, 0.3, 0.5, 0.8, 1.2)
GROUPING_DEFAULTS = {"eps": 0.5, "min_samples": 2, "phase_smooth": 5, "phase_speed_frac": 0.3, "figure_scan": None}


def _cfg(grouping_cfg: Mapping[str, Any] | None) -> dict:
    return {**GROUPING_DEFAULTS, **dict(grouping_cfg or {})}


# --------------------------------------------------------------------------- groups
def dbscan_groups(embedding: np.ndarray, eps: float = 0.5, min_samples: int = 2) -> np.ndarray:
    """DBSCAN labels of one scan's embeddings ``(N, E)`` -> int64 ``(N,)`` (-1 = noise).

    Deterministic: DBSCAN has no random state, and frames are visited in temporal order.
    """
    if len(embedding) == 0:
        return np.zeros(0, dtype=np.int64)
    labels = DBSCAN(eps=eps, min_samples=min_samples, metric="euclidean").fit_predict(embedding)
    return labels.astype(np.int64)


def group_file(embeddings_path, out_path, grouping_cfg: Mapping[str, Any] | None = None) -> dict:
    """Rule ``group_frames``: ``/scans/<key>/group`` int64 ``[N]`` for every scan of an embeddings file."""
    cfg = _cfg(grouping_cfg)
    n_groups = []
    with _open_h5(embeddings_path) as src, atomic_path(out_path) as tmp, h5py.File(tmp, "w") as dst:
        dst.attrs.update(eps=float(cfg["eps"]), min_samples=int(cfg["min_samples"]))
        if "split" in src.attrs:
            dst.attrs["split"] = src.attrs["split"]
        grp = dst.create_group("scans")
        for key in sorted(_scans(src, embeddings_path)):
            emb = _dataset(src, embeddings_path, key, "embedding")
            labels = dbscan_groups(emb, cfg["eps"], cfg["min_samples"])  # (N,)
            grp.create_group(key).create_dataset("group", data=labels, track_times=False)
            n_groups.append(int(labels.max()) + 1 if len(labels) else 0)
    summary = {"n_scans": len(n_groups), "mean_groups_per_scan": float(np.mean(n_groups)) if n_groups else 0.0}
    print(f"group_frames: {summary}", file=sys.stderr)
    return summary


# --------------------------------------------------------------------------- phases
def centre_point_mm(S_orig: np.ndarray, orig_size: Sequence[int]) -> np.ndarray:
    """Image-mm homogeneous position ``(4,)`` of the image centre (1-based pixels, design.md)."""
    H, W = orig_size
    return np.asarray(S_orig, dtype=np.float64) @ np.array([(W + 1) / 2, (H + 1) / 2, 0.0, 1.0])


def sweep_speed(global_T: np.ndarray, point: np.ndarray | None = None, smooth: int = 5) -> np.ndarray:
    """Signed speed along the main sweep direction per frame, ``(N,)`` in mm/frame, smoothed.

    ``global_T`` ``(N, 4, 4)`` = T_{0<-i}; ``point`` the homogeneous image-mm point followed
    (default the image origin). Frame i gets the displacement from i-1 to i; frame 0 copies frame 1.
    """
    global_T = np.asarray(global_T, dtype=np.float64)
    n = len(global_T)
    if n < 2:
        return np.zeros(n)
    point = np.array([0.0, 0.0, 0.0, 1.0]) if point is None else np.asarray(point, dtype=np.float64)
    pos = (global_T @ point)[:, :3]  # (N, 3) in frame-0 image mm
    centred = pos - pos.mean(axis=0)
    if not np.any(centred):
        return np.zeros(n)
    axis = np.linalg.svd(centred, full_matrices=False)[2][0]  # (3,) main sweep direction
    if np.dot(pos[-1] - pos[0], axis) < 0:
        axis = -axis  # "forward" = the direction of the net displacement
    v = np.diff(pos, axis=0) @ axis  # (N-1,)
    v = np.concatenate([v[:1], v])  # (N,)
    if smooth > 1:
        v = uniform_filter1d(v, size=int(smooth), mode="nearest")
    return v


def motion_phases(
    global_T: np.ndarray, point: np.ndarray | None = None, smooth: int = 5, speed_frac: float = 0.3
) -> np.ndarray:
    """Ground-truth motion phase per frame, int64 ``(N,)``: 0 forward, 1 backward, 2 transition.

    See the module docstring for the rule.
    """
    v = sweep_speed(global_T, point, smooth)
    phases = np.full(len(v), TRANSITION, dtype=np.int64)
    if len(v) == 0:
        return phases
    threshold = speed_frac * np.median(np.abs(v))
    if threshold <= 0:  # no motion along the sweep: everything is a transition
        return phases
    phases[v > threshold] = FORWARD
    phases[v < -threshold] = BACKWARD
    return phases


# --------------------------------------------------------------------------- agreement
def contiguous_segments(n: int, k: int) -> np.ndarray:
    """Reference partition: ``n`` frames cut into ``k`` equal contiguous runs (time alone)."""
    k = max(1, min(int(k), n)) if n else 1
    return (np.arange(n) * k // max(n, 1)).astype(np.int64)


def scan_agreement(groups: np.ndarray, phases: np.ndarray) -> dict:
    """ARI between DBSCAN groups and phases for one scan, plus what is needed to read it.

    DBSCAN noise (-1) counts as one more label. ``ari_contiguous`` is the ARI of a partition of the
    scan into as many equal contiguous runs as there are groups: what grouping by time alone gets.
    A scan with a single phase present gives ARI 1 only if DBSCAN also finds a single group, and 0
    otherwise, so the summary also reports scans with >= 2 phases separately.
    """
    groups = np.asarray(groups)
    phases = np.asarray(phases)
    if groups.shape != phases.shape:
        raise ValueError(f"groups {groups.shape} and phases {phases.shape} differ")
    n_groups = int(len(np.unique(groups[groups >= 0])))
    counts = np.bincount(phases, minlength=3)
    return {
        "n_frames": int(len(groups)),
        "n_groups": n_groups,
        "noise_frac": float(np.mean(groups < 0)) if len(groups) else 0.0,
        "n_forward": int(counts[FORWARD]),
        "n_backward": int(counts[BACKWARD]),
        "n_transition": int(counts[TRANSITION]),
        "n_phases": int(np.count_nonzero(counts)),
        "ari": float(adjusted_rand_score(phases, groups)),
        "ari_contiguous": float(adjusted_rand_score(phases, contiguous_segments(len(groups), max(n_groups, 1)))),
    }


def summarise_agreement(table: pd.DataFrame) -> dict:
    """Mean / SD / median ARI over scans, over scans with >= 2 phases, frame-weighted, and the
    contiguous reference."""

    def stats(df: pd.DataFrame) -> dict:
        if len(df) == 0:
            return {"n_scans": 0}
        return {
            "n_scans": int(len(df)),
            "ari_mean": float(df["ari"].mean()),
            "ari_sd": float(df["ari"].std(ddof=1)) if len(df) > 1 else 0.0,
            "ari_median": float(df["ari"].median()),
            "ari_frame_weighted": float(np.average(df["ari"], weights=df["n_frames"])),
            "ari_contiguous_mean": float(df["ari_contiguous"].mean()),
            "groups_per_scan_mean": float(df["n_groups"].mean()),
            "noise_frac_mean": float(df["noise_frac"].mean()),
        }

    out = {"all": stats(table), "multi_phase": stats(table[table["n_phases"] >= 2])}
    frames = table[["n_forward", "n_backward", "n_transition"]].sum()
    total = max(int(frames.sum()), 1)
    out["phase_share"] = {name: float(frames[f"n_{name}"] / total) for name in PHASE_NAMES}
    return out


def phase_table(cache_path, groups_path, grouping_cfg: Mapping[str, Any] | None = None) -> pd.DataFrame:
    """One row per scan of a split: agreement between its groups and its ground-truth phases."""
    cfg = _cfg(grouping_cfg)
    rows = []
    with open_cache(cache_path) as cache, _open_h5(groups_path) as gfile:
        point = centre_point_mm(cache.S_orig, cache.orig_size)
        group_keys = set(_scans(gfile, groups_path))
        missing = sorted(set(cache.keys) - group_keys)
        if missing:
            raise DataError(f"{groups_path}: no groups for scan(s) {missing[:3]} of {cache_path}")
        for key in cache.keys:
            global_T = cache.read(key, ["global"])["global"]
            groups = _dataset(gfile, groups_path, key, "group")
            if len(groups) != len(global_T):
                raise DataError(f"{groups_path}: scan {key} has {len(groups)} groups for {len(global_T)} frames")
            phases = motion_phases(global_T, point, cfg["phase_smooth"], cfg["phase_speed_frac"])
            rows.append({"split": cache.split, "key": key, **scan_agreement(groups, phases)})
    return pd.DataFrame(rows)


def eps_sensitivity(cache_path, embeddings_path, grouping_cfg=None, eps_grid: Sequence[float] = EPS_GRID) -> list[dict]:
    """Mean per-scan ARI (and groups per scan, noise share) when DBSCAN is rerun at each eps."""
    cfg = _cfg(grouping_cfg)
    with open_cache(cache_path) as cache, _open_h5(embeddings_path) as ef:
        point = centre_point_mm(cache.S_orig, cache.orig_size)
        scans = [
            (
                _dataset(ef, embeddings_path, key, "embedding"),
                motion_phases(
                    cache.read(key, ["global"])["global"], point, cfg["phase_smooth"], cfg["phase_speed_frac"]
                ),
            )
            for key in cache.keys
        ]
    rows = []
    for eps in eps_grid:
        got = [scan_agreement(dbscan_groups(emb, eps, cfg["min_samples"]), phases) for emb, phases in scans]
        rows.append(
            {
                "eps": float(eps),
                "ari_mean": float(np.mean([g["ari"] for g in got])),
                "groups_per_scan_mean": float(np.mean([g["n_groups"] for g in got])),
                "noise_frac_mean": float(np.mean([g["noise_frac"] for g in got])),
            }
        )
    return rows


def score_motion_phases(
    cache_paths: Mapping[str, str],
    group_paths: Mapping[str, str],
    csv_path,
    json_path,
    grouping_cfg: Mapping[str, Any] | None = None,
    *,
    embedding_paths: Mapping[str, str] | None = None,
    tracking_cfg: Mapping[str, Any] | None = None,
    run_config: Mapping[str, Any] | None = None,
    dataset: str = "unknown",
) -> dict:
    """Rule ``score_motion_phases``: per-scan ARI table (CSV) and summary (JSON) for the given splits
    (``cache_paths`` / ``group_paths`` map split -> file), also logged to MLflow when
    ``tracking_cfg`` is given (``run_config``: the whole config, for tags and params). With
    ``embedding_paths`` the summary also holds ``eps_sensitivity``: the same check with DBSCAN rerun
    over :data:`EPS_GRID`, so that a verdict cannot hinge on one choice of tau_sim."""
    cfg = _cfg(grouping_cfg)
    table = pd.concat([phase_table(cache_paths[s], group_paths[s], cfg) for s in cache_paths], ignore_index=True)
    summary = {
        "phase_rule": PHASE_RULE,
        "grouping": {k: cfg[k] for k in ("eps", "min_samples", "phase_smooth", "phase_speed_frac")},
        "per_split": {s: summarise_agreement(table[table["split"] == s]) for s in cache_paths},
        "overall": summarise_agreement(table),
    }
    if embedding_paths:
        summary["eps_sensitivity"] = {
            s: eps_sensitivity(cache_paths[s], embedding_paths[s], cfg) for s in embedding_paths
        }
    with atomic_path(csv_path) as tmp:
        table.to_csv(tmp, index=False, float_format="%.6g")
    write_json(json_path, summary)
    with tracked_run(
        tracking_cfg,
        run_name="score_motion_phases",
        rule="score_motion_phases",
        stage="priors",
        dataset=dataset,
        config=run_config if run_config is not None else {"grouping": cfg},
    ) as run:
        metrics = {}
        for split, s in summary["per_split"].items():
            for group in ("all", "multi_phase"):
                for name in ("ari_mean", "ari_median", "ari_contiguous_mean"):
                    if name in s[group]:
                        metrics[f"{split}.{group}.{name}"] = s[group][name]
        run.log_metrics({k: v for k, v in metrics.items() if not math.isnan(v)})
        run.log_artifact(csv_path)
        run.log_artifact(json_path)
    print(f"score_motion_phases: overall {summary['overall']['all']}", file=sys.stderr)
    return summary


# --------------------------------------------------------------------------- figure
def pick_figure_scan(cache_path, grouping_cfg: Mapping[str, Any] | None = None) -> str:
    """The scan to draw: ``figure_scan`` if set, else the one whose TRUE phases are most mixed
    (highest entropy of phase shares; ties: first key). Chosen from the ground truth only, never
    from the groups, so the choice cannot flatter the result."""
    cfg = _cfg(grouping_cfg)
    with open_cache(cache_path) as cache:
        if cfg["figure_scan"] is not None:
            if cfg["figure_scan"] not in cache:
                raise DataError(
                    f"{cache_path}: grouping.figure_scan {cfg['figure_scan']!r} is not a scan of this split"
                )
            return cfg["figure_scan"]
        point = centre_point_mm(cache.S_orig, cache.orig_size)
        best, best_h = cache.keys[0], -1.0
        for key in cache.keys:
            phases = motion_phases(
                cache.read(key, ["global"])["global"], point, cfg["phase_smooth"], cfg["phase_speed_frac"]
            )
            p = np.bincount(phases, minlength=3) / max(len(phases), 1)
            h = float(-(p[p > 0] * np.log(p[p > 0])).sum())
            if h > best_h + 1e-12:
                best, best_h = key, h
    return best


def plot_embeddings(cache_path, embeddings_path, groups_path, png_path, pdf_path, grouping_cfg=None) -> str:
    """Figure: one scan's embeddings in 2-D (PCA), coloured by DBSCAN group (left) and by true phase
    (right), points joined in temporal order. Returns the scan key drawn."""
    # here, not at the top: matplotlib loads only for the callers that need it
    import matplotlib

    matplotlib.use("Agg")
    # here, not at the top: matplotlib loads only for the callers that need it
    import matplotlib.pyplot as plt

    cfg = _cfg(grouping_cfg)
    key = pick_figure_scan(cache_path, cfg)
    with open_cache(cache_path) as cache:
        point = centre_point_mm(cache.S_orig, cache.orig_size)
        phases = motion_phases(
            cache.read(key, ["global"])["global"], point, cfg["phase_smooth"], cfg["phase_speed_frac"]
        )
    with _open_h5(embeddings_path) as ef, _open_h5(groups_path) as gf:
        emb = _dataset(ef, embeddings_path, key, "embedding")  # (N, E)
        groups = _dataset(gf, groups_path, key, "group")  # (N,)
    agreement = scan_agreement(groups, phases)
    xy = PCA(n_components=2, random_state=0).fit_transform(emb) if len(emb) >= 2 else np.zeros((len(emb), 2))

    fig, axes = plt.subplots(1, 2, figsize=(10, 4.4), sharex=True, sharey=True, constrained_layout=True)
    for ax in axes:
        ax.plot(xy[:, 0], xy[:, 1], color="0.8", lw=0.6, zorder=1)  # temporal order
        ax.set_xlabel("PC 1")
    axes[0].set_ylabel("PC 2")
    cmap = plt.get_cmap("tab20")
    for g in np.unique(groups):
        m = groups == g
        colour = "0.55" if g < 0 else cmap(int(g) % 20)
        label = "noise" if g < 0 else f"group {g}"
        axes[0].scatter(xy[m, 0], xy[m, 1], s=12, color=colour, label=label, zorder=2)
    n_groups = agreement["n_groups"]
    axes[0].set_title(f"DBSCAN groups ({n_groups} group{'' if n_groups == 1 else 's'}, eps={cfg['eps']})")
    phase_colours = {FORWARD: "tab:blue", BACKWARD: "tab:red", TRANSITION: "tab:orange"}
    for p, name in enumerate(PHASE_NAMES):
        m = phases == p
        if m.any():
            axes[1].scatter(
                xy[m, 0], xy[m, 1], s=12, color=phase_colours[p], label=f"{name} ({int(m.sum())})", zorder=2
            )
    axes[1].set_title("true motion phase (ground-truth trajectory)")
    for ax in axes:
        handles, labels = ax.get_legend_handles_labels()
        if len(labels) <= 12:
            ax.legend(fontsize=7, loc="best", markerscale=1.2)
    fig.suptitle(f"{key}: frame embeddings, PCA 2-D; ARI(groups, phases) = {agreement['ari']:.3f}", fontsize=10)
    for path, fmt in ((png_path, "png"), (pdf_path, "pdf")):
        with atomic_path(path) as tmp:
            fig.savefig(tmp, format=fmt, dpi=150)
    plt.close(fig)
    return key


# --------------------------------------------------------------------------- h5 helpers
def _open_h5(path) -> h5py.File:
    try:
        return h5py.File(path, "r")
    except (OSError, FileNotFoundError) as exc:
        raise DataError(f"{path}: cannot be opened as HDF5 ({exc})") from None


def _scans(f: h5py.File, path) -> list[str]:
    if "scans" not in f:
        raise DataError(f"{path}: no /scans group")
    return list(f["scans"].keys())


def _dataset(f: h5py.File, path, key: str, name: str) -> np.ndarray:
    try:
        return f["scans"][key][name][()]
    except KeyError:
        raise DataError(f"{path}: scan {key} has no '{name}' dataset") from None
