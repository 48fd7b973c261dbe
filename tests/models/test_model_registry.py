"""The variant registry: every configured variant builds from the config and trains a step;
MC-dropout switches only the dropout layers; model files load with weights_only=True."""

import pytest
import torch

from testkit.config import load_config, tiny_config
from ultrasodm.core.errors import ConfigError
from ultrasodm.models import build_model, enable_mc_dropout, load_model, model_record, variant_spec
from ultrasodm.models.registry import ConstantMotion, PoseNet

PAPER_VARIANTS = {
    "linear",
    "cnn_of",
    "dc2net",
    "ultrasom",
    "baseline",
    "flow",
    "flow_mamba",
    "ultrasodm",
    "ultrasodm_fps_only",
    "ultrasodm_nps_only",
}


def tiny_batch(B=2, T=4, h=32, w=40, E=3, seed=0, flow_channels=2):
    g = torch.Generator().manual_seed(seed)
    return {
        "frames": torch.rand(B, T, h, w, generator=g),
        # a pair's flow (2 channels) [and its context: 4 with flow_context > 0]
        "flow": torch.randn(B, T - 1, flow_channels, h, w, generator=g),
        "embedding": torch.randn(B, T, E, generator=g),
        "group": torch.tensor([[0, 0, 1, 1], [-1, 0, 0, 2]])[:B, :T],
    }


@pytest.fixture(scope="module")
def cfg():
    return tiny_config()


def test_default_config_has_every_paper_row(cfg):
    assert PAPER_VARIANTS <= set(cfg["variants"])


@pytest.mark.parametrize("variant", sorted(PAPER_VARIANTS))
def test_variant_builds_and_trains_one_step(cfg, variant):
    torch.manual_seed(0)
    model = build_model(variant, cfg, embedding_dim=3)
    batch = tiny_batch(flow_channels=getattr(model, "flow_channels", 2))
    out = model(batch)
    assert out["params"].shape == (2, 3, 6) and torch.isfinite(out["params"]).all()
    if isinstance(model, ConstantMotion):
        assert not list(model.parameters())
        return
    # an untrained network predicts the target mean (zero-initialised last layer) ...
    model.set_target_stats([0.01, 0, 0, 0.5, 0, 0.2], [1] * 6)
    assert torch.allclose(model(batch)["params"], torch.tensor([0.01, 0, 0, 0.5, 0, 0.2]).expand(2, 3, 6))
    # ... and gradients reach the encoder through every block after one step of the head
    opt = torch.optim.SGD(model.parameters(), lr=0.1)
    for _ in range(2):
        loss = (model(batch)["params"] - 1.0).square().mean()
        opt.zero_grad()
        loss.backward()
        opt.step()
    grads = [p.grad for p in model.encoder.parameters() if p.grad is not None]
    assert grads and sum(float(g.abs().sum()) for g in grads) > 0
    assert not torch.allclose(model(batch)["params"], torch.tensor([0.01, 0, 0, 0.5, 0, 0.2]).expand(2, 3, 6))


def test_components_of_the_full_model(cfg):
    m = build_model("ultrasodm", cfg, embedding_dim=3)
    names = {n.split(".")[0] for n, _ in m.named_modules() if n}
    assert {
        "encoder",
        "flow_encoder",
        "blend",
        "embed",
        "prior",
        "inner_mamba",
        "dual_mamba",
        "cross_attention",
        "regressor",
    } <= names
    fps = build_model("ultrasodm_fps_only", cfg, embedding_dim=3)
    assert fps.dual_mamba.streams == ("fps",) and fps.dual_mamba.mamba_nps is None


def test_output_depends_on_flow_only_for_flow_variants(cfg):
    batch = tiny_batch()
    other = dict(batch, flow=batch["flow"] + 3.0)
    for variant, uses_flow in (("baseline", False), ("flow", True), ("cnn_of", True)):
        torch.manual_seed(0)
        m = build_model(variant, cfg, embedding_dim=3).eval()
        with torch.no_grad():
            for p in m.regressor.net[-1].parameters():
                p.normal_()  # leave the zero start so the output depends on the input
            changed = not torch.allclose(m(batch)["params"], m(other)["params"])
        assert changed == uses_flow, variant


