"""Label maths of TUS-REC (see docs/tusrec_format.md): frame-to-frame transforms, chaining, pixel
point sets and the 6-DoF parameterisation.

Conventions (docs/design.md):
- ``T_{j<-i}`` maps image-mm coordinates of frame i into those of frame j:
  ``T_{j<-i} = C^-1 . T_j^-1 . T_i . C`` with ``T_k = tforms[k]`` (tracker tool -> camera) and
  ``C`` the calibration (image mm -> tracker tool).
- ``global`` = ``T_{0<-i}`` ([N,4,4], identity at 0); ``local`` = ``T_{i-1<-i}`` ([N-1,4,4]).
- 6-DoF ``(a1, a2, a3, tx, ty, tz)``: ``R = Rz(a1) Ry(a2) Rx(a3)`` (Euler "ZYX", radians), t in mm.
  This is the convention of pytorch3d's ``euler_angles_to_matrix(angles, "ZYX")`` used by the
  TUS-REC baseline; it is written here by hand (numpy and torch) because that library's install
  often breaks and the maths is a dozen lines.
- Pixels are 1-based homogeneous points ``(x, y, 0, 1)``, x = column, y = row.

The transform functions (``global_transforms``, ``local_transforms``, ``frame_to_frame``,
``chain_local``, ``global_to_local``, ``transform_points``) accept numpy arrays or torch tensors and
return the same kind (torch stays differentiable); the 6-DoF conversions come as separate numpy
(float64) and torch functions.
"""

from __future__ import annotations

import sys
from typing import TYPE_CHECKING, Sequence

import numpy as np

if TYPE_CHECKING:
    import torch

# numpy or torch; torch is imported only by the torch functions, so numpy-only stages (validate,
# preprocess) do not pay torch's ~2.5 s import
Array = "np.ndarray | torch.Tensor"

POINT_SETS = ("corners", "centre", "reference", "all")


# --------------------------------------------------------------------------- backend helpers
def _is_torch(x) -> bool:
    torch = sys.modules.get("torch")  # a tensor cannot exist unless torch was imported
    return torch is not None and isinstance(x, torch.Tensor)


def _inv(x: Array) -> Array:
    # General inverse, not the rigid shortcut: measured tracker poses are not exactly orthonormal,
    # and the challenge's labels are defined with the plain matrix inverse.
    return x.inverse() if _is_torch(x) else np.linalg.inv(x)


def _as_float64(x: Array) -> Array:
    if _is_torch(x):
        return x if x.is_floating_point() else x.double()
    return np.asarray(x, dtype=np.float64)


def _eye_like(x: Array, batch_shape: Sequence[int]) -> Array:
    if _is_torch(x):
        # here, not at the top: torch loads only for the callers that need it
        import torch

        return torch.eye(4, dtype=x.dtype, device=x.device).expand(*batch_shape, 4, 4)
    return np.broadcast_to(np.eye(4, dtype=x.dtype), (*batch_shape, 4, 4))


def _stack(items: list, axis: int) -> Array:
    if _is_torch(items[0]):
        # here, not at the top: torch loads only for the callers that need it
        import torch

        return torch.stack(items, dim=axis)
    return np.stack(items, axis=axis)


def _check_square4(x: Array, name: str, min_len: int = 0) -> None:
    if x.ndim < 3 or tuple(x.shape[-2:]) != (4, 4) or x.shape[-3] < min_len:
        raise ValueError(f"{name} must have shape [...,N,4,4] with N >= {min_len}, got {tuple(x.shape)}")


# --------------------------------------------------------------------------- labels
def frame_to_frame(tforms: Array, C: Array, i: int, j: int) -> Array:
    """``T_{j<-i} = C^-1 T_j^-1 T_i C``: image mm of frame i -> image mm of frame j. (4, 4)"""
    tforms = _as_float64(tforms)
    C = _as_float64(C)
    return _inv(C) @ _inv(tforms[j]) @ tforms[i] @ C


def global_transforms(tforms: Array, C: Array) -> Array:
    """``T_{0<-i}`` for every frame: (N, 4, 4) -> (N, 4, 4), identity (up to rounding) at i = 0."""
    tforms = _as_float64(tforms)
    C = _as_float64(C)
    _check_square4(tforms, "tforms", 1)
    C_inv = _inv(C)
    return C_inv @ _inv(tforms[0]) @ tforms @ C  # (N, 4, 4)


def local_transforms(tforms: Array, C: Array) -> Array:
    """``T_{i-1<-i}`` for i = 1..N-1: (N, 4, 4) -> (N-1, 4, 4)."""
    tforms = _as_float64(tforms)
    C = _as_float64(C)
    _check_square4(tforms, "tforms", 2)
    C_inv = _inv(C)
    return C_inv @ _inv(tforms[:-1]) @ tforms[1:] @ C  # (N-1, 4, 4)


