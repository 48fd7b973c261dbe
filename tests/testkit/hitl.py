"""A tiny real pose network for the HITL tests: per-frame conv features, a temporal mixer named
``dual_mamba`` (a GRU stands in for the Mamba blocks; the HITL code only needs a module of that
name on the gradient path), dropout, and a 6-DoF regressor for each consecutive pair. It follows
the model contract of docs/design.md: ``model(batch)["params"]`` is (B, T-1, 6)."""

import torch
from torch import nn


class TinyPoseNet(nn.Module):
    def __init__(self, width: int = 8, p_drop: float = 0.3):
        super().__init__()
        self.encoder = nn.Sequential(
            nn.Conv2d(1, width, 3, stride=2, padding=1),
            nn.ReLU(),
            nn.Conv2d(width, width, 3, stride=2, padding=1),
            nn.ReLU(),
            nn.AdaptiveAvgPool2d(2),
            nn.Flatten(),
        )
        self.dual_mamba = nn.GRU(4 * width, 4 * width, batch_first=True)
        self.dropout = nn.Dropout(p_drop)
        self.regressor = nn.Linear(8 * width, 6)

    def forward(self, batch):
        frames = batch["frames"]  # (B, T, h, w)
        B, T, h, w = frames.shape
        f = self.encoder(frames.reshape(B * T, 1, h, w)).reshape(B, T, -1)  # (B, T, D)
        z, _ = self.dual_mamba(f)  # (B, T, D)
        pair = torch.cat([z[:, :-1], z[:, 1:]], dim=-1)  # (B, T-1, 2D)
        return {"params": self.regressor(self.dropout(pair))}  # (B, T-1, 6)


# ----------------------------------------------------------------------------- constructed scans
def speckle_scan(n=30, h=48, w=64, seed=0, drift_px=0.5):
    """(n, h, w) float32 frames of smooth speckle drifting ``drift_px`` rows per frame inside a
    fan-shaped mask, and the mask: a cheap stand-in for a sweep (no simulator needed)."""
    import cv2
    import numpy as np

    rng = np.random.default_rng(seed)
    big = cv2.GaussianBlur(rng.random((h + 40, w + 40)).astype(np.float32), (0, 0), 1.2)
    big = (big - big.min()) / (big.max() - big.min())
    yy, xx = np.mgrid[0:h, 0:w]
    fan = np.abs(xx - w / 2) < 4 + yy * 0.6  # widens with depth
    frames = []
    for t in range(n):
        shifted = cv2.warpAffine(big, np.float32([[1, 0, 0], [0, 1, -drift_px * t]]), big.shape[::-1])
        frames.append(np.clip(40 + 200 * shifted[20 : 20 + h, 20 : 20 + w], 0, 255) * fan)
    return np.stack(frames).astype(np.float32), fan


def left_wedge(h, w):
    """Boolean (h, w) mask of a dark lateral wedge on the left of the fan (lost contact)."""
    import numpy as np

    xx = np.arange(w)[None, :]
    yy = np.arange(h)[:, None]
    return xx < w * (0.42 - 0.12 * yy / h)  # about the left third of the fan's opening angle


def ultrasodm_model(embedding_dim=8, seed=0, token_dropout=0.0):
    """The real 'ultrasodm' PoseNet of the default config (untrained; ``token_dropout`` set), with a
    random last layer so that MC-dropout passes differ (the trained head starts at zero)."""
    from ultrasodm.core.config import load_config
    from ultrasodm.models import build_model

    cfg = load_config(overrides={"training": {"architecture": {"token_dropout": token_dropout}}})
    torch.manual_seed(seed)
    model = build_model("ultrasodm", cfg, embedding_dim=embedding_dim)
    nn.init.normal_(model.regressor.net[-1].weight, std=0.5)
    return model.eval()


def event_split(tmp_path, name: str, seed: int, seeds, n=40, h=48, w=64):
    """Two speckle scans with dark-wedge (poor contact, event code 2) intervals, their flow (zero: a
    resting probe) and, for each training seed of ``seeds``, exact predictions whose sigma2 is noise:
    the data where the acquisition estimator finds the events and MC dropout cannot. Returns the
    cache, the flow file and ``{seed: prediction file}``."""
    import numpy as np

    rng = np.random.default_rng(seed)
    items, preds = [], {s: {} for s in seeds}
    for k in range(2):
        frames, _ = speckle_scan(n, h, w, seed * 10 + k)
        events = np.zeros(n, np.uint8)
        start = int(rng.integers(18, 28))
        events[start : start + 6] = 2
        wedge = left_wedge(h, w)
        for t in np.flatnonzero(events):
            frames[t][wedge] *= 0.1
        key = f"sub{seed:03d}__scan{k}"
        items.append(
            {
                "key": key,
                "subject": f"{seed:03d}",
                "scan": f"scan{k}",
                "frames": np.clip(frames, 0, 255).astype(np.uint8),
                "tforms": np.repeat(np.eye(4)[None], n, 0),
                "events": events,
            }
        )
        for s in seeds:
            preds[s][key] = {
                "global_pred": np.repeat(np.eye(4)[None], n, 0),
                "local_params_pred": rng.normal(0, 0.01, (n - 1, 6)),
                "sigma2": np.r_[0.0, rng.uniform(0, 1, n - 1)],
            }
    return write_split_files(tmp_path, name, items, preds)


