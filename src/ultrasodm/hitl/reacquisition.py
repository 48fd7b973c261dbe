"""Closed-loop reacquisition on the synthetic data (the paper's "Closed-Loop Reacquisition").

The paper: the operator's corrective action produces a new frame I_t', which re-enters the
pipeline. Here the simulator plays the operator: every frame the gate flags critical is rendered
again at its TRUE pose without the injected acquisition event (``ultrasodm.simulate``), the scan is
estimated again from its frames, and the drift before and after is compared (FD, DE of
``ultrasodm.metrics.trajectory_metrics``). Conditions per scan:

- ``before``: the frames as acquired;
- ``reacquired``: the critical frames re-rendered (one round, as the paper describes);
- ``random_control``: as many frames re-rendered, drawn at random (seeded) among frames 1..N-1:
  what the same reacquisition budget buys without the gate;
- ``all_events_removed``: every frame with an injected event re-rendered (an oracle bound).

A re-rendered event-free frame equals the stored one up to the tracker noise of the stored poses
(none: the true poses are rebuilt from the simulator's seeds), so reacquiring a false alarm changes
nothing, as for a real operator who rescans a good region.
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from ultrasodm.core.errors import DataError
from ultrasodm.uncertainty.gate import CRITICAL

CONDITIONS = ("before", "reacquired", "random_control", "all_events_removed")


def critical_frames(levels: np.ndarray) -> np.ndarray:
    """Indices t >= 1 of the frames at the critical level (frame 0 is the reference)."""
    levels = np.asarray(levels)
    idx = np.flatnonzero(levels == CRITICAL)
    return idx[idx >= 1]


def random_frames(n_frames: int, count: int, seed: int) -> np.ndarray:
    """``count`` distinct frames among 1..N-1, sorted (the random control)."""
    count = min(int(count), n_frames - 1)
    rng = np.random.default_rng(seed)
    return np.sort(rng.choice(np.arange(1, n_frames), size=count, replace=False)) if count else np.zeros(0, int)


def replace_frames(frames: np.ndarray, idx: np.ndarray, new: np.ndarray) -> np.ndarray:
    """Copy of frames (N, H, W) with frames[idx] = new (len(idx), H, W)."""
    out = np.array(frames, copy=True)
    if len(idx):
        if new.shape != (len(idx), *frames.shape[1:]):
            raise ValueError(f"{len(idx)} frames to replace, {new.shape} given")
        out[idx] = new
    return out


def true_poses(
    root, subject: str, scan: str, tforms: np.ndarray | None = None, C: np.ndarray | None = None
) -> np.ndarray:
    """True image-mm -> world poses (N, 4, 4) of a simulated scan, rebuilt from the simulator's
    seeds (the stored tforms carry tracker noise). With ``tforms`` and ``C`` the rebuild is checked
    against the stored poses: more than 2 mm apart means the root was simulated differently."""
    # here, not at the top: it loads torch, which importing this module does not
    from ultrasodm.simulate import Protocol, SimConfig, load_phantom, read_sim_params, scan_sweep

    cfg = SimConfig.from_dict(read_sim_params(root)["config"])
    poses = scan_sweep(load_phantom(root, subject), Protocol.parse(scan), cfg, int(subject)).poses
    if tforms is not None and C is not None:
        if len(tforms) != len(poses):
            raise DataError(
                f"{root}: scan {subject}/{scan} has {len(tforms)} frames, the simulator rebuilds {len(poses)}"
            )
        gap = np.abs((tforms @ C)[:, :3, 3] - poses[:, :3, 3]).max()
        if gap > 2.0:
            raise DataError(f"{root}: scan {subject}/{scan}: rebuilt poses are {gap:.1f} mm from the stored ones")
    return poses


def reacquired_local_error(rows: pd.DataFrame) -> dict:
    """Mean local error of the re-rendered frames' pairs before and after, over the scans of one
    condition that re-rendered any, weighted by the frames re-rendered (what a reacquisition does
    where it acts: the closed loop's own frames, the random control's, the oracle's event frames)."""
    done = (
        rows.dropna(subset=["local_error_before_mm", "local_error_after_mm"])
        if "local_error_before_mm" in rows
        else rows.iloc[:0]
    )
    if not len(done):
        return {"local_error_before_mm": None, "local_error_after_mm": None}
    w = done["reacquired_frames"].to_numpy(dtype=float)
    return {
        f"local_error_{when}_mm": float(np.average(done[f"local_error_{when}_mm"], weights=w))
        for when in ("before", "after")
    }
