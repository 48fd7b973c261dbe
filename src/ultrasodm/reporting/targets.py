"""The uncertainty layer's targets, met or missed and by how much (``reports/tables/uncertainty_targets.csv``).

One row per (HITL variant, target), on the TEST split, the mean over the training seeds (each
seed's value in the note):

- ``auroc_worst``: AUROC of the gate's estimator (label-free, chosen on validation) for the
  worst-decile frames (and the same for the paper's MC dropout, as a row of its own), at least
  ``targets.auroc_worst``;
- ``gate_sensitivity``: share of the frames with error above the acceptable level (validation
  quantile) that the gate calibrated on validation flags (caution or critical), at least;
  ``gate_flagged_share``: the share of all frames it flags meanwhile, at most;
- ``selective_risk``: the mean local error of the frames the gate calls safe over that of all
  frames, at most;
- ``interval_coverage_FD`` / ``_DE``: the share of test scans whose FD (DE) lies in its conformal
  90 % interval, within ``targets.interval_coverage`` ([low, high]); ``interval_adaptivity_*``:
  the share of the large-error scans (top quarter) whose interval is in the widest quarter, at least;
- ``prompt_accuracy`` / ``false_prompt_rate``: gated prompts against the injected events (the share
  of event frames given the expected prompt, at least; the share of event-free frames prompted, at
  most); the note splits the share by the frame's place in its event (frames 1-5, 6-10, 11 on): a
  share that falls from the first frames to the later ones says the diagnostics' causal baseline
  has taken in the event;
- ``reacquired_local_error`` (reported, no target): the mean local error of the frames the closed
  loop re-rendered, before and after, beside the random control's and the oracle's (every injected
  event frame). The earlier target on the final drift (a cut of 0.25 against random) is retired:
  re-rendering only removes the image-side effects of an event, and even the oracle leaves the
  drift where it was on this data.

``shortfall`` is how far the value is from the target (0 when met); ``note`` gives the numbers that
say why (e.g. the ungated prompt accuracy separates the rules from the gate).
"""

from __future__ import annotations

from typing import Mapping, Sequence

import numpy as np
import pandas as pd

from ultrasodm.hitl.reacquisition import reacquired_local_error


def _row(variant, target, estimator, value, threshold, at_least: bool | None, note: str = "") -> dict:
    """``at_least``: True (value >= threshold), False (<=), None (a reported figure, no target);
    a (low, high) ``threshold`` is a range the value must lie in."""
    ranged = isinstance(threshold, (tuple, list))
    if at_least is None and not ranged:
        status, shortfall = "reported", None
    elif value is None or (isinstance(value, float) and np.isnan(value)):
        status, shortfall = "missed (not measurable)", None
    elif ranged:
        lo, hi = (float(t) for t in threshold)
        met = lo <= value <= hi
        status, shortfall = ("met", 0.0) if met else ("missed", float(lo - value if value < lo else value - hi))
    else:
        met = value >= threshold if at_least else value <= threshold
        status = "met" if met else "missed"
        shortfall = 0.0 if met else float(abs(threshold - value))
    return {
        "variant": variant,
        "target": target,
        "estimator": estimator,
        "value": None if value is None else float(value),
        "direction": "in" if ranged else {True: ">=", False: "<=", None: ""}[at_least],
        "threshold": (
            f"[{threshold[0]}, {threshold[1]}]" if ranged else (None if threshold is None else float(threshold))
        ),
        "status": status,
        "shortfall": shortfall,
        "note": note,
    }


def _per_seed(values) -> str:
    return "per seed " + ", ".join(_fmt(v) for v in values)


def _mean(values) -> float | None:
    vals = [v for v in values if v is not None and not (isinstance(v, float) and np.isnan(v))]
    return float(np.mean(vals)) if vals else None


def reacquisition_effects(table: pd.DataFrame) -> dict:
    """Per condition the local error of the re-rendered frames before / after
    (``hitl.reacquisition.reacquired_local_error``) and the mean FD over the scans the gate re-rendered any frame of,
    pooled over seeds; with the counts."""
    pivot = table.pivot_table(index=["seed", "key"], columns="condition", values="FD", aggfunc="first")
    frames = table[table["condition"] == "reacquired"].set_index(["seed", "key"])["reacquired_frames"]
    affected = frames[frames > 0].index
    out: dict = {"affected_scans": int(len(affected)), "scans": int(len(pivot))}
    for condition, rows in table.groupby("condition"):
        out.update({f"{k}_{condition}": v for k, v in reacquired_local_error(rows).items()})
        if len(affected) and condition in pivot:
            out[f"FD_{condition}"] = float(pivot.loc[affected, condition].mean())
    return out


