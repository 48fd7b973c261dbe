"""MC-dropout uncertainty, exactly as the paper's "Uncertainty Quantification" paragraph:

    mu_t      = 1/K sum_k p_t^(k)
    sigma_t^2 = 1/K sum_k || p_t^(k) - mu_t ||_2^2

where p_t^(k) is the k-th stochastic prediction (dropout active, everything else in eval mode) of
frame t's 6-DoF pose.

What "the pose of frame t" is here: the model predicts local transforms, so p_t is the 6-DoF
vector of T_{t-1<-t} (frame t in frame t-1's image-mm coordinates), t = 1..N-1. Frame 0 is the
reference of the scan and has no predicted pose; whole-scan arrays of length N carry
sigma_0^2 = 0 (its pose, the identity, is known exactly).

Units and scaling: p = (a1, a2, a3, tx, ty, tz) with angles in radians (ZYX, docs/design.md) and
translations in millimetres, used unscaled and unweighted as in the paper. sigma^2 therefore mixes
rad^2 and mm^2; for freehand sweeps the per-frame rotations are ~0.01 rad while translations are
~0.5 mm, so sigma^2 is in practice the translational variance in mm^2. The denominator is K (the
paper's biased estimator), not K - 1.
"""

from __future__ import annotations

import contextlib
from typing import Iterator, Mapping

import numpy as np
import torch
from torch import nn

from ultrasodm.models import enable_mc_dropout


def predictive_moments(samples: torch.Tensor | np.ndarray):
    """(K, ..., 6) pose samples -> mu (..., 6), sigma2 (...): the paper's mean and scalar variance."""
    if samples.shape[-1] != 6 or samples.ndim < 2:
        raise ValueError(f"samples must have shape [K,...,6], got {tuple(samples.shape)}")
    mu = samples.mean(0)  # (..., 6)
    sigma2 = ((samples - mu) ** 2).sum(-1).mean(0)  # (...)  mean over k of the squared L2 norm
    return mu, sigma2


@contextlib.contextmanager
def mc_dropout_mode(model: nn.Module) -> Iterator[nn.Module]:
    """Inside the block only the model's dropout layers are stochastic (``enable_mc_dropout`` of the
    model package: BatchNorm & co stay in eval mode); the previous train/eval state comes back after."""
    previous = {m: m.training for m in model.modules()}
    enable_mc_dropout(model)
    try:
        yield model
    finally:
        for m, mode in previous.items():
            m.training = mode


@contextlib.contextmanager
def seeded_rng(seed: int, device: torch.device | str | None = None) -> Iterator[None]:
    """Run the block with torch's global RNG seeded to ``seed``, restoring the caller's RNG state
    afterwards (dropout layers draw from the global generator; they take no generator argument)."""
    device = torch.device(device) if device is not None else torch.device("cpu")
    devices = [device] if device.type == "cuda" else []
    with torch.random.fork_rng(devices=devices):
        torch.manual_seed(int(seed))
        yield


def _repeat_batch(batch: Mapping[str, torch.Tensor], k: int) -> dict:
    # (B, ...) -> (k*B, ...), pass-major: rows [j*B:(j+1)*B] are pass j.
    return {name: _repeat(v, k) if isinstance(v, torch.Tensor) else v for name, v in batch.items()}


def _repeat(x: torch.Tensor, k: int) -> torch.Tensor:
    return x.unsqueeze(0).expand(k, *x.shape).reshape(k * x.shape[0], *x.shape[1:])


def _batch_size(batch: Mapping[str, torch.Tensor]) -> int:
    return int(batch["frames"].shape[0])


HEAD_MODULE = "regressor"
TOKEN_DROPOUT_MODULE = "token_dropout"


