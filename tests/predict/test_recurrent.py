"""The long-context rows' causal pass: predicting a whole scan in one window equals streaming it
pair by pair with the temporal module's state carried, and what cannot stream is refused."""

import numpy as np
import pytest
import torch

from testkit.config import tiny_config
from testkit.models import write_tiny_split
from ultrasodm.core.errors import ConfigError
from ultrasodm.models.registry import build_from_spec
from ultrasodm.models.variants import variant_spec
from ultrasodm.predict.recurrent import stream_scan_params
from ultrasodm.predict.window import predict_scan_params
from ultrasodm.training.data import SplitFiles, load_split

LONG = {"encoder": "efficientnet", "flow": "blend", "tokens": "pool", "priors": True, "temporal": "inner_mamba"}


def model_and_scan(tmp_path, components=LONG, time_positions="scan", n_frames=15):
    p = write_tiny_split(tmp_path, "test", n_scans=1, n_frames=n_frames, seed=3)
    arch = {"flow_context": 3, "time_positions": time_positions}  # the context reaches before each pair
    cfg = tiny_config({"long": {"components": components, "architecture": arch}})
    spec = variant_spec(cfg, "long")
    data = load_split(SplitFiles(p["cache"], p["flow"], p["embedding"], p["group"]).for_spec(spec))
    torch.manual_seed(0)
    model = build_from_spec(spec, data.embedding_dim)
    model.set_target_stats(np.zeros(6), np.ones(6))
    with torch.no_grad():  # an untrained head predicts the mean: give it weights that carry the input
        for q in model.regressor.parameters():
            q.normal_(0, 0.5)
    return model.eval(), data


def test_whole_scan_window_equals_the_stream_with_its_state_carried(tmp_path):
    model, data = model_and_scan(tmp_path)
    scan = data.scans[0]
    with torch.no_grad():
        whole = predict_scan_params(lambda b: model(b)["params"], scan, data.has, "scan", 1, 4)
        windows = predict_scan_params(lambda b: model(b)["params"], scan, data.has, 4, 1, 4)
    streamed = stream_scan_params(model, scan, data.has)
    assert whole.shape == streamed.shape == (scan.n_frames - 1, 6)
    np.testing.assert_allclose(streamed, whole, atol=1e-5)
    # the carried state matters: 4-frame windows, whose Mamba restarts, predict otherwise
    assert np.abs(windows - whole).max() > 1e-3


def test_what_cannot_stream_is_refused(tmp_path):
    model, data = model_and_scan(tmp_path / "w", time_positions="window")  # positions count from the window
    with pytest.raises(ConfigError, match="time_positions"):
        stream_scan_params(model, data.scans[0], data.has)
    streams = {**LONG, "tokens": "patch", "streams": ["fps", "nps"]}  # cross-attention over the window
    model, data = model_and_scan(tmp_path / "s", components=streams)
    with pytest.raises(ConfigError, match="cross-attention"):
        stream_scan_params(model, data.scans[0], data.has)
    bi = {**LONG, "tokens": "patch", "temporal": "bi_mamba"}  # sees the future
    model, data = model_and_scan(tmp_path / "b", components=bi)
    with pytest.raises(ConfigError, match="not causal"):
        stream_scan_params(model, data.scans[0], data.has)
