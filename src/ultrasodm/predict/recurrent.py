"""Whole-scan prediction one pair at a time, the temporal module's state carried from the first pair
to the last: what a long-context row (prediction window ``"scan"``) computes in one causal pass,
written as the stream a probe would feed it.

    tokens_t        = pair_tokens(I_{t-1}, I_t [, flow_t, prior_t], t)  the deterministic trunk (PE at
                                                                        the pair's place in the scan)
    y_t, state_t    = Temporal.step(tokens_t, state_{t-1})              state_0 = None
    params_t        = head(pair_features(y_t))                          local T_{t-1<-t}

Only networks whose temporal module is causal and whose pair features read one pair alone (no FPS /
NPS streams: their cross-attention mixes the pairs of a window) can run this way; the test of this
module checks that it equals ``predict_scan_params`` with the whole scan as one window.
"""

from __future__ import annotations

import numpy as np
import torch

from ultrasodm.core.errors import ConfigError
from ultrasodm.training.data import Scan, scan_window


def check_recurrent(model: torch.nn.Module) -> None:
    """ConfigError unless ``model`` can be run pair by pair with its state carried."""
    if not getattr(model, "scan_positions", False):
        raise ConfigError("a pair's positional encoding counts from its window: set architecture.time_positions: scan")
    temporal = getattr(model, "temporal", None)
    if temporal is None or not temporal.causal:
        raise ConfigError(f"{type(model).__name__}: its temporal module is not causal (no recurrent step)")
    if getattr(model, "streams", ()):
        raise ConfigError("the FPS / NPS streams' cross-attention mixes a window's pairs: not recurrent")


@torch.no_grad()
def stream_scan_params(model: torch.nn.Module, scan: Scan, has: dict, device: torch.device | str = "cpu") -> np.ndarray:
    """Local 6-DoF of every pair of ``scan``, (N-1, 6) float64, fed one pair at a time (eval mode)."""
    check_recurrent(model)
    state, out = None, []
    for t in range(scan.n_frames - 1):
        pair = scan_window(scan, t, 2, has)  # frames t-1, t (and the flow context before them)
        batch = {k: v[None].to(device) for k, v in pair.items() if k not in ("local", "local_params")}
        trunk = model.pair_tokens(batch)  # tokens (1, 1, N, D)
        y, state = model.temporal.step(model.token_dropout(trunk["tokens"][:, 0].contiguous()), state)
        out.append(model.head(model.pair_features(y[:, None], trunk["orders"]))[0, 0].float().cpu().numpy())
    return np.asarray(out, dtype=np.float64)
