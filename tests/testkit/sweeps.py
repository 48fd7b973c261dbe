"""Tiny synthetic sweeps for the flow / contrastive / grouping tests (not a test module).

A scan is a window sliding over one speckle texture: frame i is the crop at column ``x_i``, and the
tracker pose is a pure translation by ``x_i`` mm (S = 1 mm/px, C = identity), so the ground-truth
trajectory, the image motion and the motion phases are all known exactly.
"""

from __future__ import annotations

import cv2
import numpy as np

from ultrasodm.data.preprocess import write_cache


def speckle(h: int, w: int, rng: np.random.Generator, blur: float = 1.5) -> np.ndarray:
    """Fully developed speckle: complex Gaussian scatterers * Gaussian PSF, envelope, log, uint8."""
    z = rng.normal(size=(h, w)) + 1j * rng.normal(size=(h, w))
    k = cv2.getGaussianKernel(9, blur)
    psf = k @ k.T
    env = np.abs(cv2.filter2D(z.real, -1, psf) + 1j * cv2.filter2D(z.imag, -1, psf))
    db = 20 * np.log10(env / env.max() + 1e-6)  # 0 dB at the brightest
    return np.clip((db + 50) / 50 * 255, 0, 255).astype(np.uint8)  # 50 dB dynamic range


def back_and_forth(n_forward=30, n_pause=8, n_backward=20, speed=2.0) -> np.ndarray:
    """Positions (px = mm): forward at ``speed``, a pause, then backward."""
    steps = np.concatenate([np.full(n_forward, speed), np.zeros(n_pause), np.full(n_backward, -speed)])
    return np.concatenate([[0.0], np.cumsum(steps)])


def translation_poses(x: np.ndarray) -> np.ndarray:
    T = np.tile(np.eye(4), (len(x), 1, 1))
    T[:, 0, 3] = x
    return T


def sweep_scans(n_scans=3, h=32, w=40, seed=0, positions=None):
    """Scan dicts for ``write_cache``: each crops its own texture along ``positions`` (default back_and_forth)."""
    rng = np.random.default_rng(seed)
    x = back_and_forth() if positions is None else np.asarray(positions, dtype=float)
    span = int(np.ceil(x.max() - x.min())) + w + 1
    scans = []
    for s in range(n_scans):
        texture = speckle(h, span, rng)
        cols = np.round(x - x.min()).astype(int)
        frames = np.stack([texture[:, c : c + w] for c in cols])
        scans.append(
            {
                "key": f"sub{s:03d}__LH_Par_L_DtP",
                "subject": f"{s:03d}",
                "scan": "LH_Par_L_DtP",
                "frames": frames,
                "tforms": translation_poses(x),
            }
        )
    return scans


def write_sweep_cache(path, split="train", **kwargs):
    scans = sweep_scans(**kwargs)
    h, w = scans[0]["frames"].shape[1:]
    write_cache(path, scans, S_orig=np.eye(4), C=np.eye(4), orig_size=(h, w), split=split, dataset="tiny-sweeps")
    return path
