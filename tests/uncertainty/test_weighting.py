"""Uncertainty-weighted training: weights fall with sigma^2, are detached, keep the loss scale."""

import torch

from testkit.hitl import TinyPoseNet
from ultrasodm.uncertainty.weighting import uncertainty_weights, weighted_frame_mean, weights_from_sigma2


def test_weights_decrease_with_sigma2_and_average_one():
    s = torch.tensor([[0.0, 1.0], [2.0, 4.0]], requires_grad=True)
    w = weights_from_sigma2(s, s0=1.0)
    raw = 1 / (1 + s.detach())
    torch.testing.assert_close(w, raw / raw.mean())
    assert not w.requires_grad
    assert torch.isclose(w.mean(), torch.tensor(1.0))
    wm = weights_from_sigma2(s)  # s0 = batch median (1.5)
    torch.testing.assert_close(wm, (1 / (1 + s.detach() / 1.5)) / (1 / (1 + s.detach() / 1.5)).mean())


def test_weighted_mean_and_model_weights():
    loss = torch.tensor([[1.0, 3.0]])
    assert weighted_frame_mean(loss, torch.tensor([[3.0, 1.0]])).item() == 1.5
    assert weighted_frame_mean(loss, None).item() == 2.0
    torch.manual_seed(0)
    model = TinyPoseNet()
    batch = {"frames": torch.rand(2, 4, 16, 20)}
    w1 = uncertainty_weights(model, batch, passes=4, seed=1)
    w2 = uncertainty_weights(model, batch, passes=4, seed=1)
    assert w1.shape == (2, 3) and torch.equal(w1, w2)
    assert torch.isclose(w1.mean(), torch.tensor(1.0))
    assert model.training  # the training mode survives the extra passes
