"""Contrastive frame embedding (paper, "Contrastive Frame Embedding for Motion Initialization").

A lightweight encoder ``f_phi`` maps each frame to a unit-length embedding ``e_t = f_phi(I_t)``,
trained with the paper's triplet loss (Eq. triplet, squared Euclidean distances)::

    L_tri = max(||f(I_a) - f(I_p)||^2 - ||f(I_a) - f(I_n)||^2 + alpha, 0)

where positives are temporally adjacent frames of the same scan (``1 <= |a - p| <= delta``) and
negatives temporally distant frames of the same scan (``|a - n| >= Delta``, config ``delta_neg``).
The embeddings are soft priors for the models (and are clustered by ``ultrasodm.priors.grouping``); they
never cut a sequence.

I/O at the edges: :func:`pretrain_contrastive` (rule ``pretrain_contrastive``) and
:func:`embed_cache` (rule ``embed_frames``); everything else is pure.
"""

from __future__ import annotations

import csv
import math
import os
import sys
import time
from dataclasses import asdict, dataclass, fields
from typing import Any, Callable, Mapping, Sequence

import h5py
import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from ultrasodm.core.errors import ConfigError, DataError
from ultrasodm.core.tracking import tracked_run
from ultrasodm.core.utils import atomic_path, config_hash, resolve_device, seed_everything, set_threads
from ultrasodm.data.preprocess import open_cache


# --------------------------------------------------------------------------- configuration
@dataclass(frozen=True)
class ContrastiveConfig:
    """Section ``contrastive`` of the config (defaults = the schema's; delta/Delta/margin as in the
    authors' code)."""

    embedding_dim: int = 32
    width: int = 16  # channels of the first conv block; later blocks use 2x and 4x
    delta: int = 2  # positives: 1 <= |a - p| <= delta
    delta_neg: int = 4  # negatives: |a - n| >= Delta
    margin: float = 0.2  # alpha
    steps: int = 300
    batch_size: int = 32  # triplets per step (3x as many frames)
    lr: float = 1e-3
    weight_decay: float = 1e-5
    seed: int = 0
    eval_every: int = 50  # held-out triplet loss every this many steps (0: only at the end)
    eval_triplets: int = 512

    @classmethod
    def from_dict(cls, section: Mapping[str, Any] | None) -> "ContrastiveConfig":
        section = dict(section or {})
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(section) - known)
        if unknown:
            raise ConfigError(f"contrastive: unknown key(s) {unknown}")
        cfg = cls(**section)
        if cfg.delta < 1:
            raise ConfigError(f"contrastive.delta: must be >= 1, got {cfg.delta}")
        if cfg.delta_neg <= cfg.delta:
            # Otherwise one frame could be both a positive and a negative of the same anchor.
            raise ConfigError(f"contrastive.delta_neg: must be > delta ({cfg.delta}), got {cfg.delta_neg}")
        return cfg


# --------------------------------------------------------------------------- encoder f_phi
class FrameEncoder(nn.Module):
    """f_phi: four stride-2 conv blocks -> 4x4 average pool -> linear -> L2 normalisation.

    Pooling to a 4 x 4 grid (not a global average) keeps the coarse layout of the anatomy, which is
    what tells two positions of a sweep apart. GroupNorm rather than BatchNorm so that an embedding
    does not depend on which other frames share its batch (train and eval behave the same).
    """

    def __init__(self, embedding_dim: int = 32, width: int = 16):
        super().__init__()
        chans = [1, width, 2 * width, 4 * width, 4 * width]
        blocks = []
        for c_in, c_out in zip(chans[:-1], chans[1:]):
            blocks += [
                nn.Conv2d(c_in, c_out, kernel_size=3, stride=2, padding=1),
                nn.GroupNorm(num_groups=4, num_channels=c_out),
                nn.ReLU(inplace=True),
            ]
        self.features = nn.Sequential(*blocks)
        self.pool = nn.AdaptiveAvgPool2d((4, 4))
        self.head = nn.Linear(chans[-1] * 16, embedding_dim)
        self.embedding_dim = embedding_dim
        self.width = width

    def forward(self, frames: torch.Tensor) -> torch.Tensor:
        # frames: (B, h, w) float in [0, 1]
        x = self.features(frames.unsqueeze(1))  # (B, 4*width, h/16, w/16)
        x = self.pool(x).flatten(1)  # (B, 4*width*16)
        return F.normalize(self.head(x), dim=1)  # (B, E), ||e|| = 1


