"""The targets table: met / missed and by how much, from hand-made HITL outputs."""

import pandas as pd
import pytest

from ultrasodm.reporting.targets import reacquisition_effects, uncertainty_targets

TARGETS = {
    "auroc_worst": 0.85,
    "gate_sensitivity": 0.8,
    "gate_flagged_share": 0.25,
    "selective_risk": 0.6,
    "interval_coverage": [0.85, 0.95],
    "interval_adaptivity": 0.5,
    "prompt_accuracy": 0.8,
    "false_prompt_rate": 0.05,
}


def _reacq(seed, fd):
    """Per scan (FD before, reacquired, random, frames re-rendered); the re-rendered frames' local
    error 2 mm before, 1 mm after the closed loop, 1.5 mm after the random control."""
    rows = []
    for key, (before, reacq, rand, n) in fd.items():
        for cond, v, k, after in (
            ("before", before, 0, None),
            ("reacquired", reacq, n, 1.0),
            ("random_control", rand, n, 1.5),
        ):
            rows.append(
                {
                    "variant": "v",
                    "seed": seed,
                    "key": key,
                    "condition": cond,
                    "reacquired_frames": k,
                    "FD": v,
                    "local_error_before_mm": None if after is None or not k else 2.0,
                    "local_error_after_mm": None if not k else after,
                }
            )
    return pd.DataFrame(rows)


def _band(first, last, share):
    return {"first": first, "last": last, "frames": 10, "share_expected_prompt": share}


def test_reacquisition_effects_count_only_the_affected_scans_and_frames():
    t = _reacq(0, {"a": (10.0, 6.0, 8.0, 3), "b": (5.0, 5.0, 5.0, 0)})  # b: no critical frame
    eff = reacquisition_effects(t)
    assert eff["affected_scans"] == 1 and eff["scans"] == 2
    assert eff["FD_reacquired"] == 6.0 and eff["FD_random_control"] == 8.0
    assert eff["local_error_before_mm_reacquired"] == 2.0 and eff["local_error_after_mm_reacquired"] == 1.0
    assert eff["local_error_after_mm_random_control"] == 1.5
    none = reacquisition_effects(_reacq(0, {"b": (5.0, 5.0, 5.0, 0)}))
    assert none["local_error_after_mm_reacquired"] is None and "FD_reacquired" not in none


def test_targets_table_says_met_or_missed_and_by_how_much():
    comp = {
        "variant": "v",
        "chosen": "ensemble",
        "paper": "mc_dropout",
        "summary": [
            {"split": s, "estimator": e, "auroc_worst_mean": a}
            for s in ("val", "test")
            for e, a in (("mc_dropout", 0.5), ("ensemble", 0.85))
        ],
    }
    interval = {"n_scans": 64, "coverage_ci": [0.8, 0.95], "mean_width": 30.0, "width_error_spearman": 0.5}
    reports = [
        {
            "variant": "v",
            "gate_sensitivity": sens,
            "gate_specificity": 0.9,
            "share_unacceptable": 0.2,
            "shares": {"safe": safe},
            "selective_risk_ratio": 0.7,
            "intervals": {
                "FD": {**interval, "coverage": cov, "adaptivity": 0.6},
                "DE": {**interval, "coverage": 0.97, "adaptivity": 0.4},
            },
        }
        for sens, safe, cov in ((0.6, 0.8, 0.88), (0.8, 0.6, 0.92))
    ]
    prompts = [  # two seeds, alike but for the share by frame of the event and the rules' row
        {
            "variant": "v",
            "generator": "learned",
            "gated": {"accuracy": 0.9, "accuracy_when_prompted": 0.95, "false_prompt_rate": 0.08}
            | {"by_event_frame": [_band(1, 5, early), _band(6, None, late)]},
            "gated_rules": {"accuracy": rules},
            "ungated": {"accuracy": 0.3, "false_prompt_rate": 0.2},
        }
        for early, late, rules in ((1.0, 0.5, 0.6), (0.9, 0.3, 0.5))
    ]
    table = uncertainty_targets(TARGETS, [comp], reports, prompts, [_reacq(0, {"a": (10.0, 6.0, 8.0, 3)})]).set_index(
        "target"
    )
    assert table.loc["auroc_worst", ["estimator", "status", "shortfall"]].tolist() == ["ensemble", "met", 0.0]
    paper = table.loc["auroc_worst (paper's estimator)"]
    assert paper["status"] == "missed" and paper["shortfall"] == pytest.approx(0.35)
    sens = table.loc["gate_sensitivity"]  # the mean over seeds, each seed's in the note
    assert sens["shortfall"] == pytest.approx(0.1) and sens["note"].startswith("per seed 0.6, 0.8;")
    flagged = table.loc["gate_flagged_share"]
    assert flagged["value"] == pytest.approx(0.3) and flagged["status"] == "missed"
    assert table.loc["selective_risk", "shortfall"] == pytest.approx(0.1)
    fd, de = table.loc["interval_coverage_FD"], table.loc["interval_coverage_DE"]
    assert fd["status"] == "met" and fd["direction"] == "in" and fd["threshold"] == "[0.85, 0.95]"
    assert de["status"] == "missed" and de["shortfall"] == pytest.approx(0.02)
    assert table.loc["interval_adaptivity_FD", "status"] == "met"
    assert table.loc["interval_adaptivity_DE", "status"] == "missed"
    assert table.loc["prompt_accuracy", "status"] == "met"
    note = table.loc["prompt_accuracy", "note"]
    assert note.startswith("prompts: learned; the diagnostic rules under the same gate 0.55; ungated")
    assert note.endswith("; by frame of the event 1-5 0.95, 6+ 0.4")
    fp = table.loc["false_prompt_rate"]
    assert fp["direction"] == "<=" and fp["status"] == "missed" and fp["shortfall"] == pytest.approx(0.03)
    reacq = table.loc["reacquired_local_error"]  # reported: the FD-cut target is retired
    assert reacq["status"] == "reported" and reacq["value"] == 1.0
    assert reacq["note"].startswith(
        "the re-rendered frames' local error: closed loop 2 -> 1 mm, random frames 2 -> 1.5 mm"
    )
    no_data = uncertainty_targets(TARGETS, [comp], reports).set_index("target")
    assert "prompt_accuracy" not in no_data.index  # real data: no events, no prompt rows
