"""Shared by the model / training / inference tests: tiny caches in the docs/design.md format (the
tiny configs are in ``testkit.config``)."""

from __future__ import annotations

from pathlib import Path

import h5py
import numpy as np

from ultrasodm.core.geometry import chain_local, matrix_to_params, params_to_matrix

S_ORIG = np.diag([0.8, 0.75, 1.0, 1.0])
ORIG_SIZE = (48, 64)


def write_tiny_split(
    folder: Path, split: str, n_scans: int = 2, n_frames: int = 10, size=(16, 24), embedding_dim: int = 3, seed: int = 0
) -> dict:
    """Cache, flow, embedding and group files of a tiny split (docs/design.md formats): a random
    texture sliding by dx = 1 or 2 px per frame (alternating scans) with motion parameters that are
    a function of dx plus noise, so the motion is learnable from the frames. Returns the paths."""
    rng = np.random.default_rng(seed)
    folder.mkdir(parents=True, exist_ok=True)
    h, w = size
    S_model = S_ORIG.copy()
    S_model[0, 0] *= ORIG_SIZE[1] / w
    S_model[1, 1] *= ORIG_SIZE[0] / h
    paths = {k: folder / f"{k}_{split}.h5" for k in ("cache", "flow", "embedding", "group")}
    with (
        h5py.File(paths["cache"], "w") as c,
        h5py.File(paths["flow"], "w") as fl,
        h5py.File(paths["embedding"], "w") as em,
        h5py.File(paths["group"], "w") as gr,
    ):
        c.attrs.update(
            image_size=np.array(size),
            orig_size=np.array(ORIG_SIZE),
            S_orig=S_ORIG,
            S_model=S_model,
            C=np.eye(4),
            split=split,
            dataset="tiny",
        )
        texture = rng.random((h + 2, w + 2 * n_frames + 2))
        for s in range(n_scans):
            key = f"sub{s:03d}__LH_Par_L_DtP"
            dx = 1 + s % 2  # image shift (px per frame): the visible cue of the motion below
            params = np.zeros((n_frames - 1, 6))
            params[:, 0] = 0.01 * dx + 0.002 * rng.standard_normal(n_frames - 1)
            params[:, 3] = 0.5 * dx + 0.02 * rng.standard_normal(n_frames - 1)
            params[:, 5] = 0.2 * (1 if s % 2 else -1)
            local = params_to_matrix(params)
            frames = np.stack([(255 * texture[:h, dx * i : dx * i + w]).astype(np.uint8) for i in range(n_frames)])
            g = c.create_group(f"scans/{key}")
            g.attrs.update(subject=f"{s:03d}", scan="LH_Par_L_DtP", n_frames=n_frames)
            g["frames"] = frames
            g["tforms"] = chain_local(local)
            g["global"] = chain_local(local)
            g["local"] = local
            g["local_params"] = matrix_to_params(local)
            g["landmarks"] = np.array([[1, 5, 5], [n_frames - 1, 10, 20]], dtype=np.int64)
            flow = np.zeros((n_frames - 1, 2, h, w), dtype=np.float16)
            flow[:, 0] = -dx  # content moves left as the window slides right
            fl[f"scans/{key}/flow"] = flow
            em[f"scans/{key}/embedding"] = rng.standard_normal((n_frames, embedding_dim)).astype(np.float32)
            gr[f"scans/{key}/group"] = (np.arange(n_frames) >= n_frames // 2).astype(np.int64)
    return {k: str(v) for k, v in paths.items()}