def frames_to_tensor(frames: np.ndarray, device: torch.device | str = "cpu") -> torch.Tensor:
    """uint8 ``(B, h, w)`` -> float32 tensor in [0, 1] on ``device``."""
    return torch.from_numpy(np.ascontiguousarray(frames)).to(device).float().div_(255.0)


# --------------------------------------------------------------------------- triplets and loss
def sample_triplets(
    scan_lengths: Sequence[int], n: int, delta: int, delta_neg: int, rng: np.random.Generator
) -> np.ndarray:
    """Draw ``n`` triplets within scans: rows ``(scan, anchor, positive, negative)``, int64 ``(n, 4)``.

    Anchors are uniform over all frames that have at least one negative (``|a - n| >= delta_neg``
    needs a scan of more than ``delta_neg`` frames); the positive is uniform over
    ``1 <= |a - p| <= delta`` and the negative uniform over ``|a - n| >= delta_neg``, both inside the
    anchor's scan.
    """
    lengths = np.asarray(scan_lengths, dtype=np.int64)
    # Frame a of a scan of N frames has a negative iff a >= Delta or a <= N - 1 - Delta.
    scan_of, anchor_of = [], []
    for s, length in enumerate(lengths):
        a = np.arange(length)
        ok = (a >= delta_neg) | (a <= length - 1 - delta_neg)
        scan_of.append(np.full(int(ok.sum()), s))
        anchor_of.append(a[ok])
    scan_of = np.concatenate(scan_of) if len(lengths) else np.empty(0, np.int64)
    anchor_of = np.concatenate(anchor_of) if len(lengths) else np.empty(0, np.int64)
    if len(anchor_of) == 0:
        raise DataError(f"no scan has more than delta_neg={delta_neg} frames: no triplet can be formed")

    pick = rng.integers(0, len(anchor_of), size=n)
    s, a = scan_of[pick], anchor_of[pick]
    length = lengths[s]

    # Positive: uniform over [a - delta, a + delta] within the scan, a itself excluded.
    lo = np.maximum(0, a - delta)
    hi = np.minimum(length - 1, a + delta)
    p = lo + (rng.random(n) * (hi - lo)).astype(np.int64)  # hi - lo candidates besides a
    p = np.where(p >= a, p + 1, p)

    # Negative: uniform over [0, a - Delta] U [a + Delta, N - 1].
    left = np.maximum(0, a - delta_neg + 1)
    right = np.maximum(0, length - a - delta_neg)
    u = (rng.random(n) * (left + right)).astype(np.int64)
    neg = np.where(u < left, u, a + delta_neg + (u - left))
    return np.stack([s, a, p, neg], axis=1).astype(np.int64)


def triplet_loss(
    e_a: torch.Tensor, e_p: torch.Tensor, e_n: torch.Tensor, margin: float, reduce: bool = True
) -> torch.Tensor:
    """Paper Eq. (triplet): ``max(||e_a - e_p||^2 - ||e_a - e_n||^2 + alpha, 0)``; inputs ``(B, E)``.

    Written out rather than ``nn.TripletMarginLoss``, which uses non-squared distances.
    """
    d_ap = (e_a - e_p).pow(2).sum(dim=1)  # (B,)
    d_an = (e_a - e_n).pow(2).sum(dim=1)  # (B,)
    loss = torch.clamp(d_ap - d_an + margin, min=0.0)  # (B,)
    return loss.mean() if reduce else loss


