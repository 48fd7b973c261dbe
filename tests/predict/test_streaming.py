"""Streaming inference matches the window predictor: immediate outputs against the network run on
the trailing window, final outputs against the sliding-window predictor with stride 1, with and
without MC-dropout; tiny real networks of the default variants (a few seconds)."""

import numpy as np
import pytest
import torch

from testkit.config import tiny_config
from ultrasodm.core.errors import DataError
from ultrasodm.core.geometry import chain_local, params_to_matrix
from ultrasodm.models import build_model
from ultrasodm.models.variants import needs_flow, needs_priors, variant_spec
from ultrasodm.predict.streaming import ENGINES, StreamingPredictor, stream_scan
from ultrasodm.predict.window import average_over_windows, iter_window_batches, predict_scan_params
from ultrasodm.training.data import Scan
from ultrasodm.uncertainty.gate import Thresholds, gate_levels
from ultrasodm.uncertainty.mc_dropout import mc_dropout_predict

E = 5  # contrastive embedding size
ATOL = 1e-5


@pytest.fixture(scope="module")
def cfg():
    return tiny_config()


def make_model(
    cfg, variant: str, seed: int = 0, dropout: float = 0.3, token_dropout: float = 0.0, flow_context: int = 0
):
    torch.manual_seed(seed)
    arch = {
        **cfg["training"]["architecture"],
        "dropout": dropout,
        "token_dropout": token_dropout,
        "flow_context": flow_context,
    }
    cfg = {**cfg, "training": {**cfg["training"], "architecture": arch}}
    model = build_model(variant, cfg, embedding_dim=E)
    # The regressor's last layer starts at zero (every input -> the mean motion): give it weights so
    # that the outputs depend on the inputs and a wrong cache would show.
    torch.nn.init.normal_(model.regressor.net[-1].weight, std=0.5)
    torch.nn.init.normal_(model.regressor.net[-1].bias, std=0.1)
    model.set_target_stats([0.01, -0.02, 0.0, 0.5, 0.1, -0.2], [0.02, 0.02, 0.03, 0.4, 0.3, 0.2])
    return model.eval()


def make_scan(n_frames: int = 11, size=(32, 40), seed: int = 1) -> Scan:
    rng = np.random.default_rng(seed)
    h, w = size
    texture = rng.random((h + 2 * n_frames, w + 2 * n_frames))
    frames = np.stack([(255 * texture[i : i + h, 2 * i : 2 * i + w]).astype(np.uint8) for i in range(n_frames)])
    arrays = {
        "frames": frames,
        "flow": rng.normal(0, 1.5, (n_frames - 1, 2, h, w)).astype(np.float16),
        "embedding": rng.standard_normal((n_frames, E)).astype(np.float32),
        "group": rng.integers(-1, 3, n_frames).astype(np.int64),
        "local": np.broadcast_to(np.eye(4, dtype=np.float32), (n_frames - 1, 4, 4)),
        "local_params": np.zeros((n_frames - 1, 6), dtype=np.float32),
    }
    return Scan("sub000__LH_Par_L_DtP", n_frames, arrays)


def has_of(cfg, variant):
    spec = variant_spec(cfg, variant)
    return {"flow": needs_flow(spec), "embedding": needs_priors(spec), "group": needs_priors(spec)}


def window_batch(scan, start, stop, has):
    from ultrasodm.training.data import scan_window

    item = scan_window(scan, start, stop - start, has)
    return {k: v[None] for k, v in item.items()}


