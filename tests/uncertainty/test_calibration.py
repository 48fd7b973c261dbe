"""Threshold calibration rule and its test-split report on constructed data."""

import numpy as np
import pytest

from ultrasodm.core.geometry import params_to_matrix
from ultrasodm.uncertainty.calibration import (
    evaluate_thresholds,
    fit_thresholds,
    local_point_error,
    reliability_table,
    resolve_error_levels,
)
from ultrasodm.uncertainty.gate import Thresholds


def test_local_point_error_is_corner_distance_in_mm():
    S = np.diag([0.5, 0.25, 1.0, 1.0])
    gt = np.repeat(np.eye(4)[None], 3, 0)
    pred = gt.copy()
    pred[1, 0, 3] = 2.0  # 2 mm shift in x: every corner moves 2 mm
    pred[2] = params_to_matrix(np.array([np.pi / 2, 0, 0, 0, 0, 0]))  # 90 deg about z through the origin
    err = local_point_error(pred, gt, S, (5, 9))
    corners = np.array([[0.5, 0.25], [4.5, 0.25], [0.5, 1.25], [4.5, 1.25]])  # mm
    # A 90-degree rotation moves a point at radius r by r * sqrt(2).
    expected_rot = np.mean(np.linalg.norm(corners, axis=1) * np.sqrt(2))
    np.testing.assert_allclose(err, [0.0, 2.0, expected_rot], rtol=1e-12)


def test_thresholds_where_expected_error_reaches_each_level():
    s = np.linspace(0, 1, 1001)
    err = np.where(s < 0.3, 0.1, np.where(s < 0.7, 0.5, 2.0))  # a step-shaped reliability curve
    th = fit_thresholds(s, err, acceptable_mm=0.3, critical_mm=1.0)
    assert th.tau1 == pytest.approx(0.3)
    assert th.tau2 == pytest.approx(0.7)
    assert th.details["tau1_reached_on_validation"] and th.details["tau2_reached_on_validation"]


def test_noisy_linear_error_gives_thresholds_near_the_inverse():
    rng = np.random.default_rng(0)
    s = rng.uniform(0, 1, 20000)
    err = 2.0 * s + rng.normal(0, 0.2, s.size)  # E[err | s] = 2 s
    th = fit_thresholds(s, err, acceptable_mm=0.6, critical_mm=1.6)
    assert th.tau1 == pytest.approx(0.3, abs=0.03)
    assert th.tau2 == pytest.approx(0.8, abs=0.03)


def test_unreached_level_flags_only_beyond_validation_range():
    s = np.linspace(0, 1, 50)
    th = fit_thresholds(s, 0.1 + 0 * s, acceptable_mm=0.05, critical_mm=5.0)
    assert th.tau1 == 0.0  # everything is already above the acceptable error
    assert th.tau2 > 1.0 and th.tau2 == pytest.approx(1.0)
    assert not th.details["tau2_reached_on_validation"]


def test_error_levels_from_quantiles_or_configured_mm():
    err = np.arange(101, dtype=float)
    cfg = {
        "acceptable_error_mm": None,
        "critical_error_mm": None,
        "acceptable_error_quantile": 0.8,
        "critical_error_quantile": 0.95,
    }
    e1, e2, _ = resolve_error_levels(err, cfg)
    assert (e1, e2) == (80.0, 95.0)
    e1, e2, _ = resolve_error_levels(err, {**cfg, "acceptable_error_mm": 3.0, "critical_error_mm": 7.0})
    assert (e1, e2) == (3.0, 7.0)
    with pytest.raises(ValueError):
        resolve_error_levels(err, {**cfg, "acceptable_error_mm": 9.0, "critical_error_mm": 7.0})


def _th(tau1=0.3, tau2=0.7, e1=0.6, e2=1.4):
    return Thresholds(tau1, tau2, {"acceptable_error_mm": e1, "critical_error_mm": e2})


def test_auroc_and_spearman_sanity():
    rng = np.random.default_rng(1)
    s = rng.uniform(0, 1, 4000)
    good = evaluate_thresholds(s, 2 * s, _th())  # error grows with sigma^2: perfect ranking
    assert good["auroc_unacceptable"] == pytest.approx(1.0)
    assert good["spearman_rho"] == pytest.approx(1.0)
    assert good["gate_sensitivity"] == 1.0
    bad = evaluate_thresholds(s, 2 * (1 - s), _th())  # reversed
    assert bad["auroc_unacceptable"] == pytest.approx(0.0)
    assert bad["spearman_rho"] == pytest.approx(-1.0)
    noise = evaluate_thresholds(s, rng.uniform(0, 2, s.size), _th())  # unrelated
    assert noise["auroc_unacceptable"] == pytest.approx(0.5, abs=0.05)
    assert abs(noise["spearman_rho"]) < 0.05
    assert sum(good["shares"].values()) == pytest.approx(1.0)
    assert good["shares"]["safe"] == pytest.approx(0.3, abs=0.03)