# --------------------------------------------------------------------------- frames from a cache
class CacheFrames:
    """Frames of every scan of a preprocess cache (``/scans/<key>/frames`` uint8 ``[N, h, w]``).

    Small caches are loaded into memory; large ones (paper scale) are read frame by frame from the
    HDF5 file, whose chunks are single frames.
    """

    IN_MEMORY_BYTES = 2 * 1024**3

    def __init__(self, path: str | os.PathLike):
        self.path = str(path)
        self._cache = open_cache(path)
        self.keys = list(self._cache.keys)
        self.image_size = tuple(self._cache.image_size)  # (h, w)
        self.split = self._cache.split
        if not self.keys:
            self.close()
            raise DataError(f"{self.path}: no scans")
        self._data = []
        for key in self.keys:
            try:
                ds = self._cache.dataset_of(key, "frames")
            except KeyError:
                self.close()
                raise DataError(f"{self.path}: scan {key} has no 'frames' dataset") from None
            if ds.ndim != 3 or ds.dtype != np.uint8 or tuple(ds.shape[1:]) != self.image_size:
                self.close()
                raise DataError(
                    f"{self.path}: scan {key} frames are {ds.dtype} {list(ds.shape)}, "
                    f"expected uint8 [N,{self.image_size[0]},{self.image_size[1]}]"
                )
            self._data.append(ds)
        self.lengths = [int(ds.shape[0]) for ds in self._data]
        if sum(ds.size for ds in self._data) <= self.IN_MEMORY_BYTES:
            self._data = [ds[()] for ds in self._data]

    def scan(self, i: int) -> np.ndarray:
        return np.asarray(self._data[i][()])  # (N, h, w) uint8

    def gather(self, scan_idx: np.ndarray, frame_idx: np.ndarray) -> np.ndarray:
        """Frames ``(len(scan_idx), h, w)`` uint8 for the given (scan, frame) pairs."""
        return np.stack([self._data[s][f] for s, f in zip(scan_idx.tolist(), frame_idx.tolist())])

    def close(self) -> None:
        self._cache.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


# --------------------------------------------------------------------------- training
def _triplet_batch(model: nn.Module, source: CacheFrames, triplets: np.ndarray, margin: float):
    """Per-triplet loss and correctness (d_ap < d_an) for rows (scan, a, p, n)."""
    b = len(triplets)
    s = np.concatenate([triplets[:, 0]] * 3)
    f = np.concatenate([triplets[:, 1], triplets[:, 2], triplets[:, 3]])
    device = next(model.parameters()).device
    e = model(frames_to_tensor(source.gather(s, f), device))  # (3B, E)
    e_a, e_p, e_n = e[:b], e[b : 2 * b], e[2 * b :]
    loss = triplet_loss(e_a, e_p, e_n, margin, reduce=False)  # (B,)
    correct = (e_a - e_p).pow(2).sum(1) < (e_a - e_n).pow(2).sum(1)  # (B,)
    return loss, correct


@torch.no_grad()
def evaluate_triplets(model: nn.Module, source: CacheFrames, triplets: np.ndarray, margin: float, batch: int = 256):
    """Mean triplet loss and triplet accuracy of fixed triplets (eval mode)."""
    was_training = model.training
    model.eval()
    losses, correct = [], []
    for i in range(0, len(triplets), batch):
        loss, c = _triplet_batch(model, source, triplets[i : i + batch], margin)
        losses.append(loss)
        correct.append(c)
    model.train(was_training)
    return float(torch.cat(losses).mean()), float(torch.cat(correct).float().mean())