def stream_against_window(model, scan, T, has, engine):
    """Stream ``scan`` and check it against the window predictor: each immediate output against the
    network on the trailing window (growing while the first T frames arrive), the final outputs
    against the sliding-window predictor (stride 1, windows averaged per pair). Returns (streamed,
    offline final parameters)."""
    streamed = stream_scan(StreamingPredictor(model, window=T, engine=engine), scan.arrays)
    with torch.no_grad():
        for t in range(1, scan.n_frames):
            batch = window_batch(scan, max(0, t - T + 1), t + 1, has)
            expected = model(batch)["params"][0, -1].numpy()
            np.testing.assert_allclose(streamed.immediate_params[t - 1], expected, atol=ATOL, rtol=1e-4)
        offline = predict_scan_params(lambda b: model(b)["params"], scan, has, T, stride=1, batch_size=4)
    np.testing.assert_allclose(streamed.final_params, offline, atol=ATOL, rtol=1e-4)
    return streamed, offline


@pytest.mark.parametrize("engine", ENGINES)
@pytest.mark.parametrize("variant", ["ultrasodm", "ultrasodm_nps_only", "ultrasom", "flow_mamba", "dc2net", "cnn_of"])
def test_deterministic_stream_equals_window_predictor(cfg, variant, engine):
    model, scan, T = make_model(cfg, variant), make_scan(), 5
    streamed, _ = stream_against_window(model, scan, T, has_of(cfg, variant), engine)
    assert streamed.final_sigma2 is None
    # the causal trajectory is the chain of the immediate estimates
    np.testing.assert_allclose(
        streamed.causal_global, chain_local(params_to_matrix(streamed.immediate_params)), atol=1e-9
    )
    # a cache that ignored the new frame would give the same output for every pair
    assert np.ptp(streamed.final_params[:, 3]) > 1e-3


@pytest.mark.parametrize("engine", ENGINES)
@pytest.mark.parametrize("variant", ["dual_stream", "cnn_of"])  # the flow stream (blend) and flow as input
def test_stream_with_flow_context_equals_window_predictor(cfg, variant, engine):
    """The flow context reaches back before the window (4 pairs, windows of 3 frames): the streaming
    predictor's running context must be the loader's, frame by frame."""
    model, scan, T = make_model(cfg, variant, flow_context=4), make_scan(), 3
    assert model.flow_channels == 4
    has = {**has_of(cfg, variant), "flow_context": 4}
    _, offline = stream_against_window(model, scan, T, has, engine)
    with torch.no_grad():
        without = predict_scan_params(
            lambda b: model(b)["params"], scan, {**has, "flow_context": 1}, T, stride=1, batch_size=4
        )
    assert np.abs(offline - without).max() > 1e-3  # the context channels change the output


@pytest.mark.parametrize("engine", ENGINES)
@pytest.mark.parametrize("token_dropout", [0.0, 0.3])  # dropout in the regressor only / also on the tokens
def test_mc_dropout_stream_equals_window_predictor_samples(cfg, token_dropout, engine):
    model, scan, T, K, seed = make_model(cfg, "ultrasodm", token_dropout=token_dropout), make_scan(), 5, 6, 3
    has = has_of(cfg, "ultrasodm")
    thresholds = Thresholds(tau1=1e-4, tau2=1e-3)
    predictor = StreamingPredictor(model, window=T, k=K, seed=seed, thresholds=thresholds, engine=engine)
    streamed = stream_scan(predictor, scan.arrays)

    # immediate: mc_dropout_predict on the trailing window, same seed
    for t in (1, 3, T, scan.n_frames - 1):
        batch = window_batch(scan, max(0, t - T + 1), t + 1, has)
        mu, sigma2 = mc_dropout_predict(model, batch, K, seed)
        np.testing.assert_allclose(streamed.immediate_params[t - 1], mu[0, -1].numpy(), atol=ATOL, rtol=1e-4)
        np.testing.assert_allclose(streamed.immediate_sigma2[t - 1], float(sigma2[0, -1]), atol=1e-8, rtol=1e-4)

    # final: what predict.scan.ScanPredictor computes with stride 1 and batch size 1
    starts, values = [], []
    for s, batch in iter_window_batches(scan, has, T, 1, batch_size=1):
        batch = {k: v for k, v in batch.items() if k not in ("local", "local_params")}
        mu, sigma2 = mc_dropout_predict(model, batch, K, seed)
        values.append(torch.cat([mu, sigma2.unsqueeze(-1)], dim=-1).numpy())
        starts += s
    merged = average_over_windows(scan.n_frames - 1, starts, np.concatenate(values))
    np.testing.assert_allclose(streamed.final_params, merged[:, :6], atol=ATOL, rtol=1e-4)
    np.testing.assert_allclose(streamed.final_sigma2, merged[:, 6], atol=1e-8, rtol=1e-4)
    assert streamed.final_sigma2.min() > 0  # dropout is really sampled
    np.testing.assert_array_equal(streamed.final_level, gate_levels(streamed.final_sigma2, 1e-4, 1e-3))