def write_split_files(tmp_path, name: str, items, preds):
    """A split's cache of ``items`` (write_cache's scan dicts), a zero flow (a resting probe) and one
    prediction file per seed of ``preds`` ({seed: {key: {field: array}}}) -> (cache, flow, {seed: path})."""
    import h5py
    import numpy as np

    from ultrasodm.data.preprocess import write_cache

    n, h, w = items[0]["frames"].shape
    cache, flow = tmp_path / f"{name}_cache.h5", tmp_path / f"{name}_flow.h5"
    write_cache(cache, items, S_orig=np.diag([0.5, 0.5, 1.0, 1.0]), C=np.eye(4), orig_size=(h, w), split=name)
    with h5py.File(flow, "w") as f:
        for it in items:
            f[f"scans/{it['key']}/flow"] = np.zeros((len(it["frames"]) - 1, 2, h, w), np.float16)
    paths = {}
    for s in preds:
        paths[s] = tmp_path / f"{name}_seed{s}.h5"
        with h5py.File(paths[s], "w") as f:
            for key, p in preds[s].items():
                for field, v in p.items():
                    f[f"scans/{key}/{field}"] = v
    return cache, flow, paths


def diagnostic_scans(subjects, n, history, raw_of):
    """A ``diagnostic_table`` (``ultrasodm.uncertainty.acquisition``) of one scan per subject, built
    from raw diagnostics: ``raw_of(n)`` -> (event codes (n,), {RAW_FEATURES name: (n,)}); each frame
    against the median of the ``history`` before it (``diagnostics.CausalBaseline``)."""
    import numpy as np
    import pandas as pd

    from ultrasodm.uncertainty.diagnostics import RAW_FEATURES, CausalBaseline

    tables = []
    for s in subjects:
        event, raw = raw_of(n)
        baseline = CausalBaseline(history)
        rows = [
            {**{k: raw[k][t] for k in RAW_FEATURES}, **baseline.update({k: raw[k][t] for k in RAW_FEATURES}, t > 0)}
            for t in range(n)
        ]
        tables.append(pd.DataFrame(rows[1:]).assign(key=f"sub{s:03d}__scan", frame=np.arange(1, n), event=event[1:]))
    return pd.concat(tables, ignore_index=True)


def cause_scans(rng, subjects, n=80, history=15):
    """``diagnostic_scans`` of a steady sweep with three events of known cause: a poor-contact loss
    (code 2: the left half and the frame darker), a rapid sweep (code 1: the flow three times as
    fast, the frames blurred and decorrelated) and a slip to the left (code 4: two frames of content
    jumping right, docs/design.md)."""
    import numpy as np

    def raw_of(n):
        event = np.zeros(n, dtype=np.int64)
        event[20:30], event[42:50], event[62:64] = 2, 1, 4
        dark, fast, slip = event == 2, event == 1, event == 4
        return event, {
            "brightness": 60 * np.where(dark, 0.75, 1.0) * rng.lognormal(0, 0.03, n),
            "log_left": 4.0 - np.where(dark, 0.5, 0.0) + rng.normal(0, 0.03, n),
            "log_right": 4.0 + rng.normal(0, 0.03, n),
            "sharpness": 30 * np.where(fast, 0.4, 1.0) * rng.lognormal(0, 0.1, n),
            "flow_speed": 0.4 * np.where(fast, 3.0, 1.0) * rng.lognormal(0, 0.2, n) + np.where(slip, 2.0, 0.0),
            "flow_dx": rng.normal(0, 0.05, n) + np.where(slip, 2.0, 0.0),
            "decorrelation": 0.01 * np.where(fast, 4.0, 1.0) * rng.lognormal(0, 0.3, n),
            "elevational_decorrelation": 0.25 * np.where(fast, 1.6, 1.0) * rng.lognormal(0, 0.2, n),
        }

    return diagnostic_scans(subjects, n, history, raw_of)