def _by_event_frame(prompts: Sequence[Mapping]) -> str:
    """'1-5 0.95, 6-10 0.71, 11+ 0.32': the gated expected-prompt share per band of frames of an
    event (``ultrasodm.hitl.prompts.accuracy_by_position``), mean over seeds."""
    # here, not at the top: it loads OpenCV, which importing this module does not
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
                    f"{_per_seed(r['auroc_worst'] for r in comp.get('splits', {}).get('test', {}).get(name, []))}; "
                    f"validation {_fmt(val.get(name, {}).get('auroc_worst_mean'))}; test of all estimators: {others}",
                )
            )
        reps = [r for r in reports if r["variant"] == v]
        flagged = [1.0 - r["shares"]["safe"] for r in reps]
        sens = [r.get("gate_sensitivity") for r in reps]
        rows.append(
            _row(
                v,
                "gate_sensitivity",
                chosen,
                _mean(sens),
                targets["gate_sensitivity"],
                True,
                f"{_per_seed(sens)}; specificity {_fmt(_mean(r.get('gate_specificity') for r in reps))}; "
                f"share above the acceptable error {_fmt(_mean(r.get('share_unacceptable') for r in reps))}",
            )
        )
        rows.append(
            _row(
                v,
                "gate_flagged_share",
                chosen,
                _mean(flagged),
                targets["gate_flagged_share"],
                False,
                _per_seed(flagged),
            )
        )
        risk = [r.get("selective_risk_ratio") for r in reps]
        rows.append(
            _row(
                v,
                "selective_risk",
                chosen,
                _mean(risk),
                targets["selective_risk"],
                False,
                f"{_per_seed(risk)}; mean error of the safe frames over that of all frames",
            )
        )
        for metric in ("FD", "DE"):
            iv = [r["intervals"][metric] for r in reps if "intervals" in r]
            if not iv:
                continue
            cov = [x["coverage"] for x in iv]
            ci = ", ".join(f"[{_fmt(x['coverage_ci'][0])}, {_fmt(x['coverage_ci'][1])}]" for x in iv)
            rows.append(
                _row(
                    v,
                    f"interval_coverage_{metric}",
                    chosen,
                    _mean(cov),
                    tuple(targets["interval_coverage"]),
                    True,
                    f"{_per_seed(cov)} (exact 95 % CI {ci}) over {iv[0]['n_scans']} test scans; "
                    f"mean upper end {_fmt(_mean(x['mean_width'] for x in iv))} mm",
                )
            )
            ad = [x["adaptivity"] for x in iv]
            rows.append(
                _row(
                    v,
                    f"interval_adaptivity_{metric}",
                    chosen,
                    _mean(ad),
                    targets["interval_adaptivity"],
                    True,
                    f"{_per_seed(ad)}; share of the top-quarter {metric} scans in the widest quarter of "
                    f"intervals; Spearman(width, {metric}) {_fmt(_mean(x['width_error_spearman'] for x in iv))}",
                )
            )
        if prompts is not None:
            ps = [p for p in prompts if p["variant"] == v]
            prompt_gate = ps[0].get("estimator", chosen) if ps else chosen  # whose score picks the prompted frames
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
                    prompt_gate,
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
                    prompt_gate,
                    _mean(p["gated"]["false_prompt_rate"] for p in ps),
                    targets["false_prompt_rate"],
                    False,
                    f"ungated {_fmt(_mean(p['ungated']['false_prompt_rate'] for p in ps))}",
                )
            )
        if reacquisition is not None:
            tables = [t for t in reacquisition if len(t) and (t["variant"] == v).all()]
            eff = reacquisition_effects(pd.concat(tables, ignore_index=True)) if tables else {}

            def change(c):
                return (
                    f"{_fmt(eff.get(f'local_error_before_mm_{c}'))} -> {_fmt(eff.get(f'local_error_after_mm_{c}'))} mm"
                )

            after = eff.get("local_error_after_mm_reacquired")
            note = (
                f"the re-rendered frames' local error: closed loop {change('reacquired')}, random frames "
                f"{change('random_control')}, every event frame (oracle) {change('all_events_removed')}; "
                f"{eff.get('affected_scans', 0)} of {eff.get('scans', 0)} scans affected, their FD before "
                f"{_fmt(eff.get('FD_before'))}, reacquired {_fmt(eff.get('FD_reacquired'))}, random "
                f"{_fmt(eff.get('FD_random_control'))}, oracle {_fmt(eff.get('FD_all_events_removed'))} mm"
            )
            rows.append(_row(v, "reacquired_local_error", chosen, after, None, None, note))
    return pd.DataFrame(rows)


def _fmt(v) -> str:
    return "n/a" if v is None else f"{v:.3g}"
