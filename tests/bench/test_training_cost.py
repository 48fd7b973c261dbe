"""FLOPs of a training step (the GPU-hours estimate of docs/cluster.md)."""

import json

import pytest

from testkit.config import tiny_config
from ultrasodm.bench.training_cost import training_flops_job, training_step_flops, variant_training_flops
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


def test_the_job_scales_the_step_to_the_batch_and_the_training(tmp_path):
    cfg = tiny_config()
    rows = {r["variant"]: r for r in training_flops_job(cfg, tmp_path / "flops.json", windows=1)}
    assert "linear" not in rows and set(rows) == {v for v in cfg["variants"] if v != "linear"}
    assert json.loads((tmp_path / "flops.json").read_text())["variants"][0]["variant"] == next(iter(rows))
    base = rows["baseline"]
    assert (
        base["window"] == cfg["training"]["curriculum"]["end"]
        and base["windows_per_step"] == cfg["training"]["batch_size"]
    )
    assert base["step_flops"] == base["flops_per_window"] * base["windows_per_step"]
    assert base["training_flops"] == base["step_flops"] * cfg["training"]["epochs"] * cfg["training"]["steps_per_epoch"]
    # dynamic batching: batch_frames // T windows a step
    dynamic = tiny_config(batch_frames=12)
    assert variant_training_flops(dynamic, "baseline", windows=1)["windows_per_step"] == 12 // base["window"]


def test_training_inputs_serve_a_row_that_times_pairs_by_scan_position():
    # the shared set-up of the FLOP count and the GPU check: the whole-scan row reads its windows' start
    import torch

    from ultrasodm.bench.cuda_check import training_inputs

    model, criterion, batch = training_inputs(tiny_config(), "flow_mamba_long", 2, 5, torch.device("cpu"))
    assert batch["start"].tolist() == [0, 0]
    assert torch.isfinite(criterion(model(batch), batch)["total"])
