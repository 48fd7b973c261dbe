"""The paper-scale GPU profile (config/tusrec2024.yaml: CUDA when present, bfloat16, gradient
checkpointing, dynamic batching) builds on CPU, and the CUDA check script
runs (a CPU smoke run of the same code). About 15-25 s: EfficientNet-B1 at 240 x 320 px."""

import json

import pytest
import torch

from ultrasodm.bench.cuda_check import main, random_batch
from ultrasodm.core.config import REPO, load_config
from ultrasodm.core.utils import resolve_device
from ultrasodm.models import build_model
from ultrasodm.training.trainer import windows_per_step

PAPER = REPO / "config" / "tusrec2024.yaml"


@pytest.fixture(scope="module")
def paper_cfg():
    return load_config(PAPER)  # validated against the schema, defaults filled


def test_paper_profile_uses_cuda_when_present_with_amp_and_checkpointing(paper_cfg):
    assert paper_cfg["device"] == "auto"
    assert resolve_device(paper_cfg["device"]).type == ("cuda" if torch.cuda.is_available() else "cpu")
    tc = paper_cfg["training"]
    assert tc["mixed_precision"] and tc["gradient_checkpointing"]
    # dynamic batching: about the same number of frames per step over the 3 -> 7 curriculum
    short, long = windows_per_step(tc, tc["curriculum"]["start"]), windows_per_step(tc, tc["curriculum"]["end"])
    assert short > long and abs(short * 3 - long * 7) < 7
    assert tc["architecture"]["efficientnet"]["width_mult"] == 1.0  # EfficientNet-B1
    assert tc["architecture"]["efficientnet"]["depth_mult"] == 1.1
    assert "ultrasodm" in paper_cfg["variants"]


def test_full_model_at_paper_size_runs_on_cpu_and_checkpointing_keeps_gradients(paper_cfg):
    torch.manual_seed(0)
    model = build_model("ultrasodm", paper_cfg, embedding_dim=paper_cfg["contrastive"]["embedding_dim"])
    size = paper_cfg["preprocess"]["image_size"]
    batch = random_batch(
        1, 2, size, paper_cfg["contrastive"]["embedding_dim"], "cpu", flow_channels=model.flow_channels
    )
    model.eval()
    with torch.no_grad():
        out = model(batch)["params"]
    assert out.shape == (1, 1, 6) and torch.isfinite(out).all()

    # the encoder recomputed in backward (gradient checkpointing) gives the same gradients
    torch.nn.init.normal_(model.regressor.net[-1].weight, std=0.1)  # zero-initialised: no gradient upstream
    model.train()
    for m in model.modules():  # no dropout / stochastic depth: the two passes must see the same net
        if isinstance(m, torch.nn.Dropout) or type(m).__name__ == "StochasticDepth":
            m.eval()
    grads = []
    for checkpointing in (False, True):
        model.gradient_checkpointing = checkpointing
        model.zero_grad()
        model(batch)["params"].sum().backward()
        grads.append(model.encoder.features[0][0].weight.grad.clone())
    assert grads[0].abs().sum() > 0
    torch.testing.assert_close(grads[1], grads[0], rtol=1e-4, atol=1e-6)


def test_cuda_check_script_smoke_on_cpu(tmp_path):
    out = tmp_path / "cuda_check.json"
    rc = main(
        [
            "--device",
            "cpu",
            "--configfile",
            str(REPO / "config" / "config.yaml"),
            "--steps",
            "2",
            "--batch-size",
            "2",
            "--window",
            "3",
            "--stream-frames",
            "6",
            "--k",
            "3",
            "--threads",
            "1",
            "--out",
            str(out),
        ]
    )
    assert rc == 0
    result = json.loads(out.read_text())
    assert result["device"] == "cpu" and result["selective_scan_backend"] == "mambapy"
    (train,) = result["training"]  # on CPU checkpointing is off, so one run
    assert train["steps"] == 2 and train["losses_finite"] and train["mixed_precision"] is False
    assert train["losses"][1] != train["losses"][0]  # the optimiser stepped
    stream = result["streaming"]
    assert stream["max_abs_difference_stream_vs_window"] < 1e-4
    assert stream["stream"]["frames"] >= 1 and stream["stream"]["fps"] > 0


def test_cuda_check_refuses_an_unknown_variant(tmp_path, capsys):
    rc = main(
        [
            "--device",
            "cpu",
            "--configfile",
            str(REPO / "config" / "config.yaml"),
            "--variant",
            "nope",
            "--out",
            str(tmp_path / "x.json"),
        ]
    )
    assert rc == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert err[-1].startswith("cuda_check: variants.nope") and not (tmp_path / "x.json").exists()
