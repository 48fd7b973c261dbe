"""The uncertainty layer's targets, met or missed and by how much (``reports/tables/uncertainty_targets.csv``).

One row per (HITL variant, target), on the TEST split, means over the training seeds:

- ``auroc_worst``: AUROC of the gate's estimator for the worst-decile frames (and the same for the
  paper's MC-dropout, as a row of its own), at least ``targets.auroc_worst``;
- ``gate_sensitivity``: share of the frames with error above the acceptable level (validation
  quantile) that the gate calibrated on validation flags (caution or critical), at least;
- ``prompt_accuracy`` / ``false_prompt_rate``: gated prompts against the injected events (the share
  of event frames given the expected prompt, at least; the share of event-free frames prompted, at
  most); the note splits the share by the frame's place in its event (frames 1-5, 6-10, 11 on): a
  share that falls from the first frames to the later ones says the diagnostics' causal baseline
  has taken in the event;
- ``reacquisition_cut``: on the affected scans (those with >= 1 critical frame), 1 - mean FD after
  reacquiring the critical frames / mean FD after re-rendering as many random frames, at least; the
  note gives the oracle that re-renders every injected event frame: re-rendering only removes the
  image-side effects of an event, so when even the oracle leaves FD as it is, no choice of frames can.

``shortfall`` is how far the value is from the target (0 when met); ``note`` gives the numbers that
say why (e.g. the ungated prompt accuracy separates the rules from the gate).
"""

from __future__ import annotations

from typing import Mapping, Sequence

import numpy as np
import pandas as pd


def _row(variant, target, estimator, value, threshold, at_least: bool, note: str = "") -> dict:
    if value is None or (isinstance(value, float) and np.isnan(value)):
        status, shortfall = "missed (not measurable)", None
    else:
        met = value >= threshold if at_least else value <= threshold
        status = "met" if met else "missed"
        shortfall = 0.0 if met else float(abs(threshold - value))
    return {
        "variant": variant,
        "target": target,
        "estimator": estimator,
        "value": None if value is None else float(value),
        "direction": ">=" if at_least else "<=",
        "threshold": float(threshold),
        "status": status,
        "shortfall": shortfall,
        "note": note,
    }


def _mean(values) -> float | None:
    vals = [v for v in values if v is not None and not (isinstance(v, float) and np.isnan(v))]
    return float(np.mean(vals)) if vals else None


def reacquisition_cut(table: pd.DataFrame) -> dict:
    """``cut`` = 1 - mean FD(reacquired) / mean FD(random_control) over the affected scans (those where
    the gate re-rendered >= 1 frame), pooled over seeds; with the counts and the mean FDs."""
    pivot = table.pivot_table(index=["seed", "key"], columns="condition", values="FD", aggfunc="first")
    frames = table[table["condition"] == "reacquired"].set_index(["seed", "key"])["reacquired_frames"]
    affected = frames[frames > 0].index
    out = {"affected_scans": int(len(affected)), "scans": int(len(pivot))}
    if not len(affected) or "random_control" not in pivot:
        return {**out, "cut": None}
    p = pivot.loc[affected]
    fd = {c: float(p[c].mean()) for c in ("before", "reacquired", "random_control", "all_events_removed") if c in p}
    return {**out, "cut": 1.0 - fd["reacquired"] / fd["random_control"], **{f"FD_{c}": v for c, v in fd.items()}}


def _by_event_frame(prompts: Sequence[Mapping]) -> str:
    """'1-5 0.95, 6-10 0.71, 11+ 0.32': the gated expected-prompt share per band of frames of an
    event (``ultrasodm.hitl.prompts.accuracy_by_position``), mean over seeds."""
    from ultrasodm.hitl.prompts import band_label

    bands = [p["gated"]["by_event_frame"] for p in prompts]
    if not bands:
        return ""
    return ", ".join(
        f"{band_label(b)} {_fmt(_mean(seed[i]['share_expected_prompt'] for seed in bands))}"
        for i, b in enumerate(bands[0])
    )


