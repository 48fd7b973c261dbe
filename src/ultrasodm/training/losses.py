"""The multi-component loss  L_total = l1 L_point + l2 L_velocity + l3 L_corr + l4 L_MSE
(+ l5 L_rank for DC2-Net, + l6 L_endpoint + l7 L_std), each term comparing like with like.

Notation: a window of T frames has T' = T - 1 local transforms T_{t-1<-t}; p_t (6,) their
parameters (a1, a2, a3 in rad, ZYX; tx, ty, tz in mm); ^ marks predictions.

- L_point (mm^2): the paper's point distance loss. The local transforms are chained within the
  window into T_{0<-m} (frame 0 = the window's first frame), the image points P_n (the 4 corners and
  the centre of the ORIGINAL image, in mm) are mapped by predicted and true chains, and
      L_point = 1/(M N) sum_m sum_n || ^T_{0<-m} P_n - T_{0<-m} P_n ||^2 ,  m = 1..T-1.
- L_MSE (mm^2): parameters against parameters. Angles and millimetres are made commensurable by a
  lever arm r (mm): an angle error of d rad counts as the displacement d * r it causes, r = the RMS
  distance of the image's pixels from the image centre (~52 mm for a TUS-REC frame). So
      L_MSE = 1/(T' 6) sum_t || w * (^p_t - p_t) ||^2 ,  w = (r, r, r, 1, 1, 1).
- L_velocity (mm): the paper's motion speed loss on consecutive differences of the parameters,
      L_velocity = 1/(T'-1) sum_{t>=2} || w * (Delta ^p_t - Delta p_t) ||_2 ,  Delta p_t = p_t - p_{t-1}
  (zero for a window of two frames, which has no difference).
- L_corr (unitless, in [0, 2]): the case-wise correlation loss of DCL-Net / UltrasOM: for each of the
  six parameters, the Pearson correlation r_k of predicted and true values over all pairs of the
  batch, L_corr = 1/6 sum_k (1 - r_k) (computed on parameters standardised by the training-set SD,
  which leaves r unchanged). It rewards following the motion's variation, not its mean.
- L_rank (unitless): DC2-Net's margin-ranking contrastive term on the per-pair features h (unit
  L2-normalised): for every triplet (i, j, k) of pairs in the batch whose motion distances differ,
  the one with the closer motion must have the closer feature,
      L_rank = mean max(0, margin - s_ijk (||h_i - h_k|| - ||h_i - h_j||)),
      s_ijk = sign(||q_i - q_k|| - ||q_i - q_j||),  q = standardised true parameters.

- L_endpoint (mm^2): L_point at the window's last frame only, || ^T_{0<-T-1} P_n - T_{0<-T-1} P_n ||^2
  averaged over the points: the drift the window accumulates, which frame-to-frame jitter (that
  averages out along a window) does not dominate.
- L_std (unitless): parameters against parameters standardised by the training-set SD sigma_k,
      L_std = 1/(T' 6) sum_t sum_k ((^p_tk - p_tk) / sigma_k)^2 ,
  so each degree of freedom counts by how much it varies, not by its unit (mm or lever-armed rad):
  a small but systematic motion (the sweep's elevational component) weighs as much as a large one.
- L_NLL (heteroscedastic variants only, weight ``nll``): the Gaussian negative log-likelihood of
  the standardised residual under the predicted per-DoF variance s_z^2 (the head's ``log_var``),
      L_NLL = 1/(T' 6) sum_t sum_k 1/2 ( log s_z^2 + (^z - z)^2 / s_z^2 ),  z = p / SD_train,
  with ^z DETACHED: the variance learns the mean's residual, the mean keeps learning from the
  paper's terms alone (NLL gradients on the mean would down-weight the hard frames, the very frames
  the variance is meant to flag). log s_z^2 is clamped to [-12, 12] against overflow.

With ``weights`` (B, T') per-pair loss weights (uncertainty-weighted training), L_point and L_MSE
become weighted means over pairs; L_velocity, L_corr and L_rank are not per-pair terms and stay plain.
"""

from __future__ import annotations

import math
from typing import Mapping, Sequence

import numpy as np
import torch
import torch.nn.functional as F

from ultrasodm.core.geometry import chain_local, image_points, params_to_matrix_torch
from ultrasodm.uncertainty.heteroscedastic import LOG_VAR_RANGE

TERMS = ("point", "velocity", "corr", "mse", "ranking", "endpoint", "std", "nll")