def test_mc_dropout_turns_on_only_dropout(cfg):
    torch.manual_seed(0)
    m = build_model("ultrasodm", cfg, embedding_dim=3)
    with torch.no_grad():
        m.regressor.net[-1].weight.normal_()
    enable_mc_dropout(m)
    for mod in m.modules():
        assert mod.training == isinstance(mod, torch.nn.Dropout)
    batch = tiny_batch()
    with torch.no_grad():
        assert not torch.allclose(m(batch)["params"], m(batch)["params"])  # stochastic passes
        m.eval()
        assert torch.equal(m(batch)["params"], m(batch)["params"])


def test_variant_spec_merges_and_checks():
    cfg = load_config(
        {
            "variants": {
                "wide": {
                    "components": {"tokens": "patch", "temporal": "inner_mamba"},
                    "architecture": {"dim": 48, "mamba": {"d_state": 4}},
                    "loss": {"corr": 0.0},
                }
            }
        }
    )
    spec = variant_spec(cfg, "wide")
    assert spec["architecture"]["dim"] == 48 and spec["architecture"]["mamba"]["d_state"] == 4
    assert spec["architecture"]["mamba"]["n_layers"] == cfg["training"]["architecture"]["mamba"]["n_layers"]
    assert spec["loss"]["corr"] == 0.0 and spec["loss"]["point"] == cfg["training"]["loss"]["point"]
    bad = load_config({"variants": {"x": {"architecture": {"width": 3}}}})
    with pytest.raises(ConfigError, match="variants.x.architecture.width"):
        variant_spec(bad, "x")
    no_patch = load_config({"variants": {"y": {"components": {"streams": ["fps"]}}}})
    with pytest.raises(ConfigError, match="tokens: patch"):
        variant_spec(no_patch, "y")
    with pytest.raises(ConfigError, match="no such variant"):
        variant_spec(cfg, "nope")


def test_model_file_round_trip_with_weights_only(tmp_path, cfg):
    torch.manual_seed(0)
    spec = variant_spec(cfg, "ultrasodm_nps_only")
    m = build_model("ultrasodm_nps_only", cfg, embedding_dim=3)
    m.set_target_stats([0.1] * 6, [2.0] * 6)
    with torch.no_grad():
        m.regressor.net[-1].weight.normal_()
    torch.save(model_record(m, spec, 3), tmp_path / "model.pt")
    loaded, record = load_model(tmp_path / "model.pt")
    assert isinstance(loaded, PoseNet) and record["variant"] == "ultrasodm_nps_only"
    m.eval()
    batch = tiny_batch()
    with torch.no_grad():
        assert torch.allclose(loaded(batch)["params"], m(batch)["params"])


def test_gradient_checkpointing_gives_the_same_gradients(cfg):
    torch.manual_seed(0)
    m = build_model("flow", cfg)
    batch = tiny_batch()
    with torch.no_grad():
        m.regressor.net[-1].weight.normal_()
    m.eval()  # BatchNorm statistics would otherwise be updated twice by the recomputation
    grads = []
    for flag in (False, True):
        m.zero_grad()
        m.gradient_checkpointing = flag
        m.training = True  # only the flag of the top module: checkpointing is active in training
        m(batch)["params"].sum().backward()
        grads.append([p.grad.clone() for p in m.encoder.parameters()])
    assert all(torch.allclose(a, b, atol=1e-6) for a, b in zip(*grads))


def test_heteroscedastic_option_adds_a_variance_head_and_leaves_the_paper_variants_alone():
    base = {"components": {"encoder": "cnn", "tokens": "pool"}}
    cfg = tiny_config(variants={"plain": base, "het": {**base, "heteroscedastic": True}})
    plain, het = variant_spec(cfg, "plain"), variant_spec(cfg, "het")
    assert "heteroscedastic" not in plain and "nll" not in plain["loss"]  # the paper's spec is as it was
    assert het["heteroscedastic"] and het["loss"]["nll"] == cfg["uncertainty"]["heteroscedastic"]["nll_weight"]
    batch = {"frames": torch.rand(2, 3, 16, 24)}
    m_plain, m_het = build_model("plain", cfg), build_model("het", cfg)
    assert "log_var" not in m_plain(batch) and m_het(batch)["log_var"].shape == (2, 2, 6)
    # an untrained head predicts the training-set variance of every DoF (log s_z^2 = 0)
    assert torch.equal(m_het(batch)["log_var"], torch.zeros(2, 2, 6))
    assert set(m_plain.state_dict()) == set(m_het.state_dict())  # same layers, a wider last one
