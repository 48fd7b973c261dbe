"""Shared by the model / training / inference tests: the default config with the schema's defaults
filled in (``ultrasodm.core.config``, as the workflow sees it), and tiny caches in the docs/design.md format."""

from __future__ import annotations

import copy
from pathlib import Path

import h5py
import numpy as np

from ultrasodm.core.config import load_config as _load_config
from ultrasodm.core.geometry import chain_local, matrix_to_params, params_to_matrix


def load_config(overrides: dict | None = None) -> dict:
    """config/config.yaml (+ overrides, merged recursively), validated, defaults filled: the config a
    workflow run sees (ultrasodm.core.config)."""
    return _load_config(overrides=overrides)


def _deep_merge(base: dict, over: dict) -> dict:
    out = copy.deepcopy(base)
    for k, v in over.items():
        out[k] = _deep_merge(out[k], v) if isinstance(v, dict) and isinstance(out.get(k), dict) else v
    return out


TINY_ARCH = {
    "dim": 12,
    "heads": 2,
    "head_hidden": 8,
    "efficientnet": {"width_mult": 0.1, "depth_mult": 0.1, "out_stride": 8},
    "resnet": {"base_width": 4, "out_stride": 8},
    "cnn": {"widths": [4, 8, 8]},
    "flow_encoder": {"widths": [4, 8]},
    "mamba": {"n_layers": 1, "d_state": 4, "expand": 1},
    "sampling": {"tokens": 4, "k": 2, "tau_grad": 1.0},
}


def tiny_config(variants: dict | None = None, **training) -> dict:
    """The default variants (+ ``variants``) with tiny sizes and a few training steps."""
    t = {"architecture": TINY_ARCH, "epochs": 3, "steps_per_epoch": 2, "batch_size": 2, "val_windows": 2,
         "curriculum": {"start": 3, "end": 4}, "warmup_steps": 1}
    t = _deep_merge(t, training)
    return load_config({"training": t, **({"variants": variants} if variants else {})})


S_ORIG = np.diag([0.8, 0.75, 1.0, 1.0])
ORIG_SIZE = (48, 64)


def write_tiny_split(folder: Path, split: str, n_scans: int = 2, n_frames: int = 10, size=(16, 24),
                     embedding_dim: int = 3, seed: int = 0) -> dict:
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
    with h5py.File(paths["cache"], "w") as c, h5py.File(paths["flow"], "w") as fl, \
            h5py.File(paths["embedding"], "w") as em, h5py.File(paths["group"], "w") as gr:
        c.attrs.update(image_size=np.array(size), orig_size=np.array(ORIG_SIZE), S_orig=S_ORIG,
                       S_model=S_model, C=np.eye(4), split=split, dataset="tiny")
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
