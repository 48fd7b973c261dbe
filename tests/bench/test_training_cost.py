"""FLOPs of a training step (the GPU-hours estimate of docs/cluster.md)."""

import json

import pytest

from testkit.config import tiny_config
from ultrasodm.bench.training_cost import main, training_step_flops
from ultrasodm.core.errors import ConfigError


def test_step_flops_are_linear_in_the_windows_and_grow_with_the_frame():
    cfg = tiny_config()
    one = training_step_flops(cfg, "ultrasodm", windows=1, window=4)
    three = training_step_flops(cfg, "ultrasodm", windows=3, window=4)
    assert one["flops"] > 0 and three["flops"] == pytest.approx(3 * one["flops"], rel=0.02)
    assert one["flops"] == 3 * one["forward_flops"]
    # a larger frame costs more: the encoders' convolutions scale with the pixels
    big = training_step_flops(tiny_config(), "baseline", windows=1, window=4)
    cfg_big = tiny_config()
    cfg_big["preprocess"]["image_size"] = [128, 160]  # 4x the pixels of the default 64 x 80
    assert training_step_flops(cfg_big, "baseline", windows=1, window=4)["flops"] > 2 * big["flops"]
    with pytest.raises(ConfigError, match="no network"):
        training_step_flops(cfg, "linear", windows=1, window=4)


def test_cli_writes_one_row_per_variant(tmp_path):
    out = tmp_path / "flops.json"
    assert main(["--variants", "baseline", "flow", "--windows", "1", "--window", "3", "--out", str(out)]) == 0
    rows = json.loads(out.read_text())["steps"]
    assert [r["variant"] for r in rows] == ["baseline", "flow"] and rows[1]["flops"] > rows[0]["flops"]
