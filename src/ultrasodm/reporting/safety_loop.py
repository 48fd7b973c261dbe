"""The HITL safety loop on one real test scan: uncertainty -> gate level -> explanation -> prompt.

Top: the gate's score of every frame of the scan (the gate's estimator, ``estimator`` of the per-frame
table: MC dropout or the one chosen on validation, ``ultrasodm.hitl.compare``; the axis names its
quantity: a variance sigma_t^2, or the acquisition classifier's probability) with the calibrated thresholds tau1, tau2;
each frame coloured by its gate level (safe / caution / critical), the simulator's injected events
shaded along the bottom, a triangle where the gated prompt rule fired. Below: a few example frames
of the same scan (the most uncertain critical frame, a caution frame, the least uncertain safe
frame), each with its pose saliency, uncertainty heatmap and what the loop tells the operator. The
maps explain the pose regressor (the heatmap is its MC-dropout sigma^2 gradient) whichever
estimator gates; the figure says so when the gate's is another.

The inputs are the HITL stage's outputs: its per-frame test table (gate_score, level, event, error,
gated prompt), its thresholds and the trained model; the maps come from the HITL stage's own
functions (``ultrasodm.hitl.saliency.pose_saliency``, ``uncertainty_heatmap``, ``smooth_map``) on
the trailing window that ends at the frame, as in its saliency-examples figure.
"""

from __future__ import annotations

import os
from typing import Mapping, Sequence

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402

from ultrasodm.core.errors import DataError  # noqa: E402
from ultrasodm.hitl.figures import HEATMAP_TITLE, LEVEL_COLOURS, heatmap_note  # noqa: E402
from ultrasodm.hitl.prompts import NO_PROMPT  # noqa: E402
from ultrasodm.hitl.saliency import explain_frame
from ultrasodm.models.registry import load_model
from ultrasodm.reporting.figures import save_figure
from ultrasodm.simulate.events import EVENT_NAMES  # noqa: E402
from ultrasodm.training.data import load_split
from ultrasodm.uncertainty.estimators import LABELS, score_quantity, score_symbol  # noqa: E402
from ultrasodm.uncertainty.gate import (
    LEVEL_NAMES,  # noqa: E402
    load_thresholds,
)

EVENT_COLOURS = {1: "#1f77b4", 2: "#9467bd", 3: "#8c564b", 4: "#e377c2", 5: "#17becf"}  # by event code
REQUIRED = ("key", "frame", "gate_score", "level")


def _check(frames: pd.DataFrame, where: str) -> None:
    missing = [c for c in REQUIRED if c not in frames]
    if missing:
        raise DataError(f"{where}: per-frame table has no column(s) {', '.join(missing)}")
    bad = sorted(set(frames["level"]) - set(LEVEL_NAMES))
    if bad:
        raise DataError(f"{where}: unknown gate level(s) {bad}")


def choose_scan(frames: pd.DataFrame, scan: str | None = None) -> str:
    """``scan`` if given, else the test scan that shows the loop best: the most distinct gate
    levels, then the most flagged (caution / critical) frames, then the first key."""
    keys = sorted(frames["key"].unique())
    if scan is not None:
        if scan not in keys:
            raise DataError(f"report.safety_loop.scan: no test scan {scan} (have {', '.join(keys[:5])} ...)")
        return scan
    if not keys:
        raise DataError("no test frames to draw the safety loop on")
    g = frames.groupby("key")["level"]
    score = pd.DataFrame({"levels": g.nunique(), "flagged": g.apply(lambda s: int((s != "safe").sum()))})
    score = score.reindex(keys)
    return str(score.sort_values(["levels", "flagged"], ascending=False, kind="stable").index[0])


def choose_frames(scan_frames: pd.DataFrame, n: int = 3) -> list[int]:
    """Example frames of one scan: the most uncertain critical frame, the median-uncertainty
    caution frame and the least uncertain safe frame (those present), topped up with the most
    uncertain remaining frames; returned in temporal order."""
    f = scan_frames.sort_values("gate_score", kind="stable")
    picks: list[int] = []
    for level, pick in (("critical", -1), ("caution", None), ("safe", 0)):
        rows = f[f["level"] == level]
        if len(rows) and len(picks) < n:
            i = len(rows) // 2 if pick is None else pick
            picks.append(int(rows["frame"].iloc[i]))
    for frame in f["frame"].iloc[::-1]:
        if len(picks) >= n:
            break
        if int(frame) not in picks:
            picks.append(int(frame))
    return sorted(picks)