def uncertainty_targets(
    targets: Mapping[str, float],
    comparisons: Sequence[Mapping],
    reports: Sequence[Mapping],
    prompts: Sequence[Mapping] | None = None,
    reacquisition: Sequence[pd.DataFrame] | None = None,
) -> pd.DataFrame:
    """The table of the module docstring from the HITL stage's outputs (loaded JSON / CSV)."""
    rows = []
    for comp in comparisons:
        v, chosen, paper = comp["variant"], comp["chosen"], comp["paper"]
        test = {r["estimator"]: r for r in comp["summary"] if r["split"] == "test"}
        val = {r["estimator"]: r for r in comp["summary"] if r["split"] == "val"}
        others = ", ".join(f"{e} {_fmt(r['auroc_worst_mean'])}" for e, r in test.items())
        for name in dict.fromkeys([chosen, paper]):
            rows.append(
                _row(
                    v,
                    "auroc_worst" if name == chosen else "auroc_worst (paper's estimator)",
                    name,
                    test.get(name, {}).get("auroc_worst_mean"),
                    targets["auroc_worst"],
                    True,
                    f"validation {_fmt(val.get(name, {}).get('auroc_worst_mean'))}; test of all estimators: {others}",
                )
            )
        reps = [r for r in reports if r["variant"] == v]
        shares = _mean(1.0 - r["shares"]["safe"] for r in reps)
        rows.append(
            _row(
                v,
                "gate_sensitivity",
                chosen,
                _mean(r.get("gate_sensitivity") for r in reps),
                targets["gate_sensitivity"],
                True,
                f"specificity {_fmt(_mean(r.get('gate_specificity') for r in reps))}; "
                f"share of test frames flagged {_fmt(shares)}; "
                f"share above the acceptable error {_fmt(_mean(r.get('share_unacceptable') for r in reps))}",
            )
        )
        if prompts is not None:
            ps = [p for p in prompts if p["variant"] == v]
            ungated = _fmt(_mean(p["ungated"]["accuracy"] for p in ps))
            by_frame = _by_event_frame(ps)
            generators = ", ".join(sorted({p.get("generator", "rules") for p in ps}))
            rules = [p["gated_rules"] for p in ps if "gated_rules" in p]  # the rules beside learned prompts
            beside = (
                f"; the diagnostic rules under the same gate {_fmt(_mean(r['accuracy'] for r in rules))}"
                if rules
                else ""
            )
            rows.append(
                _row(
                    v,
                    "prompt_accuracy",
                    chosen,
                    _mean(p["gated"]["accuracy"] for p in ps),
                    targets["prompt_accuracy"],
                    True,
                    f"prompts: {generators}{beside}; ungated (the diagnostic rules on every frame) {ungated}; "
                    f"when prompted {_fmt(_mean(p['gated']['accuracy_when_prompted'] for p in ps))}"
                    + (f"; by frame of the event {by_frame}" if by_frame else ""),
                )
            )
            rows.append(
                _row(
                    v,
                    "false_prompt_rate",
                    chosen,
                    _mean(p["gated"]["false_prompt_rate"] for p in ps),
                    targets["false_prompt_rate"],
                    False,
                    f"ungated {_fmt(_mean(p['ungated']['false_prompt_rate'] for p in ps))}",
                )
            )
        if reacquisition is not None:
            tables = [t for t in reacquisition if len(t) and (t["variant"] == v).all()]
            cut = reacquisition_cut(pd.concat(tables, ignore_index=True)) if tables else {"cut": None}
            note = (
                f"{cut.get('affected_scans', 0)} of {cut.get('scans', 0)} scans affected; FD before "
                f"{_fmt(cut.get('FD_before'))}, reacquired {_fmt(cut.get('FD_reacquired'))}, "
                f"random {_fmt(cut.get('FD_random_control'))} mm; every event frame re-rendered (oracle) "
                f"{_fmt(cut.get('FD_all_events_removed'))} mm: the drift a reacquisition can remove"
            )
            rows.append(_row(v, "reacquisition_cut", chosen, cut["cut"], targets["reacquisition_cut"], True, note))
    return pd.DataFrame(rows)


def _fmt(v) -> str:
    return "n/a" if v is None else f"{v:.3g}"