def stochastic_part(model: nn.Module) -> str | None:
    """Where the model's ``nn.Dropout`` layers sit, i.e. what MC-dropout has to re-run per pass:

    - ``"head"``: all in the ``regressor``; the trunk and the temporal module run once;
    - ``"tokens"``: in the ``token_dropout`` before the temporal module (and the regressor); the
      deterministic trunk (``PoseNet.pair_tokens``: encoder, flow, embedding, prior) runs once;
    - None: elsewhere, or no dropout at all: every pass is a whole forward pass.
    """
    dropouts = {id(m) for m in model.modules() if isinstance(m, nn.Dropout)}
    if not dropouts:
        return None

    def ids(name):
        part = getattr(model, name, None)
        return {id(m) for m in part.modules()} if isinstance(part, nn.Module) else set()

    head, tokens = ids(HEAD_MODULE), ids(TOKEN_DROPOUT_MODULE)
    if dropouts <= head:
        return "head"
    if dropouts <= head | tokens and hasattr(model, "pair_tokens"):
        return "tokens"
    return None


@contextlib.contextmanager
def _head_repeats(head: nn.Module, k: int) -> Iterator[None]:
    """While active, the head's input (B, ...) is repeated to (k*B, ...) pass-major."""

    def hook(_mod, args):
        return (_repeat(args[0], k), *args[1:])

    handle = head.register_forward_pre_hook(hook)
    try:
        yield
    finally:
        handle.remove()


def mc_dropout_samples(
    model: nn.Module,
    batch: Mapping[str, torch.Tensor],
    k: int,
    seed: int,
    passes_per_call: int | None = None,
    grad: bool = False,
    share_trunk: bool = True,
) -> torch.Tensor:
    """K stochastic forward passes with only dropout active: (K, B, T-1, 6) local 6-DoF samples.

    The passes are batched: ``passes_per_call`` copies go through the model in one call (None: all
    K at once), the same distribution as K separate calls because every element draws its own
    dropout mask. With ``share_trunk``, what comes before the first dropout layer runs once per
    call (``stochastic_part``): when all dropout sits in the ``regressor`` only the head's input is
    repeated; with token dropout, the trunk's tokens (and FPS / NPS orderings) are repeated into the
    temporal module. Either way the same dropout draws in the same order, so the same samples as
    repeating the whole batch, at a fraction of the cost. The same ``seed`` (and ``passes_per_call``) gives the same
    samples; the caller's RNG state is left untouched. ``grad=True`` keeps the graph (uncertainty
    heatmap).
    """
    if k < 1:
        raise ValueError(f"k must be >= 1, got {k}")
    chunk = k if passes_per_call is None else max(1, min(int(passes_per_call), k))
    B = _batch_size(batch)
    device = batch["frames"].device
    part = stochastic_part(model) if share_trunk else None
    out = []
    with mc_dropout_mode(model), seeded_rng(seed, device), torch.set_grad_enabled(grad):
        trunk = model.pair_tokens(batch) if part == "tokens" else None  # deterministic: once
        done = 0
        while done < k:
            n = min(chunk, k - done)
            if part == "head":
                with _head_repeats(getattr(model, HEAD_MODULE), n):
                    params = model(batch)["params"]  # (n*B, T-1, 6)
            elif part == "tokens":
                orders = {name: _repeat(v, n) for name, v in (trunk["orders"] or {}).items()} or None
                params = model.head(model.temporal_features(_repeat(trunk["tokens"], n), orders))
            else:
                params = model(_repeat_batch(batch, n))["params"]  # (n*B, T-1, 6)
            out.append(params.reshape(n, B, *params.shape[1:]))
            done += n
    return torch.cat(out, 0)  # (K, B, T-1, 6)


def mc_dropout_predict(
    model: nn.Module,
    batch: Mapping[str, torch.Tensor],
    k: int,
    seed: int,
    passes_per_call: int | None = None,
):
    """mu (B, T-1, 6) and sigma2 (B, T-1) of a batch of windows (no graph)."""
    samples = mc_dropout_samples(model, batch, k, seed, passes_per_call)
    return predictive_moments(samples)


def scan_sigma2(local_sigma2: np.ndarray) -> np.ndarray:
    """(N-1,) per-local-transform sigma^2 -> (N,) per frame, with sigma_0^2 = 0 for the reference."""
    local_sigma2 = np.asarray(local_sigma2, dtype=np.float64)
    return np.concatenate([[0.0], local_sigma2])