def explain_frames(
    model_path, files, key: str, frames: Sequence[int], window: int, ig_steps: int, k: int, seed: int
) -> dict[int, dict]:
    """Frame, pose saliency and uncertainty heatmap (display-smoothed, in [0, 1]) of frames
    ``frames`` (t >= 1) of scan ``key``, each on the trailing window of ``window`` frames ending at t.

    ``files``: ``ultrasodm.training.data.SplitFiles`` of the test split."""
    model, record = load_model(model_path)
    files = files.for_spec(record["spec"])
    data = load_split(files, in_memory=False)  # one scan's windows are read
    scans = {s.key: s for s in data.scans}
    if key not in scans:
        raise DataError(f"{files.cache}: no scan {key}")
    scan = scans[key]
    out = {}
    for t in frames:
        if not 1 <= t < scan.n_frames:
            raise DataError(f"{files.cache}: scan {key} has no frame {t} with a local pose (1..{scan.n_frames - 1})")
        ex = explain_frame(model, scan, data.has, t, window, ig_steps, k, seed)
        out[int(t)] = {name: ex[name] for name in ("frame", "saliency", "heatmap")}
    return out


def _estimator_label(name: str) -> str:
    return LABELS.get(name, name)


def _event_name(code) -> str:
    code = int(code)
    return EVENT_NAMES[code] if 0 <= code < len(EVENT_NAMES) else "n/a"


