"""MC-dropout: the paper's moments, determinism under a seed, only dropout stochastic."""

import numpy as np
import pytest
import torch

from testkit.hitl import TinyPoseNet, ultrasodm_model
from ultrasodm.uncertainty.mc_dropout import (
    mc_dropout_mode,
    mc_dropout_samples,
    predictive_moments,
    scan_sigma2,
    stochastic_part,
)


def _batch(B=2, T=4, seed=0):
    g = torch.Generator().manual_seed(seed)
    return {"frames": torch.rand(B, T, 16, 20, generator=g)}


def _model():
    torch.manual_seed(0)
    return TinyPoseNet()


def test_predictive_moments_match_the_paper_formula():
    samples = torch.tensor([[[1.0, 0, 0, 0, 0, 0]], [[3.0, 0, 0, 0, 0, 4.0]]])  # (K=2, 1, 6)
    mu, sigma2 = predictive_moments(samples)
    assert mu.tolist() == [[2.0, 0, 0, 0, 0, 2.0]]
    # deviations (-1,...,-2) and (1,...,2): squared norms 5 and 5, mean over K (not K-1) = 5
    assert sigma2.tolist() == [5.0]


def test_same_seed_same_samples_other_seed_differs_and_rng_untouched():
    model, batch = _model(), _batch()
    before = torch.get_rng_state()
    a = mc_dropout_samples(model, batch, k=6, seed=3)
    assert torch.equal(torch.get_rng_state(), before)
    b = mc_dropout_samples(model, batch, k=6, seed=3)
    c = mc_dropout_samples(model, batch, k=6, seed=4)
    assert a.shape == (6, 2, 3, 6)
    assert torch.equal(a, b)
    assert not torch.allclose(a, c)
    _, sigma2 = predictive_moments(a)
    assert (sigma2 > 0).all()  # dropout is active: the passes differ


def test_only_dropout_is_stochastic_and_modes_are_restored():
    model, batch = _model(), _batch()
    model.eval()
    ref = model(batch)["params"].detach()
    model.dropout.p = 0.0  # without dropout the K passes must all equal the eval-mode output
    s = mc_dropout_samples(model, batch, k=3, seed=0)
    torch.testing.assert_close(s, ref.expand(3, *ref.shape))
    assert not any(m.training for m in model.modules())
    model.train()
    with mc_dropout_mode(model):
        assert {type(m) for m in model.modules() if m.training} == {torch.nn.Dropout}
    assert all(m.training for m in model.modules())


def test_chunked_passes_have_the_same_shape_and_distribution():
    model, batch = _model(), _batch(B=1, T=3)
    full = mc_dropout_samples(model, batch, k=200, seed=0)
    chunked = mc_dropout_samples(model, batch, k=200, seed=0, passes_per_call=7)
    assert full.shape == chunked.shape == (200, 1, 2, 6)
    torch.testing.assert_close(full.mean(0), chunked.mean(0), atol=0.02, rtol=0.1)


def test_scan_sigma2_puts_zero_at_the_reference_frame():
    assert scan_sigma2(np.array([0.5, 0.25])).tolist() == [0.0, 0.5, 0.25]


def _ultrasodm_batch(B=2, T=4, E=8, seed=0):
    g = torch.Generator().manual_seed(seed)
    return {
        "frames": torch.rand(B, T, 64, 80, generator=g),
        "flow": torch.randn(B, T - 1, 2, 64, 80, generator=g),  # a pair's flow (no flow context)
        "embedding": torch.randn(B, T, E, generator=g),
        "group": torch.randint(-1, 3, (B, T), generator=g),
    }


@pytest.mark.parametrize("token_dropout, part", [(0.0, "head"), (0.3, "tokens")])
def test_shared_trunk_gives_the_samples_of_whole_passes(token_dropout, part):
    """Running the deterministic part once and repeating only what follows it draws the same masks
    in the same order as K whole forward passes: the same samples, at a fraction of the cost."""
    model, batch = ultrasodm_model(token_dropout=token_dropout), _ultrasodm_batch()
    assert stochastic_part(model) == part
    shared = mc_dropout_samples(model, batch, k=5, seed=2, passes_per_call=3)
    whole = mc_dropout_samples(model, batch, k=5, seed=2, passes_per_call=3, share_trunk=False)
    torch.testing.assert_close(shared, whole, atol=1e-6, rtol=1e-5)
    assert predictive_moments(shared)[1].min() > 0


def test_token_dropout_makes_the_temporal_module_stochastic():
    batch = _ultrasodm_batch()
    head_only = predictive_moments(mc_dropout_samples(ultrasodm_model(), batch, k=8, seed=0))[1]
    with_tokens = predictive_moments(mc_dropout_samples(ultrasodm_model(token_dropout=0.3), batch, k=8, seed=0))[1]
    assert with_tokens.mean() > head_only.mean()  # the same weights, more sources of variation
    assert stochastic_part(TinyPoseNet()) is None  # dropout outside the known parts: whole passes