def test_auroc_is_null_when_one_class_is_missing():
    s = np.linspace(0, 1, 10)
    rep = evaluate_thresholds(s, 0 * s, _th())
    assert rep["auroc_unacceptable"] is None and rep["share_unacceptable"] == 0.0


def test_reliability_bins_are_equal_count_and_ordered():
    s = np.arange(100, dtype=float)
    rows = reliability_table(s, s / 10, n_bins=4)
    assert [r["n"] for r in rows] == [25] * 4
    assert [r["sigma2_mean"] for r in rows] == [12.0, 37.0, 62.0, 87.0]
    assert rows[-1]["error_mean_mm"] == pytest.approx(8.7)


def test_quantile_rule_is_an_alert_budget():
    from ultrasodm.uncertainty.calibration import calibrate

    s = np.arange(1, 101, dtype=float)
    cfg = {"rule": "quantile", "sigma2_quantiles": [0.8, 0.95], "acceptable_error_mm": 1.0, "critical_error_mm": 2.0}
    th = calibrate(s, np.zeros_like(s), cfg)
    assert (th.tau1, th.tau2) == (pytest.approx(80.2), pytest.approx(95.05))
    assert th.details["acceptable_error_mm"] == 1.0
    iso = calibrate(s, s / 50, {**cfg, "rule": "isotonic"})  # error reaches 1 mm at sigma^2 = 50
    assert iso.tau1 == 50.0 and iso.tau2 == 100.0


def test_sensitivity_rule_flags_the_target_share_of_bad_validation_frames():
    from ultrasodm.uncertainty.calibration import calibrate

    rng = np.random.default_rng(0)
    err = rng.exponential(1.0, 2000)
    s2 = err * rng.uniform(0.5, 1.5, 2000)  # informative, not perfect
    cfg = {
        "rule": "sensitivity",
        "target_sensitivity": 0.8,
        "acceptable_error_quantile": 0.8,
        "critical_error_quantile": 0.95,
        "acceptable_error_mm": None,
        "critical_error_mm": None,
    }
    th = calibrate(s2, err, cfg)
    e1, e2 = np.quantile(err, [0.8, 0.95])
    assert (s2[err > e1] >= th.tau1).mean() >= 0.8 and (s2[err > e2] >= th.tau2).mean() >= 0.8
    # the largest such tau: the next larger validation sigma^2 would flag fewer than 80 %
    above = np.sort(s2[err > e1])
    nxt = above[above > th.tau1][0]
    assert (s2[err > e1] >= nxt).mean() < 0.8
    assert th.tau1 <= th.tau2


def test_false_alarm_rule_budgets_the_event_free_frames():
    """Event-free scores 0..99 and 20 event frames scoring high: at most 5 % / 1 % of the 100
    event-free frames reach tau1 / tau2, whatever the event frames score; without event codes the
    budget is over all frames."""
    from ultrasodm.uncertainty.calibration import calibrate

    quiet = np.arange(100, dtype=float)
    s = np.r_[quiet, np.full(20, 50.5)]
    events = np.r_[np.zeros(100, int), np.full(20, 2)]
    error = np.linspace(0.1, 1.0, s.size)
    cfg = {
        "rule": "false_alarm",
        "false_alarm_rates": [0.05, 0.01],
        "acceptable_error_quantile": 0.8,
        "critical_error_quantile": 0.95,
    }
    th = calibrate(s, error, cfg, events=events)
    assert (quiet >= th.tau1).sum() == 5 and (quiet >= th.tau2).sum() == 1
    assert 94 < th.tau1 <= 95 and th.details["event_free_frames"] == 100
    all_frames = calibrate(s, error, cfg)  # no events: every frame counts
    assert (s >= all_frames.tau1).sum() == 6 and not all_frames.details["events_known"]
    with pytest.raises(ValueError, match="critical rate"):
        calibrate(s, error, {**cfg, "false_alarm_rates": [0.01, 0.05]}, events=events)