def chain_local(local: Array) -> Array:
    """Chain local transforms into global ones: ``T_{0<-i} = T_{0<-1} T_{1<-2} ... T_{i-1<-i}``.

    (..., N-1, 4, 4) -> (..., N, 4, 4) with the identity prepended at frame 0. Leading batch
    dimensions are allowed; a torch input stays differentiable.
    """
    _check_square4(local, "local", 0)
    batch = tuple(local.shape[:-3])
    out = [_eye_like(local, batch)]
    for k in range(local.shape[-3]):  # sequential on purpose: it is a running product
        out.append(out[-1] @ local[..., k, :, :])
    return _stack(out, axis=-3)


def global_to_local(global_: Array) -> Array:
    """Inverse of ``chain_local``: ``T_{i-1<-i} = T_{0<-i-1}^-1 T_{0<-i}``. (..., N, 4, 4) -> (..., N-1, 4, 4)"""
    _check_square4(global_, "global", 1)
    return _inv(global_[..., :-1, :, :]) @ global_[..., 1:, :, :]


def orthonormalise(T: Array) -> Array:
    """Replace the rotation block of each (..., 4, 4) matrix by the nearest rotation (SVD, det +1)
    and the last row by (0, 0, 0, 1); the translation is kept. For measured tracker poses."""
    if _is_torch(T):
        # here, not at the top: torch loads only for the callers that need it
        import torch

        R = T[..., :3, :3]
        U, _, Vh = torch.linalg.svd(R)
        d = torch.sign(torch.linalg.det(U @ Vh))
        D = torch.ones(*R.shape[:-2], 3, dtype=T.dtype, device=T.device)
        D = torch.cat([D[..., :2], d.unsqueeze(-1)], dim=-1)
        R_near = U @ torch.diag_embed(D) @ Vh
        top = torch.cat([R_near, T[..., :3, 3:]], dim=-1)
        bottom = torch.zeros_like(T[..., 3:, :])
        bottom[..., 0, 3] = 1.0
        return torch.cat([top, bottom], dim=-2)
    T = np.asarray(T, dtype=np.float64)
    R = T[..., :3, :3]
    U, _, Vh = np.linalg.svd(R)
    d = np.sign(np.linalg.det(U @ Vh))
    D = np.ones((*R.shape[:-2], 3))
    D[..., 2] = d
    out = np.zeros_like(T)
    out[..., :3, :3] = (U * D[..., None, :]) @ Vh
    out[..., :3, 3] = T[..., :3, 3]
    out[..., 3, 3] = 1.0
    return out


# --------------------------------------------------------------------------- point sets
def image_points(image_size: Sequence[int], which: str = "corners") -> np.ndarray:
    """Homogeneous 1-based pixel points of an image of size (H, W): float64 (4, P), rows x, y, 0, 1.

    - "corners":   (1,1), (W,1), (1,H), (W,H)                      P = 4
    - "centre":    ((W+1)/2, (H+1)/2)                               P = 1
    - "reference": centre, (1,1), (W,1)  (drift metrics, metrics.md) P = 3
    - "all":       every pixel, row by row (y slow, x fast)         P = H*W
    """
    H, W = int(image_size[0]), int(image_size[1])
    cx, cy = (W + 1) / 2.0, (H + 1) / 2.0
    if which == "corners":
        xy = [(1, 1), (W, 1), (1, H), (W, H)]
    elif which == "centre":
        xy = [(cx, cy)]
    elif which == "reference":
        xy = [(cx, cy), (1, 1), (W, 1)]
    elif which == "all":
        ys, xs = np.meshgrid(np.arange(1, H + 1), np.arange(1, W + 1), indexing="ij")  # (H, W)
        xy = np.stack([xs.ravel(), ys.ravel()], axis=1)
    else:
        raise ValueError(f"which must be one of {POINT_SETS}, got {which!r}")
    xy = np.asarray(xy, dtype=np.float64)  # (P, 2)
    P = xy.shape[0]
    return np.concatenate([xy.T, np.zeros((1, P)), np.ones((1, P))], axis=0)  # (4, P)


def transform_points(T: Array, pts: Array) -> Array:
    """Apply (..., 4, 4) transforms to homogeneous points (4, P) -> (..., 4, P)."""
    if _is_torch(T) and not _is_torch(pts):
        # here, not at the top: torch loads only for the callers that need it
        import torch

        pts = torch.as_tensor(pts, dtype=T.dtype, device=T.device)
    return T @ pts


