"""Hand-made features of a frame pair (optical flow and frame similarity) for the linear probe.

Per pair k (frame k -> k+1 at model resolution, ``flow[k]`` from ``results/flow/{split}.h5``), over
the pixels inside the fan (non-zero in both frames):

- ``affine``: least-squares affine fit of the flow, u = a0 + a1 x + a2 y, v = b0 + b1 x + b2 y
  (x, y centred, in units of the image half-size): in-plane translation, rotation, scaling (6);
- ``bands``: mean flow (u, v) in three depth bands (6), which differ when the plane tilts;
- ``decorr``: sqrt(1 - NCC) between frame k+1 and frame k warped by the flow (in-plane motion
  compensated), in 3 depth bands x 2 lateral halves (6): speckle decorrelation, the cue of the
  SIZE of elevational motion (sqrt: for a Gaussian correlation 1 - rho ~ d^2 / 2 sigma^2, so the
  root is roughly linear in the displacement d);
- ``intensity``: mean grey-level change (k+1 - k) in three depth bands (3): anatomy that changes
  along the arm brightens or darkens the frame, with a sign that follows the direction of travel.

The probe sees each pair's features together with their means over the ``context`` pairs on each
side (a short window, as the networks see 7 frames), and the products of the mean decorrelation
with every signed feature, so a linear map can give elevational motion a size (decorrelation) and
a sign (a signed cue) at once. With ``direction_context`` > ``context`` it also sees the signed
features averaged over that longer window, alone and times the short-window decorrelation: the
direction of a Per sweep is an axial drift of ~0.05 px/frame that the slow hand wobble masks over
a few frames but not over ~1.5 s (measured: docs/simulator.md, "Direction needs context"), while
the size of the motion stays local. With ``causal`` that longer window is the ``direction_context``
pairs ending at each pair instead (what a flow variant's causal flow context gives the networks).
"""

from __future__ import annotations

import numpy as np

from ultrasodm.priors.flow import compensated_decorrelation

N_BANDS = 3
BASE_NAMES = (
    [f"affine_{n}" for n in ("u0", "ux", "uy", "v0", "vx", "vy")]
    + [f"band{b}_{c}" for b in range(N_BANDS) for c in ("u", "v")]
    + [f"decorr_b{b}_{s}" for b in range(N_BANDS) for s in ("left", "right")]
    + [f"intensity_b{b}" for b in range(N_BANDS)]
)
SIGNED = [i for i, n in enumerate(BASE_NAMES) if not n.startswith("decorr")]
DECORR = [i for i, n in enumerate(BASE_NAMES) if n.startswith("decorr")]


def pair_features(f0: np.ndarray, f1: np.ndarray, flow: np.ndarray) -> np.ndarray:
    """Base features (len(BASE_NAMES),) of frames f0 -> f1 (uint8 (h, w)) with flow (2, h, w) px."""
    h, w = f0.shape
    flow = np.asarray(flow, dtype=np.float32)
    mask = (f0 > 0) & (f1 > 0)
    ys, xs = np.nonzero(mask)
    if len(ys) < 32:
        raise ValueError(f"frame pair has only {len(ys)} pixels inside the fan")
    xc = (xs - (w - 1) / 2) / (w / 2)
    yc = (ys - (h - 1) / 2) / (h / 2)
    A = np.stack([np.ones_like(xc), xc, yc], axis=1)
    u, v = flow[0][ys, xs], flow[1][ys, xs]
    coef, *_ = np.linalg.lstsq(A, np.stack([u, v], axis=1), rcond=None)  # (3, 2)
    out = [*coef[:, 0], *coef[:, 1]]
    band = np.minimum((ys * N_BANDS) // h, N_BANDS - 1)
    for b in range(N_BANDS):
        sel = band == b
        out += [float(u[sel].mean()) if sel.any() else 0.0, float(v[sel].mean()) if sel.any() else 0.0]
    out += list(compensated_decorrelation(f0, f1, flow, N_BANDS))
    diff = f1[ys, xs].astype(np.float64) - f0[ys, xs].astype(np.float64)
    for b in range(N_BANDS):
        sel = band == b
        out.append(float(diff[sel].mean()) if sel.any() else 0.0)
    return np.asarray(out, dtype=np.float64)


def scan_base_features(frames: np.ndarray, flow: np.ndarray) -> np.ndarray:
    """(N-1, len(BASE_NAMES)) base features of every consecutive pair of one scan."""
    if len(flow) != len(frames) - 1:
        raise ValueError(f"flow has {len(flow)} pairs for {len(frames)} frames")
    return np.stack([pair_features(frames[k], frames[k + 1], flow[k]) for k in range(len(flow))])


def window_mean(x: np.ndarray, context: int) -> np.ndarray:
    """Mean of rows k-context..k+context (clipped at the ends of the scan), same shape as x."""
    if context <= 0:
        return x.copy()
    c = np.cumsum(np.vstack([np.zeros((1, x.shape[1])), x]), axis=0)
    n = len(x)
    lo = np.clip(np.arange(n) - context, 0, n)
    hi = np.clip(np.arange(n) + context + 1, 0, n)
    return (c[hi] - c[lo]) / (hi - lo)[:, None]


def causal_mean(x: np.ndarray, context: int) -> np.ndarray:
    """Mean of rows k-context+1..k (fewer at the start of the scan), same shape as x: the rows'
    version of the networks' flow context (``ultrasodm.priors.flow.with_flow_context``)."""
    if context <= 1:
        return x.copy()
    c = np.cumsum(np.vstack([np.zeros((1, x.shape[1])), x]), axis=0)
    hi = np.arange(1, len(x) + 1)
    lo = np.clip(hi - context, 0, None)
    return (c[hi] - c[lo]) / (hi - lo)[:, None]


def probe_features(
    base: np.ndarray, context: int, direction_context: int | None = None, causal: bool = False
) -> np.ndarray:
    """Design matrix of one scan: base features, their window means, and the window-mean
    decorrelation times every signed window-mean feature (size x sign); with a
    ``direction_context`` longer than ``context``, also the signed features' means over that
    longer window (``causal``: the ``direction_context`` pairs ending at each pair; else that many
    pairs on each side) and their products with the short-window decorrelation."""
    win = window_mean(base, context)
    d = win[:, DECORR].mean(axis=1, keepdims=True)
    parts = [base, win, d * win[:, SIGNED]]
    if direction_context is not None and direction_context > context:
        slow = (causal_mean(base, direction_context) if causal else window_mean(base, direction_context))[:, SIGNED]
        parts += [slow, d * slow]
    return np.hstack(parts)


def feature_names(context: int = 0, direction_context: int | None = None) -> list[str]:
    """Column names of ``probe_features(base, context, direction_context)``."""
    names = list(BASE_NAMES) + [f"win_{n}" for n in BASE_NAMES] + [f"decorr_x_win_{BASE_NAMES[i]}" for i in SIGNED]
    if direction_context is not None and direction_context > context:
        names += [f"slow_{BASE_NAMES[i]}" for i in SIGNED] + [f"decorr_x_slow_{BASE_NAMES[i]}" for i in SIGNED]
    return names
