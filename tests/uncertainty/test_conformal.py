"""Split-conformal trajectory intervals: coverage on exchangeable synthetic scans within the
binomial bounds, the finite-sample rank, and adaptivity when the scale carries the error."""

import math

import numpy as np
import pytest

from ultrasodm.uncertainty.conformal import (
    calibrate_intervals,
    clopper_pearson,
    conformal_quantile,
    coverage_report,
    frame_error_scale,
    interval_upper,
    scan_scales,
)


def _scans(rng, n, informative=True):
    """n scans: a scale u (from the estimator) and an error m = u * |noise| (the scale carries the
    error) or m independent of u (an uninformative estimator)."""
    u = rng.lognormal(1.0, 0.6, n)
    noise = np.abs(rng.normal(1.0, 0.5, n))
    m = u * noise if informative else rng.lognormal(1.0, 0.6, n) * noise
    return m, u


def test_coverage_is_nominal_over_repeated_calibrations():
    """Over many calibration / test draws the mean coverage lies in [1 - alpha, 1 - alpha + 1/(n+1)]
    (the split-conformal guarantee), within three binomial standard errors of the pooled count."""
    rng = np.random.default_rng(0)
    alpha, n_cal, n_test, reps = 0.1, 24, 200, 400
    covered = 0
    for _ in range(reps):
        m, u = _scans(rng, n_cal)
        q = calibrate_intervals(m, u, alpha)["q"]
        mt, ut = _scans(rng, n_test)
        covered += int((mt <= interval_upper(ut, q)).sum())
    total = reps * n_test
    se = math.sqrt(0.9 * 0.1 / reps)  # the calibration draw dominates the spread of the coverage
    assert 1 - alpha - 3 * se <= covered / total <= 1 - alpha + 1 / (n_cal + 1) + 3 * se
    # an uninformative scale still covers: the guarantee does not depend on the estimator
    m, u = _scans(rng, 2000, informative=False)
    q = calibrate_intervals(m[:1000], u[:1000], alpha)["q"]
    rep = coverage_report(m[1000:], interval_upper(u[1000:], q))
    lo, hi = rep["coverage_ci"]
    assert lo <= 0.9 <= hi + 0.01 and 0.86 <= rep["coverage"] <= 0.94


def test_informative_scale_makes_the_intervals_adaptive():
    rng = np.random.default_rng(1)
    m, u = _scans(rng, 400)
    q = calibrate_intervals(m[:200], u[:200], 0.1)["q"]
    good = coverage_report(m[200:], interval_upper(u[200:], q))
    m2, u2 = _scans(rng, 400, informative=False)
    q2 = calibrate_intervals(m2[:200], u2[:200], 0.1)["q"]
    bad = coverage_report(m2[200:], interval_upper(u2[200:], q2))
    assert good["adaptivity"] >= 0.5 > bad["adaptivity"]
    assert good["width_error_spearman"] > 0.5 > abs(bad["width_error_spearman"])


def test_conformal_rank_and_the_infinite_interval():
    scores = np.arange(1.0, 10.0)  # 9 scores: rank ceil(10 * 0.9) = 9, the largest
    assert conformal_quantile(scores, 0.1) == 9.0
    assert conformal_quantile(scores[:8], 0.1) == math.inf  # 8 scans cannot give a 90 % bound
    assert conformal_quantile(scores, 0.5) == 5.0
    assert not calibrate_intervals(scores[:8], np.ones(8), 0.1)["finite"]
    with pytest.raises(ValueError, match="positive scale"):
        calibrate_intervals([1.0, 2.0], [1.0, 0.0], 0.1)


def test_scan_scales_add_up_the_frames_error_along_the_chain():
    e = np.array([1.0, 2.0, 3.0])
    u = scan_scales(e)
    assert u["FD"] == 6.0 and u["DE"] == pytest.approx((1 + 3 + 6) / 3)
    np.testing.assert_allclose(frame_error_scale([4.0, 9.0], "mc_dropout"), [2.0, 3.0])
    np.testing.assert_allclose(frame_error_scale([0.5, 2.0], "error_model"), [0.5, 2.0])
    lo, hi = clopper_pearson(9, 10)
    assert lo < 0.9 < hi <= 1.0 and clopper_pearson(10, 10)[1] == 1.0