def safety_loop_figure(
    scan_frames: pd.DataFrame,
    tau1: float,
    tau2: float,
    examples: Mapping[int, Mapping],
    title: str = "",
    estimator: str = "mc_dropout",
):
    """The figure described in the module docstring. ``scan_frames``: the per-frame rows of one scan
    (``key, frame, gate_score, level`` and, when present, ``event``, ``error_mm``, ``prompt_gated``);
    ``examples``: frame -> {"frame", "saliency", "heatmap"} (``explain_frames``)."""
    _check(scan_frames, "safety loop")
    f = scan_frames.sort_values("frame")
    n = len(examples)
    fig = plt.figure(figsize=(11.5, 2.9 + 2.25 * n))
    gs = fig.add_gridspec(
        1 + n, 4, height_ratios=[1.35] + [1.0] * n, width_ratios=[1, 1, 1, 1.35], hspace=0.5, wspace=0.08
    )
    ax = fig.add_subplot(gs[0, :3])  # the legend goes into the space above the text column
    x, s2 = f["frame"].to_numpy(), f["gate_score"].to_numpy(dtype=np.float64)
    positive = s2[s2 > 0]
    floor = positive.min() / 2 if positive.size else 1e-12
    y = np.maximum(s2, floor)
    ax.plot(x, y, color="0.6", lw=0.8, zorder=1)
    for level in LEVEL_NAMES:
        m = f["level"].to_numpy() == level
        ax.scatter(x[m], y[m], s=12, color=LEVEL_COLOURS[level], zorder=2, label=f"{level} ({m.sum()})")
    ax.axhline(max(tau1, floor), color=LEVEL_COLOURS["caution"], ls="--", lw=1, label=r"$\tau_1$")
    ax.axhline(max(tau2, floor), color=LEVEL_COLOURS["critical"], ls="--", lw=1, label=r"$\tau_2$")
    ax.set_yscale("log")
    if "event" in f:
        seen = set()
        for frame, code in zip(x, f["event"].to_numpy()):
            if code > 0:
                label = _event_name(code) if code not in seen else None
                seen.add(code)
                ax.axvspan(
                    frame - 0.5,
                    frame + 0.5,
                    ymin=0,
                    ymax=0.08,
                    color=EVENT_COLOURS.get(int(code), "k"),
                    alpha=0.8,
                    lw=0,
                    label=label,
                )
    if "prompt_gated" in f:
        prompted = f["prompt_gated"].fillna(NO_PROMPT).to_numpy() != NO_PROMPT
        if prompted.any():  # a row of triangles along the top edge (axes-fraction y, data x)
            ax.scatter(
                x[prompted],
                np.full(prompted.sum(), 0.95),
                marker="v",
                s=18,
                color="black",
                transform=ax.get_xaxis_transform(),
                label=f"prompt issued ({prompted.sum()})",
                zorder=3,
                clip_on=False,
            )
    letters = "ABCDEFGH"
    for letter, t in zip(letters, sorted(examples)):
        ax.axvline(t, color="black", lw=0.7, ls=":")
        ax.annotate(
            letter,
            (t, 0.86),
            xycoords=("data", "axes fraction"),
            xytext=(3, -4),
            textcoords="offset points",
            fontsize=9,
            weight="bold",
            va="top",
        )
    ax.set_xlim(x.min() - 1, x.max() + 1)
    ax.set_xlabel("frame")
    ax.set_ylabel(score_quantity(estimator), fontsize=8)
    lo, hi = ax.get_ylim()
    ax.set_ylim(lo, hi * (hi / lo) ** 0.25)  # head room for the prompt row and the letters
    ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.005, 1.0), frameon=False)
    ax.set_title(
        title
        or f"Safety loop on test scan {f['key'].iloc[0]}: uncertainty ({_estimator_label(estimator)}) -> gate -> "
        "explanation -> prompt",
        fontsize=10,
    )

    rows = f.set_index("frame")
    for r, (letter, t) in enumerate(zip(letters, sorted(examples)), start=1):
        ex, info = examples[t], rows.loc[t]
        axes = [fig.add_subplot(gs[r, c]) for c in range(4)]
        for a in axes[:3]:
            a.imshow(ex["frame"], cmap="gray", vmin=0, vmax=255)
            a.set_xticks([])
            a.set_yticks([])
        axes[1].imshow(ex["saliency"], cmap="inferno", alpha=0.55, vmin=0, vmax=1)
        axes[2].imshow(ex["heatmap"], cmap="jet", alpha=0.45, vmin=0, vmax=1)
        axes[0].set_ylabel(f"{letter}: frame {t}", fontsize=9)
        if r == 1:
            for a, name in zip(axes, ("frame", "pose saliency (IG)", HEATMAP_TITLE, "what the loop does")):
                a.set_title(name, fontsize=9 if name != HEATMAP_TITLE else 7.5)
        level = info["level"]
        relation = {"safe": r"< $\tau_1$", "caution": r"in [$\tau_1$, $\tau_2$)", "critical": r"$\geq \tau_2$"}[level]
        lines = [f"level: {level.upper()}", f"{score_symbol(estimator)} = {info['gate_score']:.3g} {relation}"]
        if "error_mm" in info:
            lines.append(f"true local error: {info['error_mm']:.2f} mm")
        if "event" in info:
            lines.append(f"injected event: {_event_name(info['event'])}")
        if "prompt_gated" in info:
            prompt = info["prompt_gated"] if isinstance(info["prompt_gated"], str) else NO_PROMPT
            lines.append(f"prompt: {prompt}")
        else:
            lines.append("prompt: " + ("(frame accepted)" if level == "safe" else "(caution / critical: check)"))
        axes[3].axis("off")
        axes[3].text(
            0.04,
            0.5,
            "\n".join(lines),
            transform=axes[3].transAxes,
            va="center",
            fontsize=8.5,
            bbox={"boxstyle": "round", "facecolor": LEVEL_COLOURS[level], "alpha": 0.18, "lw": 0},
        )
    note = heatmap_note(estimator)
    if note and examples:
        fig.text(0.5, 0.04, note, ha="center", va="top", fontsize=8)
    return fig


def plot_safety_loop(
    model_path,
    files,
    frames_csv: str | os.PathLike,
    thresholds_path,
    outputs: Sequence,
    *,
    window: int,
    ig_steps: int,
    k: int,
    seed: int,
    scan: str | None = None,
    n_examples: int = 3,
) -> dict:
    """Rule ``plot_safety_loop``: pick the scan and frames, explain them, draw, save PNG + PDF.
    Returns ``{"scan", "frames"}``."""
    frames = pd.read_csv(frames_csv, dtype={"key": str})
    _check(frames, str(frames_csv))
    th = load_thresholds(thresholds_path)
    key = choose_scan(frames, scan)
    scan_frames = frames[frames["key"] == key]
    picks = choose_frames(scan_frames, n_examples)
    examples = explain_frames(model_path, files, key, picks, window, ig_steps, k, seed)
    estimator = str(frames["estimator"].iloc[0]) if "estimator" in frames else th.details.get("estimator", "mc_dropout")
    save_figure(safety_loop_figure(scan_frames, th.tau1, th.tau2, examples, estimator=estimator), outputs)
    return {"scan": key, "frames": picks}
