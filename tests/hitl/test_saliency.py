"""Saliency: integrated gradients are complete and go through dual_mamba; the uncertainty heatmap
is the gradient of sigma^2 under fixed dropout masks (checked by finite differences)."""

import numpy as np
import pytest
import torch

from testkit.hitl import TinyPoseNet
from ultrasodm.hitl.saliency import integrated_gradients, pose_saliency, smooth_map, uncertainty_heatmap
from ultrasodm.uncertainty.mc_dropout import mc_dropout_samples, predictive_moments


def _setup(dtype=torch.float32):
    torch.manual_seed(0)
    model = TinyPoseNet(p_drop=0.3).to(dtype)
    g = torch.Generator().manual_seed(1)
    return model, {"frames": torch.rand(1, 4, 12, 16, generator=g).to(dtype)}


def test_integrated_gradients_are_complete_and_leave_the_model_alone():
    model, batch = _setup(torch.float64)
    ig = integrated_gradients(model, batch, t=2, steps=256)
    with torch.no_grad():
        model.eval()
        at_input = model(batch)["params"][0, 1].norm()
        at_zero = model({"frames": torch.zeros_like(batch["frames"])})["params"][0, 1].norm()
    assert ig["attribution"].sum() == pytest.approx(float(at_input - at_zero), rel=0.02)
    # The GRU is causal: frame 3 cannot influence the pose of pair 1 -> 2.
    assert np.abs(ig["attribution"][3]).max() == 0.0
    assert ig["temporal"].shape == (4,) and ig["temporal"][3] == 0.0  # per input step of the GRU
    assert all(p.grad is None for p in model.parameters())
    sal = pose_saliency(model, batch, t=2, steps=4)["saliency"]
    assert sal.shape == (12, 16) and (sal >= 0).all() and sal.max() > 0


def test_heatmap_is_the_gradient_of_sigma2_under_fixed_masks():
    model, batch = _setup(torch.float64)
    heat = uncertainty_heatmap(model, batch, t=2, k=8, seed=5)
    again = uncertainty_heatmap(model, batch, t=2, k=8, seed=5)
    np.testing.assert_array_equal(heat["heatmap"], again["heatmap"])

    def sigma2(frames):
        s = mc_dropout_samples(model, {"frames": frames}, k=8, seed=5)
        return float(predictive_moments(s)[1][0, 1])

    assert heat["sigma2"] == pytest.approx(sigma2(batch["frames"]))
    y, x = np.unravel_index(np.argmax(heat["heatmap"][2]), (12, 16))
    eps = 1e-6
    plus, minus = batch["frames"].clone(), batch["frames"].clone()
    plus[0, 2, y, x] += eps
    minus[0, 2, y, x] -= eps
    fd = (sigma2(plus) - sigma2(minus)) / (2 * eps)
    value = float(batch["frames"][0, 2, y, x])
    assert heat["heatmap"][y, x] == pytest.approx(abs(fd * value), rel=1e-4)


def test_bad_requests_are_refused_and_maps_scale_for_display():
    model, batch = _setup()
    with pytest.raises(ValueError):
        pose_saliency(model, batch, t=0)
    with pytest.raises(ValueError, match="dual_mamba"):
        pose_saliency(torch.nn.Sequential(), batch, t=1)
    m = smooth_map(np.arange(20.0).reshape(4, 5))
    assert m.max() == pytest.approx(1.0) and m.min() >= 0