def train_encoder(
    source: CacheFrames,
    cfg: ContrastiveConfig,
    val_source: CacheFrames | None = None,
    on_step: Callable[[dict], None] | None = None,
    device: torch.device | str = "cpu",
) -> tuple[FrameEncoder, list[dict]]:
    """Train f_phi for ``cfg.steps`` steps of ``cfg.batch_size`` triplets; same seed => same weights.

    Returns the encoder (eval mode) and one history row per step: ``step, loss, active_frac``
    (share of triplets with a non-zero loss), ``triplet_acc`` and, at evaluation steps, ``val_loss``
    and ``val_triplet_acc`` on fixed held-out triplets (NaN elsewhere). The encoder is returned on
    the CPU whatever ``device`` trained it (bitwise reproducibility is promised on the CPU only).
    """
    seed_everything(cfg.seed)
    rng = np.random.default_rng(cfg.seed)
    model = FrameEncoder(cfg.embedding_dim, cfg.width).to(device)
    opt = torch.optim.AdamW(model.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    val_triplets = None
    if val_source is not None:
        val_triplets = sample_triplets(
            val_source.lengths, cfg.eval_triplets, cfg.delta, cfg.delta_neg, np.random.default_rng(cfg.seed + 1)
        )
    history = []
    model.train()
    for step in range(1, cfg.steps + 1):
        triplets = sample_triplets(source.lengths, cfg.batch_size, cfg.delta, cfg.delta_neg, rng)
        loss_each, correct = _triplet_batch(model, source, triplets, cfg.margin)
        loss = loss_each.mean()
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        row = {
            "step": step,
            "loss": float(loss.detach()),
            "active_frac": float((loss_each > 0).float().mean()),
            "triplet_acc": float(correct.float().mean()),
            "val_loss": math.nan,
            "val_triplet_acc": math.nan,
        }
        is_eval = step == cfg.steps or (cfg.eval_every > 0 and step % cfg.eval_every == 0)
        if val_triplets is not None and is_eval:
            row["val_loss"], row["val_triplet_acc"] = evaluate_triplets(model, val_source, val_triplets, cfg.margin)
        history.append(row)
        if on_step is not None:
            on_step(row)
    model.eval()
    return model.cpu(), history


# --------------------------------------------------------------------------- save / load / embed
def save_encoder(
    path: str | os.PathLike, model: FrameEncoder, cfg: ContrastiveConfig, image_size, extra: dict | None = None
) -> None:
    """State dict + config, loadable with ``torch.load(path, weights_only=True)``."""
    ckpt = {
        "state_dict": model.state_dict(),
        "encoder": {"embedding_dim": model.embedding_dim, "width": model.width},
        "contrastive": asdict(cfg),
        "image_size": [int(v) for v in image_size],
        "extra": dict(extra or {}),
    }
    with atomic_path(path) as tmp:
        torch.save(ckpt, tmp)


def load_encoder(path: str | os.PathLike) -> tuple[FrameEncoder, dict]:
    """The encoder (eval mode) and its checkpoint dict."""
    try:
        ckpt = torch.load(path, map_location="cpu", weights_only=True)
        model = FrameEncoder(**ckpt["encoder"])
        model.load_state_dict(ckpt["state_dict"])
    except (OSError, KeyError, RuntimeError, TypeError) as exc:
        raise DataError(
            f"{path}: not a frame-encoder checkpoint ({type(exc).__name__}: {exc})".splitlines()[0]
        ) from exc
    model.eval()
    return model, ckpt


@torch.no_grad()
def embed_frames(model: nn.Module, frames: np.ndarray, batch_size: int = 256) -> np.ndarray:
    """Embeddings of every frame: uint8 ``(N, h, w)`` -> float32 ``(N, E)``, unit rows (on the model's device)."""
    model.eval()
    device = next(model.parameters()).device
    out = [model(frames_to_tensor(frames[i : i + batch_size], device)).cpu() for i in range(0, len(frames), batch_size)]
    return torch.cat(out).numpy().astype(np.float32) if out else np.zeros((0, model.embedding_dim), np.float32)


def embed_cache(encoder_path, cache_path, out_path, threads: int = 1, device: str = "cpu") -> dict:
    """Rule ``embed_frames``: ``/scans/<key>/embedding`` float32 ``[N, E]`` for every scan of a cache."""
    set_threads(threads)
    model, ckpt = load_encoder(encoder_path)
    model.to(resolve_device(device))
    with CacheFrames(cache_path) as source:
        if list(source.image_size) != list(ckpt["image_size"]):
            raise DataError(
                f"{cache_path}: frames are {list(source.image_size)} px, the encoder was trained on {ckpt['image_size']}"
            )
        with atomic_path(out_path) as tmp, h5py.File(tmp, "w") as dst:
            dst.attrs["embedding_dim"] = model.embedding_dim
            dst.attrs["encoder_config_hash"] = config_hash(ckpt["contrastive"])
            dst.attrs["split"] = source.split
            grp = dst.create_group("scans")
            for i, key in enumerate(source.keys):
                emb = embed_frames(model, source.scan(i))  # (N, E)
                grp.create_group(key).create_dataset("embedding", data=emb)
    return {"n_scans": len(source.keys), "n_frames": int(sum(source.lengths))}


def pretrain_contrastive(
    train_cache,
    encoder_path,
    curve_path,
    contrastive_cfg: Mapping[str, Any] | None,
    *,
    val_cache=None,
    threads: int = 1,
    tracking_cfg: Mapping[str, Any] | None = None,
    run_config: Mapping[str, Any] | None = None,
    dataset: str = "unknown",
    device: str = "cpu",
) -> dict:
    """Rule ``pretrain_contrastive``: train f_phi on the train split, save it and its loss curve.

    ``contrastive_cfg`` is config section ``contrastive``. The loss curve (one row per step) goes to
    ``curve_path`` (CSV) and, step by step, to MLflow when ``tracking_cfg`` (section ``tracking``)
    is given; ``run_config`` (the whole config) is what the run is tagged and parametrised with.
    """
    set_threads(threads)
    cfg = ContrastiveConfig.from_dict(contrastive_cfg)
    torch_device = resolve_device(device)
    t0 = time.perf_counter()
    with tracked_run(
        tracking_cfg,
        run_name="pretrain_contrastive",
        rule="pretrain_contrastive",
        stage="priors",
        dataset=dataset,
        config=run_config if run_config is not None else {"contrastive": asdict(cfg)},
        seed=cfg.seed,
        params={"contrastive_resolved": asdict(cfg)},
    ) as run:

        def log_step(row):
            run.log_metrics({k: v for k, v in row.items() if k != "step" and not math.isnan(v)}, step=row["step"])

        with CacheFrames(train_cache) as source:
            val = CacheFrames(val_cache) if val_cache is not None else None
            try:
                model, history = train_encoder(source, cfg, val_source=val, on_step=log_step, device=torch_device)
            finally:
                if val is not None:
                    val.close()
            image_size = source.image_size
        seconds = time.perf_counter() - t0
        last = history[-10:]
        summary = {
            "steps": cfg.steps,
            "device": str(torch_device),
            "seconds": round(seconds, 2),
            "loss_first10": float(np.mean([r["loss"] for r in history[:10]])),
            "loss_last10": float(np.mean([r["loss"] for r in last])),
            "triplet_acc_last10": float(np.mean([r["triplet_acc"] for r in last])),
            "val_loss": history[-1]["val_loss"],
            "val_triplet_acc": history[-1]["val_triplet_acc"],
        }
        save_encoder(encoder_path, model, cfg, image_size, extra=summary)
        write_curve(curve_path, history)
        run.log_artifact(curve_path)
        run.log_dict(summary, "summary.json")
    print(f"pretrain_contrastive: {summary}", file=sys.stderr)
    return summary


def write_curve(path, history: list[dict]) -> None:
    """Loss curve CSV, one row per step (``val_*`` empty where not evaluated)."""
    cols = ["step", "loss", "active_frac", "triplet_acc", "val_loss", "val_triplet_acc"]
    with atomic_path(path) as tmp, open(tmp, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(cols)
        for row in history:
            w.writerow(["" if isinstance(row[c], float) and math.isnan(row[c]) else row[c] for c in cols])