def loss_points_mm(S: np.ndarray, image_size: Sequence[int]) -> np.ndarray:
    """The 4 corners and the centre of an (H, W) image, in image mm: (4, 5) homogeneous."""
    pts = np.concatenate([image_points(image_size, "corners"), image_points(image_size, "centre")], axis=1)
    return np.asarray(S, dtype=np.float64) @ pts


def lever_arm_mm(S: np.ndarray, image_size: Sequence[int]) -> float:
    """RMS distance (mm) of the image's pixels from its centre: sqrt((W_mm^2 + H_mm^2) / 12)."""
    H, W = int(image_size[0]), int(image_size[1])
    w_mm, h_mm = W * abs(float(S[0][0])), H * abs(float(S[1][1]))
    return math.sqrt((w_mm**2 + h_mm**2) / 12.0)


def _weighted_mean(per_pair: torch.Tensor, weights: torch.Tensor | None) -> torch.Tensor:
    if weights is None:
        return per_pair.mean()
    return (per_pair * weights).sum() / weights.sum().clamp_min(1e-12)


def point_loss(pred_local: torch.Tensor, true_local: torch.Tensor, points: torch.Tensor, weights=None):
    """L_point (mm^2). pred/true local (B, T', 4, 4), points (4, P) in mm."""
    pred_chain = chain_local(pred_local)[:, 1:]  # (B, T', 4, 4): T_{0<-m}, m = 1..T-1
    true_chain = chain_local(true_local)[:, 1:]
    diff = (pred_chain - true_chain) @ points  # (B, T', 4, P); the homogeneous row is 0
    per_pair = (diff[:, :, :3, :] ** 2).sum(dim=2).mean(dim=-1)  # (B, T') mean over points
    return _weighted_mean(per_pair, weights)


def endpoint_loss(pred_local: torch.Tensor, true_local: torch.Tensor, points: torch.Tensor):
    """L_endpoint (mm^2): point error of the window's chained last frame. pred/true local (B, T', 4, 4)."""
    pred_end = chain_local(pred_local)[:, -1]  # (B, 4, 4): T_{0<-T-1}
    true_end = chain_local(true_local)[:, -1]
    diff = (pred_end - true_end) @ points  # (B, 4, P)
    return (diff[:, :3, :] ** 2).sum(dim=1).mean()


def std_loss(pred: torch.Tensor, true: torch.Tensor, scale: torch.Tensor, weights=None):
    """L_std (unitless): squared parameter errors over the training-set SD per parameter. (B, T', 6)"""
    per_pair = (((pred - true) / scale) ** 2).mean(dim=-1)  # (B, T')
    return _weighted_mean(per_pair, weights)


def mse_loss(pred: torch.Tensor, true: torch.Tensor, lever_arm: float, weights=None):
    """L_MSE (mm^2) on lever-armed parameters. pred/true (B, T', 6)."""
    w = _component_weights(lever_arm, pred)
    per_pair = ((w * (pred - true)) ** 2).mean(dim=-1)  # (B, T')
    return _weighted_mean(per_pair, weights)


def velocity_loss(pred: torch.Tensor, true: torch.Tensor, lever_arm: float):
    """L_velocity (mm): L2 norm of the error of consecutive parameter differences, averaged."""
    if pred.shape[1] < 2:
        return pred.sum() * 0.0
    w = _component_weights(lever_arm, pred)
    d_pred, d_true = pred[:, 1:] - pred[:, :-1], true[:, 1:] - true[:, :-1]  # (B, T'-1, 6)
    eps = 1e-12  # sqrt(x + eps) - sqrt(eps): zero at zero, finite gradient there (|x| has none)
    return (torch.sqrt(((w * (d_pred - d_true)) ** 2).sum(dim=-1) + eps) - eps**0.5).mean()


def correlation_loss(pred: torch.Tensor, true: torch.Tensor, scale: torch.Tensor | None = None, eps: float = 1e-6):
    """L_corr = mean_k (1 - Pearson r_k) over all (batch, pair) samples of each parameter k.

    Both are divided by ``scale`` (the training set's SD per parameter) first: r does not change,
    but ``eps`` then means the same for radians and millimetres. A parameter whose true values do
    not vary over the batch has no defined correlation and is left out (zero when none varies)."""
    p = pred.reshape(-1, pred.shape[-1])
    t = true.reshape(-1, true.shape[-1])
    if scale is not None:
        p, t = p / scale, t / scale
    p = p - p.mean(dim=0)
    t = t - t.mean(dim=0)
    var_p, var_t = (p**2).mean(dim=0), (t**2).mean(dim=0)
    r = (p * t).mean(dim=0) / (torch.sqrt(var_p + eps) * torch.sqrt(var_t + eps))  # finite gradients
    defined = var_t > eps
    if not defined.any():
        return pred.sum() * 0.0
    return (1.0 - r[defined]).mean()