# --------------------------------------------------------------------------- 6-DoF, numpy
def params_to_matrix(params: np.ndarray) -> np.ndarray:
    """(..., 6) ``(a1, a2, a3, tx, ty, tz)`` -> (..., 4, 4) with R = Rz(a1) Ry(a2) Rx(a3). float64"""
    p = np.asarray(params, dtype=np.float64)
    if p.shape[-1] != 6:
        raise ValueError(f"params must have shape [...,6], got {p.shape}")
    cz, sz = np.cos(p[..., 0]), np.sin(p[..., 0])
    cy, sy = np.cos(p[..., 1]), np.sin(p[..., 1])
    cx, sx = np.cos(p[..., 2]), np.sin(p[..., 2])
    T = np.zeros((*p.shape[:-1], 4, 4))
    T[..., 0, 0] = cz * cy
    T[..., 0, 1] = cz * sy * sx - sz * cx
    T[..., 0, 2] = cz * sy * cx + sz * sx
    T[..., 1, 0] = sz * cy
    T[..., 1, 1] = sz * sy * sx + cz * cx
    T[..., 1, 2] = sz * sy * cx - cz * sx
    T[..., 2, 0] = -sy
    T[..., 2, 1] = cy * sx
    T[..., 2, 2] = cy * cx
    T[..., :3, 3] = p[..., 3:]
    T[..., 3, 3] = 1.0
    return T


def matrix_to_params(T: np.ndarray) -> np.ndarray:
    """(..., 4, 4) -> (..., 6) ``(a1, a2, a3, tx, ty, tz)``; a2 in [-pi/2, pi/2], a1, a3 in (-pi, pi].

    At gimbal lock (cos a2 = 0) only a1 - a3 (or a1 + a3) is defined; a3 is then set to 0.
    """
    T = np.asarray(T, dtype=np.float64)
    R = T[..., :3, :3]
    cos_a2 = np.hypot(R[..., 0, 0], R[..., 1, 0])
    a2 = np.arctan2(-R[..., 2, 0], cos_a2)
    locked = cos_a2 < 1e-9
    a1 = np.where(locked, np.arctan2(-R[..., 0, 1], R[..., 1, 1]), np.arctan2(R[..., 1, 0], R[..., 0, 0]))
    a3 = np.where(locked, 0.0, np.arctan2(R[..., 2, 1], R[..., 2, 2]))
    return np.concatenate([np.stack([a1, a2, a3], axis=-1), T[..., :3, 3]], axis=-1)


# --------------------------------------------------------------------------- 6-DoF, torch
def params_to_matrix_torch(params: torch.Tensor) -> torch.Tensor:
    """Differentiable (..., 6) -> (..., 4, 4); same convention as ``params_to_matrix``."""
    # here, not at the top: torch loads only for the callers that need it
    import torch

    if params.shape[-1] != 6:
        raise ValueError(f"params must have shape [...,6], got {tuple(params.shape)}")
    a1, a2, a3 = params[..., 0], params[..., 1], params[..., 2]
    cz, sz = torch.cos(a1), torch.sin(a1)
    cy, sy = torch.cos(a2), torch.sin(a2)
    cx, sx = torch.cos(a3), torch.sin(a3)
    zero = torch.zeros_like(a1)
    one = torch.ones_like(a1)
    tx, ty, tz = params[..., 3], params[..., 4], params[..., 5]
    rows = [
        torch.stack([cz * cy, cz * sy * sx - sz * cx, cz * sy * cx + sz * sx, tx], dim=-1),
        torch.stack([sz * cy, sz * sy * sx + cz * cx, sz * sy * cx - cz * sx, ty], dim=-1),
        torch.stack([-sy, cy * sx, cy * cx, tz], dim=-1),
        torch.stack([zero, zero, zero, one], dim=-1),
    ]
    return torch.stack(rows, dim=-2)  # (..., 4, 4)


def matrix_to_params_torch(T: torch.Tensor) -> torch.Tensor:
    """Differentiable (..., 4, 4) -> (..., 6); same convention as ``matrix_to_params``.

    Gradients are finite away from gimbal lock (|a2| = pi/2), which forearm sweeps never reach.
    """
    # here, not at the top: torch loads only for the callers that need it
    import torch

    R = T[..., :3, :3]
    cos_a2 = torch.sqrt(R[..., 0, 0] ** 2 + R[..., 1, 0] ** 2)
    a2 = torch.atan2(-R[..., 2, 0], cos_a2)
    locked = cos_a2 < 1e-9
    a1 = torch.where(locked, torch.atan2(-R[..., 0, 1], R[..., 1, 1]), torch.atan2(R[..., 1, 0], R[..., 0, 0]))
    a3 = torch.where(locked, torch.zeros_like(a2), torch.atan2(R[..., 2, 1], R[..., 2, 2]))
    return torch.cat([torch.stack([a1, a2, a3], dim=-1), T[..., :3, 3]], dim=-1)