def test_scan_shorter_than_the_window_is_one_window(cfg):
    model, scan = make_model(cfg, "ultrasodm"), make_scan(n_frames=4)
    has = has_of(cfg, "ultrasodm")
    streamed = stream_scan(StreamingPredictor(model, window=7), scan.arrays)
    with torch.no_grad():
        offline = predict_scan_params(lambda b: model(b)["params"], scan, has, 7, stride=1, batch_size=4)
    np.testing.assert_allclose(streamed.final_params, offline, atol=ATOL, rtol=1e-4)


def test_pairs_become_final_after_the_window_that_starts_at_them(cfg):
    model, scan, T = make_model(cfg, "flow_mamba"), make_scan(n_frames=9), 4
    predictor = StreamingPredictor(model, window=T)
    finals = {}
    for t in range(scan.n_frames):
        res = predictor.push(scan.arrays["frames"][t], flow=scan.arrays["flow"][t - 1] if t else None)
        if res is None:
            assert t == 0
            continue
        assert res.immediate.pair == t - 1
        for r in res.final:
            finals[r.pair] = t
    # pair p is final when the window of frames p..p+T-1 has arrived
    assert finals == {p: p + T - 1 for p in range(scan.n_frames - T + 1)}
    assert [r.pair for r in predictor.finish()] == list(range(scan.n_frames - T + 1, scan.n_frames - 1))


def test_bad_inputs_are_refused(cfg):
    model, scan = make_model(cfg, "ultrasodm"), make_scan(n_frames=3)
    predictor = StreamingPredictor(model, window=5)
    a = scan.arrays
    predictor.push(a["frames"][0], embedding=a["embedding"][0], group=a["group"][0])
    with pytest.raises(DataError, match="frame 1: this variant needs the optical flow"):
        predictor.push(a["frames"][1], embedding=a["embedding"][1], group=a["group"][1])
    with pytest.raises(DataError, match="frame 1: shape"):
        predictor.push(a["frames"][1][:-1], flow=a["flow"][0], embedding=a["embedding"][1], group=a["group"][1])
    with pytest.raises(ValueError, match="gate levels need MC-dropout"):
        StreamingPredictor(model, window=5, thresholds=Thresholds(0.1, 0.2))


def test_dropout_outside_the_regressor_is_refused_for_mc(cfg):
    model = make_model(cfg, "flow_mamba")
    model.embed.linear = torch.nn.Sequential(torch.nn.Dropout(0.2), model.embed.linear)
    with pytest.raises(ValueError, match="every nn.Dropout in the model's token dropout or regressor"):
        StreamingPredictor(model, window=5, k=4)
    StreamingPredictor(model, window=5, k=0)  # deterministic streaming is still fine (eval mode)


def test_streaming_leaves_the_callers_rng_alone(cfg):
    model, scan = make_model(cfg, "flow_mamba"), make_scan(n_frames=5)
    torch.manual_seed(5)
    expected = torch.rand(3)
    torch.manual_seed(5)
    stream_scan(StreamingPredictor(model, window=3, k=4, seed=9), scan.arrays)
    assert torch.equal(torch.rand(3), expected)
