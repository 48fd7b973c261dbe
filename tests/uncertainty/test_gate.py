"""Safety gate: the three-level rule at and around its thresholds, and the thresholds file."""

import json

import numpy as np
import pytest

from ultrasodm.core.errors import DataError
from ultrasodm.uncertainty.gate import (
    CAUTION,
    CRITICAL,
    SAFE,
    Thresholds,
    gate_level,
    gate_levels,
    level_shares,
    load_thresholds,
    save_thresholds,
)


def test_levels_at_and_around_the_boundaries():
    tau1, tau2 = 0.2, 0.5
    s = np.array([0.0, np.nextafter(tau1, 0), tau1, 0.3, np.nextafter(tau2, 0), tau2, 7.0])
    assert gate_levels(s, tau1, tau2).tolist() == [SAFE, SAFE, CAUTION, CAUTION, CAUTION, CRITICAL, CRITICAL]


def test_equal_thresholds_leave_no_caution_band():
    assert gate_levels([0.1, 0.2, 0.3], 0.2, 0.2).tolist() == [SAFE, CRITICAL, CRITICAL]


def test_single_frame_and_shares():
    th = Thresholds(1.0, 2.0)
    assert [gate_level(x, th) for x in (0.5, 1.0, 2.0)] == [SAFE, CAUTION, CRITICAL]
    shares = level_shares(gate_levels([0.1, 0.1, 1.5, 3.0], 1.0, 2.0))
    assert shares == {"safe": 0.5, "caution": 0.25, "critical": 0.25}


def test_bad_thresholds_are_refused():
    with pytest.raises(ValueError):
        Thresholds(0.5, 0.2)
    with pytest.raises(ValueError):
        Thresholds(float("inf"), float("inf"))
    with pytest.raises(ValueError):
        gate_levels([np.nan], 0.1, 0.2)


def test_thresholds_round_trip_and_bad_file(tmp_path):
    th = Thresholds(0.125, 0.5, {"rule": "x", "n_frames": 3})
    save_thresholds(tmp_path / "t.json", th)
    assert load_thresholds(tmp_path / "t.json") == th
    (tmp_path / "bad.json").write_text(json.dumps({"tau1": 1.0}))
    with pytest.raises(DataError, match="bad.json"):
        load_thresholds(tmp_path / "bad.json")
