"""Streaming benchmark on a tiny saved model and a tiny split: the numbers it writes are consistent
(a few seconds; not a timed test)."""

import json

import numpy as np
import pandas as pd
import pytest
import torch

from testkit.config import tiny_config
from testkit.models import write_tiny_split
from ultrasodm.bench.streaming import StreamingSettings, benchmark_streaming, latency_summary
from ultrasodm.models.registry import build_from_spec, model_record
from ultrasodm.models.variants import variant_spec


def test_latency_summary_of_known_latencies():
    s = latency_summary([0.01] * 98 + [0.05, 0.09], acquisition_fps=20, goal_factor=2)
    assert s["frames"] == 100
    assert s["fps"] == pytest.approx(100 / (0.98 + 0.14))
    assert s["p50_ms"] == pytest.approx(10.0)
    assert s["max_ms"] == pytest.approx(90.0)
    assert s["p99_ms"] == pytest.approx(50 + 0.01 * 40, rel=1e-6)  # numpy's linear interpolation
    assert s["meets_realtime"] and s["meets_goal"] and s["realtime_factor"] == pytest.approx(s["fps"] / 20)
    slow = latency_summary([0.04] * 10, acquisition_fps=20, goal_factor=2)
    assert slow["meets_realtime"] and not slow["meets_goal"]


@pytest.fixture(scope="module")
def saved_model(tmp_path_factory):
    folder = tmp_path_factory.mktemp("bench_streaming")
    cfg = tiny_config()
    spec = variant_spec(cfg, "ultrasodm")
    torch.manual_seed(0)
    model = build_from_spec(spec, embedding_dim=3)
    torch.nn.init.normal_(model.regressor.net[-1].weight, std=0.5)
    model.set_target_stats(np.zeros(6), np.ones(6))
    path = folder / "model.pt"
    torch.save(model_record(model, spec, 3, window=4), path)
    files = write_tiny_split(folder, "test", n_scans=1, n_frames=12, size=(16, 24), embedding_dim=3)
    return path, files, folder


def test_benchmark_streaming_writes_consistent_numbers(saved_model):
    path, files, folder = saved_model
    out = {k: folder / f"streaming.{k}" for k in ("json", "csv", "png", "pdf")}
    settings = StreamingSettings(k=3, seed=1, max_frames=10, warmup_frames=2)
    result = benchmark_streaming(path, files, settings, out["json"], out["csv"], out["png"], out["pdf"])
    data = json.loads(out["json"].read_text())
    assert data["settings"]["window"] == 4 and data["variant"] == "ultrasodm"
    # the streamed outputs are the re-run window's outputs
    assert data["max_abs_difference_stream_vs_window"] < 1e-4
    per_frame = pd.read_csv(out["csv"])
    assert set(per_frame["method"]) == {
        "stream",
        "window",
        "inputs",
        "stream+inputs",
        "window+inputs",
        "stream[torch]",  # the eager engine, measured beside ONNX Runtime in the same run
        "inputs[torch]",
        "stream[torch]+inputs[torch]",
    }
    assert data["settings"]["engine"] == "onnxruntime"
    assert (per_frame.groupby("method").size() == 9).all()  # frames 1..9
    wide = per_frame.pivot(index="frame", columns="method", values="seconds")
    np.testing.assert_allclose(wide["stream+inputs"], wide["stream"] + wide["inputs"], rtol=1e-5)
    for method, summ in data["summary"].items():
        assert summ["fps"] == pytest.approx(9 / wide[method].sum(), rel=1e-4)
    assert data["speedup_fps"] == pytest.approx(data["summary"]["stream"]["fps"] / data["summary"]["window"]["fps"])
    assert out["png"].stat().st_size > 10_000 and out["pdf"].stat().st_size > 5_000
    assert result["summary"] == data["summary"]


def test_streaming_options_time_every_option_on_the_same_frames(saved_model):
    from ultrasodm.bench.streaming_options import markdown_table, run_options
    from ultrasodm.priors.contrastive import ContrastiveConfig, FrameEncoder, save_encoder

    path, files, folder = saved_model
    encoder_path = folder / "encoder.pt"
    save_encoder(encoder_path, FrameEncoder(3, 4), ContrastiveConfig.from_dict({}), (16, 24))
    result = run_options(path, files, encoder_path, k=3, window=4, max_frames=10, warmup=4, compile=False)
    rows = result["options"]
    assert "ONNX Runtime, 1 thread" in rows and "torch eager, 1 thread" in rows
    assert {r["frames"] for r in rows.values()} == {10 - 4} == {result["frames_timed"]}
    table = markdown_table(result)
    assert table.count("\n") == len(rows) + 1 and "| ONNX Runtime, 1 thread |" in table