def ranking_loss(features: torch.Tensor, true: torch.Tensor, scale: torch.Tensor, margin: float):
    """L_rank (DC2-Net margin ranking) over all triplets of the batch's pairs. features (B, T', D)."""
    h = F.normalize(features.reshape(-1, features.shape[-1]), dim=-1)  # (n, D)
    q = (true.reshape(-1, 6) / scale).detach()  # standardised motion, (n, 6)
    d_h = torch.cdist(h, h)  # (n, n)
    d_q = torch.cdist(q, q)
    # s[i, j, k] = +1 where pair j is closer to i in motion than pair k is
    s = torch.sign(d_q[:, None, :] - d_q[:, :, None])  # (n, j, k): sign(d_q[i,k] - d_q[i,j])
    gap = d_h[:, None, :] - d_h[:, :, None]  # d_h[i,k] - d_h[i,j]
    n = h.shape[0]
    eye = torch.eye(n, dtype=torch.bool, device=h.device)
    valid = (s != 0) & ~eye[:, :, None] & ~eye[:, None, :]  # i, j, k distinct, motions differ
    if not valid.any():
        return features.sum() * 0.0
    return F.relu(margin - s * gap)[valid].mean()


def gaussian_nll(
    pred: torch.Tensor, true: torch.Tensor, log_var: torch.Tensor, scale: torch.Tensor | None, weights=None
):
    """L_NLL of the module docstring. pred/true (B, T', 6) parameters, log_var (B, T', 6) log s_z^2."""
    s = scale if scale is not None else torch.ones(6, device=pred.device, dtype=pred.dtype)
    z2 = ((pred.detach() - true) / s) ** 2  # (B, T', 6)
    lv = log_var.clamp(*LOG_VAR_RANGE)
    per_pair = (0.5 * (lv + z2 * torch.exp(-lv))).mean(dim=-1)  # (B, T')
    return _weighted_mean(per_pair, weights)


def _component_weights(lever_arm: float, like: torch.Tensor) -> torch.Tensor:
    return torch.tensor([lever_arm] * 3 + [1.0] * 3, dtype=like.dtype, device=like.device)


class PoseLoss(torch.nn.Module):
    """L_total of the module docstring with the configured weights (``training.loss`` merged with
    the variant's overrides). ``forward`` returns every term and ``total`` (all scalars)."""

    def __init__(self, weights: Mapping[str, float], points_mm: np.ndarray, lever_arm: float):
        super().__init__()
        self.weights = {k: float(weights.get(k, 0.0)) for k in TERMS}
        self.margin = float(weights.get("ranking_margin", 0.1))
        self.lever_arm = float(lever_arm)
        self.register_buffer("points", torch.as_tensor(points_mm, dtype=torch.float32))

    def forward(
        self,
        output: Mapping[str, torch.Tensor],
        batch: Mapping[str, torch.Tensor],
        weights=None,
        scale: torch.Tensor | None = None,
    ) -> dict[str, torch.Tensor]:
        """``weights``: (B, T') per-pair weights or None; ``scale``: (6,) training-set SD per parameter
        (standardises L_corr and L_rank)."""
        pred = output["params"].float()  # (B, T', 6)
        true = batch["local_params"].float()
        terms = {
            "point": point_loss(params_to_matrix_torch(pred), batch["local"].float(), self.points, weights),
            "velocity": velocity_loss(pred, true, self.lever_arm),
            "corr": correlation_loss(pred, true, scale),
            "mse": mse_loss(pred, true, self.lever_arm, weights),
        }
        # the optional terms are computed only when weighted, so configs without them are unchanged
        if self.weights["endpoint"] > 0:
            terms["endpoint"] = endpoint_loss(params_to_matrix_torch(pred), batch["local"].float(), self.points)
        if self.weights["std"] > 0:
            terms["std"] = std_loss(
                pred, true, scale if scale is not None else torch.ones(6, device=pred.device), weights
            )
        if self.weights["ranking"] > 0 and "features" in output:
            s = scale if scale is not None else torch.ones(6, device=pred.device)
            terms["ranking"] = ranking_loss(output["features"].float(), true, s, self.margin)
        if self.weights["nll"] > 0 and "log_var" in output:
            terms["nll"] = gaussian_nll(pred, true, output["log_var"].float(), scale, weights)
        total = sum(self.weights[k] * v for k, v in terms.items())
        return {**terms, "total": total}
