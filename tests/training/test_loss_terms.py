"""The two loss terms of issue 13: the window-endpoint point error and the standardised parameter
error, against hand-computed answers; off (weight 0) they leave the total exactly as before."""

from __future__ import annotations

import numpy as np
import torch

from ultrasodm.core.geometry import params_to_matrix_torch
from ultrasodm.training.losses import PoseLoss, endpoint_loss, std_loss

POINTS = torch.tensor([[0.0, 10.0], [0.0, 0.0], [0.0, 0.0], [1.0, 1.0]])  # two points (mm), homogeneous


def _batch(params):
    p = torch.as_tensor(params, dtype=torch.float32)
    return {"local_params": p, "local": params_to_matrix_torch(p)}


def test_endpoint_counts_only_the_accumulated_drift():
    true = torch.zeros(1, 4, 6)
    true[..., 3] = 0.5  # 0.5 mm per pair along x
    jitter = true.clone()
    jitter[0, :, 3] += torch.tensor([0.3, -0.3, 0.3, -0.3])  # cancels over the window
    biased = true.clone()
    biased[..., 3] += 0.1  # 0.4 mm off at the end
    T = lambda p: params_to_matrix_torch(p)  # noqa: E731
    assert float(endpoint_loss(T(jitter), T(true), POINTS)) < 1e-10
    np.testing.assert_allclose(float(endpoint_loss(T(biased), T(true), POINTS)), 0.4**2, rtol=1e-5)


def test_std_loss_standardises_each_parameter():
    true = torch.zeros(1, 2, 6)
    pred = true.clone()
    pred[..., 5] = 0.2  # 0.2 mm off in tz, whose SD is 0.1 mm
    pred[..., 0] = 0.01  # 0.01 rad off in a1, whose SD is 0.01 rad
    scale = torch.tensor([0.01, 1.0, 1.0, 1.0, 1.0, 0.1])
    np.testing.assert_allclose(float(std_loss(pred, true, scale)), (1.0 + 4.0) / 6, rtol=1e-5)
    w = torch.tensor([[1.0, 0.0]])
    pred[0, 1, 5] = 5.0  # a pair with weight 0 does not count
    np.testing.assert_allclose(float(std_loss(pred, true, scale, w)), (1.0 + 4.0) / 6, rtol=1e-5)


def test_terms_join_the_total_only_when_weighted():
    rng = np.random.default_rng(0)
    true, pred = (
        _batch(rng.normal(0, 0.1, (2, 3, 6))),
        {"params": torch.as_tensor(rng.normal(0, 0.1, (2, 3, 6)), dtype=torch.float32)},
    )
    scale = torch.full((6,), 0.1)
    base = PoseLoss({"point": 1, "velocity": 1, "corr": 1, "mse": 1}, POINTS.numpy(), 50.0)
    more = PoseLoss({"point": 1, "velocity": 1, "corr": 1, "mse": 1, "endpoint": 2.0, "std": 0.5}, POINTS.numpy(), 50.0)
    a, b = base(pred, true, scale=scale), more(pred, true, scale=scale)
    assert "endpoint" not in a and "std" not in a
    expect = a["total"] + 2.0 * b["endpoint"] + 0.5 * b["std"]
    np.testing.assert_allclose(float(b["total"]), float(expect), rtol=1e-6)
    assert float(b["endpoint"]) > 0 and float(b["std"]) > 0
