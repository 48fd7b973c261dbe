"""The network module: same weights' names and same outputs as the network before it (reference
computed on commit 2799672 by the code in this file's ``_reference``), one temporal interface whose
causal modules' ``step`` reproduces their ``forward``, and the SSM backend picked at placement."""

import json
from pathlib import Path

import pytest
import torch

from testkit.config import tiny_config
from ultrasodm.models import build_model
from ultrasodm.models.mamba import SelectiveSSM
from ultrasodm.models.network import TEMPORAL_MODULES, build_temporal
from ultrasodm.models.temporal import TemporalModule
from ultrasodm.uncertainty.mc_dropout import mc_dropout_predict

REFERENCE = json.loads((Path(__file__).parent / "data" / "network_reference.json").read_text())["models"]
E = 5
# The reference's rows as they were configured then: "flow_mamba" had patch tokens (the ablation has
# since split the tokens off into the dual_stream row, so the row of that name now pools)
REFERENCE_COMPONENTS = {
    "flow_mamba": {"encoder": "efficientnet", "flow": "blend", "tokens": "patch", "temporal": "inner_mamba"},
}


def _reference(cfg, variant: str, token_dropout: float) -> dict:
    """What the reference file holds for one model: eval outputs, MC-dropout moments, a train-mode
    pass and the state-dict names and shapes (the script that wrote it ran exactly this; the per-pair
    flow of that network: flow_context 0)."""
    arch = {**cfg["training"]["architecture"], "dropout": 0.3, "token_dropout": token_dropout, "flow_context": 0}
    cfg = {**cfg, "training": {**cfg["training"], "architecture": arch}}
    if variant in REFERENCE_COMPONENTS:
        entry = {**cfg["variants"][variant], "components": REFERENCE_COMPONENTS[variant]}
        cfg = {**cfg, "variants": {**cfg["variants"], variant: entry}}
    torch.manual_seed(0)
    model = build_model(variant, cfg, embedding_dim=E)
    torch.nn.init.normal_(model.regressor.net[-1].weight, std=0.5)
    torch.nn.init.normal_(model.regressor.net[-1].bias, std=0.1)
    g = torch.Generator().manual_seed(1)
    B, T, h, w = 2, 5, 32, 40
    batch = {
        "frames": torch.rand(B, T, h, w, generator=g),
        "flow": torch.randn(B, T - 1, 2, h, w, generator=g),
        "embedding": torch.randn(B, T, E, generator=g),
        "group": torch.randint(-1, 3, (B, T), generator=g),
    }
    model.eval()
    with torch.no_grad():
        params = model(batch)["params"]
    mu, sigma2 = mc_dropout_predict(model, batch, 4, 3)
    model.train()
    torch.manual_seed(5)
    train = model(batch)["params"].detach()
    return {
        "params": params,
        "mu": mu,
        "sigma2": sigma2,
        "train": train,
        "state_dict": [[n, list(v.shape)] for n, v in model.state_dict().items()],
    }


@pytest.mark.parametrize("key", sorted(REFERENCE))
def test_same_weights_and_outputs_as_before_the_network_module(key):
    variant, td = key.split("/")
    ref = REFERENCE[key]
    got = _reference(tiny_config(), variant, float(td[2:]))
    if "state_dict" in ref:  # checkpoints of the earlier network load into this one
        assert got["state_dict"] == ref["state_dict"]
    for name in ("params", "mu", "sigma2", "train"):
        torch.testing.assert_close(got[name].flatten(), torch.tensor(ref[name]), atol=1e-6, rtol=1e-5)


ARCH = {"heads": 2, "mamba": {"n_layers": 2, "d_state": 4, "expand": 2}}


@pytest.mark.parametrize("kind", sorted(TEMPORAL_MODULES))
def test_one_temporal_interface(kind):
    torch.manual_seed(0)
    module = build_temporal(kind, 8, ARCH).eval()
    assert isinstance(module, TemporalModule) and module.state_name
    tokens = torch.randn(2, 6, 5, 8)  # (B, T', N, D)
    with torch.no_grad():
        y = module(tokens)
        assert y.shape == tokens.shape
        if not module.causal:
            with pytest.raises(NotImplementedError, match="not causal"):
                module.step(tokens[:, 0])
            return
        state, steps = None, []
        for t in range(tokens.shape[1]):  # the recurrent form, one pair at a time
            y_t, state = module.step(tokens[:, t], state)
            steps.append(y_t)
    torch.testing.assert_close(torch.stack(steps, 1), y, atol=1e-5, rtol=1e-4)


def test_temporal_module_sits_under_its_checkpoint_name():
    cfg = tiny_config()
    for variant, name in (("ultrasodm", "inner_mamba"), ("ultrasom", "bi_mamba"), ("dc2net", "self_attention")):
        model = build_model(variant, cfg, embedding_dim=3)
        assert model.temporal is getattr(model, name)
        assert any(k.startswith(f"{name}.") for k in model.state_dict())


def test_ssm_backend_follows_the_device_not_the_call():
    ssm = SelectiveSSM(dim=8, n_layers=1, d_state=4, expand=2)
    ssm.to("cpu")
    assert ssm.config.use_cuda is False
    x = torch.randn(1, 5, 8)
    before = dict(vars(ssm.config))
    ssm(x)
    assert vars(ssm.config) == before  # the forward pass changes nothing
