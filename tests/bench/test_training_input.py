"""The training-input benchmark reads the trainer's windows for each worker count and reports them."""

import json

import pytest

from testkit.models import write_tiny_split
from ultrasodm.bench.training_input import main


def test_reports_every_worker_count_over_the_same_windows(tmp_path):
    split = write_tiny_split(tmp_path, "train", n_scans=2, n_frames=10, seed=1)
    out = tmp_path / "input.json"
    args = ["--cache", split["cache"], "--flow", split["flow"], "--workers", "0", "2", "--window", "4"]
    result = main([*args, "--batch", "3", "--steps", "2", "--out", str(out)])
    assert json.loads(out.read_text()) == result
    assert [r["num_workers"] for r in result["runs"]] == [0, 2]
    for row in result["runs"]:
        assert (
            row["windows_per_s"] * row["seconds"] == pytest.approx(6) and result["steps"] * result["batch_windows"] == 6
        )
    assert result["image_size"] == [16, 24]
