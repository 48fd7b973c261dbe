"""The ablation's effect estimates (ultrasodm.metrics.effects) on constructed data with a known
effect: the subject-cluster bootstrap interval covers it at about its nominal rate, it finds no
effect where there is none, and the pairing refuses tables that do not pair."""

import numpy as np
import pandas as pd
import pytest

from ultrasodm.core.errors import DataError
from ultrasodm.metrics.effects import effects_table, paired_effect, paired_scans, power_check


def constructed_runs(rng, delta, n_subjects=12, scans=4, seeds=3, subject_sd=1.0, scan_sd=0.5, seed_sd=0.3):
    """Per-scan tables of a parent and a child row: the child's metric is the parent's plus
    ``delta`` plus a subject-level effect spread (what makes subjects the independent unit) and
    noise per scan and seed. The parent's scan difficulty is shared (pairing removes it)."""
    rows_p, rows_c = [], []
    for j in range(n_subjects):
        subject_effect = rng.normal(0, subject_sd)
        for s in range(scans):
            difficulty = rng.gamma(4.0, 4.0)  # a hard scan is hard for both rows
            scan_effect = rng.normal(0, scan_sd)
            for k in range(seeds):
                key = f"sub{j:03d}__scan{s}"
                parent = difficulty + rng.normal(0, seed_sd)
                child = difficulty + delta + subject_effect + scan_effect + rng.normal(0, seed_sd)
                rows_p.append({"seed": k, "key": key, "subject": f"{j:03d}", "DE": parent})
                rows_c.append({"seed": k, "key": key, "subject": f"{j:03d}", "DE": child})
    return pd.DataFrame(rows_c), pd.DataFrame(rows_p)


def test_interval_covers_the_true_effect_at_about_the_nominal_rate():
    rng = np.random.default_rng(0)
    delta, hits, n = -1.5, 0, 200
    for trial in range(n):
        child, parent = constructed_runs(rng, delta)
        e = paired_effect(paired_scans(child, parent, "DE"), n_seeds=3, n_resamples=1000, seed=trial)
        hits += e.ci_low <= delta + 0.0 <= e.ci_high
    # the subject effects have mean 0, so the true mean difference is delta; a percentile bootstrap
    # over 12 clusters covers a little under 95 %: binomial bounds around it for 200 trials
    assert 0.86 <= hits / n <= 0.99, hits / n


def test_no_effect_is_rarely_decided_and_a_large_one_always():
    rng = np.random.default_rng(1)
    decided_null = []
    for trial in range(150):
        child, parent = constructed_runs(rng, 0.0)
        e = paired_effect(paired_scans(child, parent, "DE"), n_seeds=3, n_resamples=1000, seed=trial)
        decided_null.append(e.decided)
        assert 0 <= e.p_value <= 1
    assert np.mean(decided_null) <= 0.13  # about 5 % (nominal), with the small-sample undercoverage
    child, parent = constructed_runs(rng, -5.0)
    e = paired_effect(paired_scans(child, parent, "DE"), n_seeds=3, n_resamples=2000, seed=0)
    assert e.decided and e.ci_high < 0 and e.p_value < 0.01 and e.n_subjects == 12 and e.n_scans == 48


def test_seeds_are_averaged_before_subjects_and_pairing_is_by_seed_and_scan():
    child, parent = constructed_runs(np.random.default_rng(2), -1.0, n_subjects=3, scans=2, seeds=2)
    table = paired_scans(child, parent, "DE")
    assert len(table) == 6 and set(table["subject"]) == {"000", "001", "002"}
    merged = child.merge(parent, on=["seed", "key"], suffixes=("_c", "_p"))
    expected = (merged["DE_c"] - merged["DE_p"]).groupby(merged["key"]).mean().sort_index()
    np.testing.assert_allclose(table.set_index("key")["diff"].sort_index(), expected)
    e = paired_effect(table, n_seeds=2, n_resamples=500)
    np.testing.assert_allclose(e.delta, table.groupby("subject")["diff"].mean().mean())
    np.testing.assert_allclose(e.relative, e.child_mean / e.parent_mean - 1)


def test_tables_that_do_not_pair_are_refused():
    child, parent = constructed_runs(np.random.default_rng(3), 0.0, n_subjects=2, scans=2, seeds=2)
    with pytest.raises(DataError, match="not seeds of its parent"):
        paired_scans(child.assign(seed=child["seed"] + 5), parent, "DE", "row against parent")
    with pytest.raises(DataError, match="not in both tables"):
        paired_scans(child.iloc[1:], parent, "DE", "row against parent")
    with pytest.raises(DataError, match="lacks columns"):
        paired_scans(child.drop(columns="subject"), parent, "DE", "row against parent")


def test_effects_table_and_power_check():
    rng = np.random.default_rng(4)
    child, parent = constructed_runs(rng, -2.0)
    child["GPE_score"] = 0.5 + rng.normal(0, 0.01, len(child))
    parent["GPE_score"] = 0.4 + rng.normal(0, 0.01, len(parent))
    effects = effects_table(
        {"child": child, "parent": parent}, [("child", "parent", "step", "components.x")], ["DE", "GPE_score"], 1000
    )
    assert list(effects["metric"]) == ["DE", "GPE_score"]
    # lower DE and higher score are both improvements
    assert list(effects["better"]) == ["yes", "yes"] and effects["n_seeds"].tolist() == [3, 3]
    power = power_check(effects, {"DE": 0.01, "GPE_score": 1.0})
    assert power["met"].tolist() == [False, True]
    assert (power["ci_width"] == effects["ci_high"] - effects["ci_low"]).all()
