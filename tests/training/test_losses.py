"""The loss terms against hand-computed answers: zero at a perfect prediction, right units."""

import math

import numpy as np
import pytest
import torch

from ultrasodm.core.geometry import params_to_matrix_torch
from ultrasodm.training.losses import (
    PoseLoss,
    correlation_loss,
    lever_arm_mm,
    loss_points_mm,
    mse_loss,
    point_loss,
    ranking_loss,
    velocity_loss,
)

S = np.diag([0.5, 0.25, 1.0, 1.0])
SIZE = (40, 60)  # H, W -> 30 x 10 mm


def random_params(B=3, T=5, seed=0):
    g = torch.Generator().manual_seed(seed)
    p = torch.randn(B, T, 6, generator=g)
    p[..., :3] *= 0.02
    return p


def test_points_and_lever_arm():
    pts = loss_points_mm(S, SIZE)
    assert pts.shape == (4, 5)
    assert np.allclose(pts[:2, 3], [30.0, 10.0]) and np.allclose(pts[:2, 4], [15.25, 5.125])
    assert lever_arm_mm(S, SIZE) == pytest.approx(math.sqrt((30**2 + 10**2) / 12))


def test_every_term_is_zero_at_a_perfect_prediction():
    p = random_params()
    loss = PoseLoss(
        {"point": 1, "velocity": 1, "corr": 1, "mse": 1, "ranking": 1}, loss_points_mm(S, SIZE), lever_arm_mm(S, SIZE)
    )
    batch = {"local_params": p, "local": params_to_matrix_torch(p)}
    terms = loss({"params": p.clone(), "features": p.clone()}, batch, scale=p.reshape(-1, 6).std(0))
    for name in ("point", "velocity", "mse"):
        assert float(terms[name]) == pytest.approx(0.0, abs=1e-6), name
    assert float(terms["corr"]) == pytest.approx(0.0, abs=1e-5)  # eps of the correlation


def test_translation_error_in_mm():
    true = torch.zeros(1, 4, 6)
    pred = true.clone()
    pred[..., 3] = 1.0  # every pair 1 mm off in x
    pts = torch.as_tensor(loss_points_mm(S, SIZE), dtype=torch.float32)
    # chained: frame m of the window is m mm off at every point -> mean of m^2 over m = 1..4
    assert float(point_loss(params_to_matrix_torch(pred), params_to_matrix_torch(true), pts)) == pytest.approx(7.5)
    assert float(mse_loss(pred, true, lever_arm=10.0)) == pytest.approx(1.0 / 6)
    assert float(velocity_loss(pred, true, lever_arm=10.0)) == pytest.approx(0.0, abs=1e-5)  # constant offset


def test_rotation_error_is_lever_armed():
    true = torch.zeros(1, 2, 6)
    pred = true.clone()
    pred[..., 0] = 0.01  # 0.01 rad about z
    assert float(mse_loss(pred, true, lever_arm=50.0)) == pytest.approx((0.5**2) / 6)
    pred2 = true.clone()
    pred2[0, 1, 0] = 0.01  # a change between consecutive pairs: velocity error 0.01 rad * 50 mm
    assert float(velocity_loss(pred2, true, lever_arm=50.0)) == pytest.approx(0.5, rel=1e-4)


def test_point_loss_weights_select_pairs():
    true = torch.zeros(1, 2, 6)
    pred = true.clone()
    pred[0, 1, 5] = 2.0  # only the last pair is wrong: frame 2 is 2 mm off in z, frame 1 exact
    pts = torch.as_tensor(loss_points_mm(S, SIZE), dtype=torch.float32)
    M_p, M_t = params_to_matrix_torch(pred), params_to_matrix_torch(true)
    assert float(point_loss(M_p, M_t, pts)) == pytest.approx(2.0)  # (0 + 4) / 2
    assert float(point_loss(M_p, M_t, pts, weights=torch.tensor([[1.0, 0.0]]))) == pytest.approx(0.0)


def test_correlation_loss_answers():
    true = random_params(seed=1)
    scale = true.reshape(-1, 6).std(0)
    assert float(correlation_loss(2.0 * true + 0.3, true, scale)) == pytest.approx(0.0, abs=1e-5)
    assert float(correlation_loss(-true, true, scale)) == pytest.approx(2.0, abs=1e-4)
    const = torch.zeros_like(true)
    const[..., 1] = 1.0  # parameter 1 never varies: undefined, left out
    assert float(correlation_loss(true, const)) == 0.0
    pred = true.clone().requires_grad_(True)
    correlation_loss(pred, torch.zeros_like(true)).backward()
    assert torch.isfinite(pred.grad).all()


def test_ranking_loss_orders_features_by_motion():
    motion = torch.tensor([[[0.0] * 6, [1.0] * 6, [3.0] * 6]])  # (1, 3, 6)
    # features are unit-normalised: 2-D directions whose angles keep the order of the motions
    good = torch.tensor([[[1.0, 0.0], [0.8, 0.6], [0.0, 1.0]]])
    assert float(ranking_loss(good, motion, torch.ones(6), margin=0.0)) == pytest.approx(0.0)
    assert float(ranking_loss(good.flip(1)[:, [1, 2, 0]], motion, torch.ones(6), margin=0.0)) > 0.0
    assert float(ranking_loss(good, motion, torch.ones(6), margin=5.0)) > 0.0  # the margin is enforced


def test_gaussian_nll_teaches_the_variance_not_the_mean():
    from ultrasodm.training.losses import gaussian_nll

    true = torch.zeros(1, 2, 6)
    pred = torch.full((1, 2, 6), 2.0, requires_grad=True)
    scale = torch.full((6,), 2.0)  # residual z = 1 on every DoF
    log_var = torch.zeros(1, 2, 6, requires_grad=True)
    loss = gaussian_nll(pred, true, log_var, scale)
    assert loss.item() == pytest.approx(0.5)  # 1/2 (0 + 1 / 1)
    loss.backward()
    assert pred.grad is None or torch.all(pred.grad == 0)  # the mean is detached
    # d/dlv 1/2 (lv + z^2 e^-lv) = 1/2 (1 - z^2 e^-lv) = 0 at lv = log z^2 = 0: the optimum
    assert torch.allclose(log_var.grad, torch.zeros_like(log_var))
    lv = torch.full((1, 2, 6), 1.0)
    assert gaussian_nll(pred, true, lv, scale).item() > loss.item()
