"""The targets table: met / missed and by how much, from hand-made HITL outputs."""

import pandas as pd
import pytest

from ultrasodm.reporting.targets import reacquisition_cut, uncertainty_targets

TARGETS = {
    "auroc_worst": 0.8,
    "gate_sensitivity": 0.8,
    "prompt_accuracy": 0.8,
    "false_prompt_rate": 0.05,
    "reacquisition_cut": 0.25,
}


def _reacq(seed, fd):
    rows = []
    for key, (before, reacq, rand, n) in fd.items():
        for cond, v, k in (("before", before, 0), ("reacquired", reacq, n), ("random_control", rand, n)):
            rows.append({"variant": "v", "seed": seed, "key": key, "condition": cond, "reacquired_frames": k, "FD": v})
    return pd.DataFrame(rows)


def _band(first, last, share):
    return {"first": first, "last": last, "frames": 10, "share_expected_prompt": share}


def test_reacquisition_cut_counts_only_the_affected_scans():
    t = _reacq(0, {"a": (10.0, 6.0, 8.0, 3), "b": (5.0, 5.0, 5.0, 0)})  # b: no critical frame
    cut = reacquisition_cut(t)
    assert cut["affected_scans"] == 1 and cut["scans"] == 2
    assert cut["cut"] == pytest.approx(1 - 6.0 / 8.0)
    assert reacquisition_cut(_reacq(0, {"b": (5.0, 5.0, 5.0, 0)}))["cut"] is None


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
    reports = [
        {
            "variant": "v",
            "gate_sensitivity": 0.7,
            "gate_specificity": 0.9,
            "share_unacceptable": 0.2,
            "shares": {"safe": 0.8},
        }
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
    assert paper["status"] == "missed" and paper["shortfall"] == pytest.approx(0.3)
    assert table.loc["gate_sensitivity", "shortfall"] == pytest.approx(0.1)
    assert table.loc["prompt_accuracy", "status"] == "met"
    note = table.loc["prompt_accuracy", "note"]
    assert note.startswith("prompts: learned; the diagnostic rules under the same gate 0.55; ungated")
    assert note.endswith("; by frame of the event 1-5 0.95, 6+ 0.4")
    fp = table.loc["false_prompt_rate"]
    assert fp["direction"] == "<=" and fp["status"] == "missed" and fp["shortfall"] == pytest.approx(0.03)
    assert (
        table.loc["reacquisition_cut", "value"] == pytest.approx(0.25)
        and table.loc["reacquisition_cut", "status"] == "met"
    )
    no_data = uncertainty_targets(TARGETS, [comp], reports).set_index("target")
    assert "prompt_accuracy" not in no_data.index  # real data: no events, no prompt rows
