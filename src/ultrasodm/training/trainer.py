"""The resumable training loop of every network variant.

- AdamW (lr, weight decay from ``training``; a variant's own ``lr`` wins), a per-step warm-up +
  cosine schedule (or the authors' plateau schedule, stepped per epoch on the validation loss),
  global gradient clipping.
- Curriculum: the window grows linearly from ``curriculum.start`` to ``curriculum.end`` frames
  over the epochs (the paper's 3 -> 7).
- Fixed step counts: ``epochs x steps_per_epoch`` optimiser steps of ``batch_size`` windows, or,
  with dynamic batching (``batch_frames``), of ``batch_frames // T`` windows of the epoch's length T:
  the same number of frames per step whatever the curriculum length, so the short early windows fill
  a GPU as well as the long ones. A frame budget, not an out-of-memory back-off: the batch sizes, and
  so the numbers, depend on the config only, never on the machine.
  The windows of epoch e are a permutation seeded by (seed, e) (``data.epoch_order``).
- A checkpoint after every epoch (atomic write): model, optimiser, scheduler, the RNG states of
  torch / numpy / python, the epoch reached and the metric history. A job killed at any moment and
  started again resumes from the last finished epoch and ends with the same weights as an
  uninterrupted run (same seed, same machine, CPU). A checkpoint written under another config is
  ignored (its config hash differs).
- On CUDA only: bfloat16 autocast (``mixed_precision``) and recomputation of the encoder in the
  backward pass (``gradient_checkpointing``).
- The ``constant_motion`` kind (the Linear row) has no network: its "training" is the mean of the
  training set's local transforms, which every network also uses to standardise its outputs.
"""

from __future__ import annotations

import math
import random
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Mapping

import numpy as np
import torch
from tqdm import tqdm

from ultrasodm.core.utils import atomic_path, config_hash, peak_rss_mb, resolve_device, seed_everything, write_json
from ultrasodm.core.windows import parse_window
from ultrasodm.models.registry import build_from_spec, count_parameters, model_record
from ultrasodm.models.variants import variant_spec, variant_training
from ultrasodm.training.data import (
    SplitData,
    SplitFiles,
    WindowDataset,
    convert_batch,
    epoch_order,
    evenly_spaced,
    load_split,
    window_loader,
)
from ultrasodm.training.losses import PoseLoss, lever_arm_mm, loss_points_mm
from ultrasodm.uncertainty.weighting import uncertainty_weights

CHECKPOINT_FORMAT = "ultrasodm-checkpoint/1"


# --------------------------------------------------------------------------- small pure helpers
def curriculum_window(epoch: int, epochs: int, start: int, end: int) -> int:
    """Window length (frames) of ``epoch`` (0-based): linear from ``start`` to ``end``."""
    if epochs <= 1:
        return int(end)
    return int(round(start + (end - start) * epoch / (epochs - 1)))


def windows_per_step(tc: Mapping[str, Any], window: int) -> int:
    """Windows per optimiser step at window length ``window``: ``batch_frames // window`` (at least
    2, the loss's correlation term needs two windows) under dynamic batching, else ``batch_size``."""
    if tc.get("batch_frames"):
        return max(2, int(tc["batch_frames"]) // int(window))
    return int(tc["batch_size"])


def cosine_factor(step: int, total: int, warmup: int, min_ratio: float) -> float:
    """lr / peak lr at ``step``: linear warm-up over ``warmup`` steps, then cosine to ``min_ratio``."""
    if warmup > 0 and step < warmup:
        return (step + 1) / warmup
    span = max(1, total - warmup)
    progress = min(1.0, (step - warmup) / span)
    return min_ratio + (1 - min_ratio) * 0.5 * (1 + math.cos(math.pi * progress))


def target_stats(data: SplitData) -> tuple[np.ndarray, np.ndarray]:
    """Per-component mean and SD of the split's local 6-DoF parameters."""
    p = data.all_local_params()
    return p.mean(axis=0), p.std(axis=0)


def rng_state() -> dict:
    """RNG states of torch (CPU, CUDA), numpy's global generator and python, as plain types."""
    np_state = np.random.get_state(legacy=False)
    py_version, py_internal, py_gauss = random.getstate()
    return {
        "torch": torch.get_rng_state(),
        "cuda": torch.cuda.get_rng_state_all() if torch.cuda.is_available() else [],
        "numpy_key": torch.from_numpy(np_state["state"]["key"].astype(np.int64)),
        "numpy_pos": int(np_state["state"]["pos"]),
        "numpy_has_gauss": int(np_state["has_gauss"]),
        "numpy_gauss": float(np_state["gauss"]),
        "python": [py_version, list(py_internal), py_gauss],
    }


def set_rng_state(state: Mapping[str, Any]) -> None:
    torch.set_rng_state(state["torch"])
    if state["cuda"] and torch.cuda.is_available():
        torch.cuda.set_rng_state_all(state["cuda"])
    np.random.set_state(
        {
            "bit_generator": "MT19937",
            "state": {"key": state["numpy_key"].numpy().astype(np.uint32), "pos": state["numpy_pos"]},
            "has_gauss": state["numpy_has_gauss"],
            "gauss": state["numpy_gauss"],
        }
    )
    version, internal, gauss = state["python"]
    random.setstate((version, tuple(internal), gauss))


def _to_device(batch: Mapping[str, torch.Tensor], device: torch.device) -> dict:
    """The batch on ``device``, converted there: the loader passes frames and flow as stored
    (uint8, float16), so the conversion to float32 runs on the GPU, not in the input processes."""
    return convert_batch({k: v.to(device, non_blocking=True) for k, v in batch.items()})


# --------------------------------------------------------------------------- the loop
def _make_optimizer(model: torch.nn.Module, tc: Mapping[str, Any], total_steps: int, lr: float):
    """AdamW at peak rate ``lr`` and its schedule: per-step warm-up + cosine (or constant), or
    per-epoch plateau."""
    optimizer = torch.optim.AdamW(model.parameters(), lr=lr, weight_decay=tc["weight_decay"])
    if tc["schedule"] == "plateau":
        return optimizer, torch.optim.lr_scheduler.ReduceLROnPlateau(
            optimizer, factor=tc["plateau_factor"], patience=tc["plateau_patience"]
        )
    warm, floor = tc["warmup_steps"], tc["min_lr_ratio"]
    if tc["schedule"] == "cosine":
        factor: Callable[[int], float] = lambda s: cosine_factor(s, total_steps, warm, floor)  # noqa: E731
    else:
        factor = lambda s: 1.0  # noqa: E731
    return optimizer, torch.optim.lr_scheduler.LambdaLR(optimizer, factor)


def _per_epoch(scheduler) -> bool:
    return isinstance(scheduler, torch.optim.lr_scheduler.ReduceLROnPlateau)


@dataclass
class _Loop:
    """Everything one optimiser step needs."""

    model: torch.nn.Module
    criterion: PoseLoss
    optimizer: torch.optim.Optimizer
    scheduler: Any
    device: torch.device
    amp: bool
    scale: torch.Tensor  # (6,) training-set SD of the parameters
    grad_clip: float
    weighting: Callable | None = None  # (batch, step) -> (B, T-1) loss weights

    def step(self, batch: dict, step: int) -> dict[str, float]:
        weights = self.weighting(batch, step) if self.weighting is not None else None
        with torch.autocast(device_type=self.device.type, dtype=torch.bfloat16, enabled=self.amp):
            out = self.model(batch)
        terms = self.criterion(out, batch, weights=weights, scale=self.scale)
        self.optimizer.zero_grad(set_to_none=True)
        terms["total"].backward()
        grad_norm = torch.nn.utils.clip_grad_norm_(self.model.parameters(), self.grad_clip)
        self.optimizer.step()
        if not _per_epoch(self.scheduler):
            self.scheduler.step()
        return {**{k: float(v.detach()) for k, v in terms.items()}, "grad_norm": float(grad_norm)}


def _train_epoch(loop: _Loop, loader, epoch: int, steps_per_epoch: int, bar) -> tuple[dict, int, float, float]:
    """One epoch; returns (mean of each loss term, windows seen, wall s, CPU s)."""
    loop.model.train()
    sums: dict[str, float] = {}
    n_windows = 0
    t0, c0 = time.perf_counter(), time.process_time()
    for k, batch in enumerate(loader):
        batch = _to_device(batch, loop.device)
        terms = loop.step(batch, epoch * steps_per_epoch + k)
        for name, v in terms.items():
            sums[name] = sums.get(name, 0.0) + v
        n_windows += batch["frames"].shape[0]
        bar.update(1)
        bar.set_postfix(loss=f"{terms['total']:.3g}", T=batch["frames"].shape[1], refresh=False)
    # CPU time too: what the run costs on a machine that others share
    return (
        {n: v / steps_per_epoch for n, v in sums.items()},
        n_windows,
        time.perf_counter() - t0,
        time.process_time() - c0,
    )


def _uncertainty_weighting(cfg: Mapping, spec: Mapping, model, seed: int):
    """(batch, step) -> per-pair loss weights from MC-dropout (ultrasodm.uncertainty.weighting), or None."""
    if not spec["uncertainty_weighting"]:
        return None

    wcfg = cfg["uncertainty"]["weighting"]
    return lambda batch, step: uncertainty_weights(  # its own seed per step: the loop's RNG is untouched
        model, batch, wcfg["passes"], seed=seed * 1_000_003 + step, s0=wcfg["s0"]
    )


def train_variant(
    cfg: Mapping[str, Any],
    variant: str,
    seed: int,
    train_files: SplitFiles,
    val_files: SplitFiles,
    model_out: str | Path,
    stats_out: str | Path | None = None,
    *,
    checkpoint_path: str | Path | None = None,
    tracker=None,
    stop_after_epochs: int | None = None,
    progress: bool = True,
) -> dict:
    """Train variant ``variant`` with ``seed``; write ``model_out`` (model.pt) and ``stats_out``.

    ``checkpoint_path`` (default: ``checkpoint.pt`` beside ``model_out``) holds the per-epoch state;
    it is resumed from when it matches this config and removed when training ends.
    ``stop_after_epochs``: leave after that many epochs of this invocation (with the checkpoint
    written, no model.pt) - for job time limits; call again to continue. ``tracker``: an
    ``ultrasodm.core.tracking.RunTracker`` (or None) for per-epoch metrics. Returns the training stats
    (also written to ``stats_out``), with the per-epoch ``history``.
    """
    wall_start = time.perf_counter()
    tc = variant_training(cfg, variant)  # the shared settings with the variant's own window and batch
    spec = variant_spec(cfg, variant)
    lr = spec.get("lr", tc["lr"])  # the variant's own peak rate, else the shared one
    device = resolve_device(cfg.get("device", "cpu"))
    seed_everything(seed)
    torch.use_deterministic_algorithms(True, warn_only=True)

    train_data = load_split(train_files.for_spec(spec), in_memory=tc["in_memory"])
    mean, scale = target_stats(train_data)
    E = train_data.embedding_dim
    model = build_from_spec(spec, E)  # the first random numbers drawn after seeding: the weights
    model.set_target_stats(mean, scale)
    model.to(device)
    n_params = count_parameters(model)
    # What the weights depend on (training.predict does not change them): a checkpoint resumes only
    # under the same hash, so changing the prediction stride never discards a half-finished training.
    run_hash = config_hash(
        {"training": {k: v for k, v in tc.items() if k != "predict"}, "spec": spec, "seed": seed, "device": str(device)}
    )
    cur = tc["curriculum"]
    stats: dict[str, Any] = {
        "variant": variant,
        "seed": int(seed),
        "device": str(device),
        "threads": torch.get_num_threads(),
        "n_parameters": n_params["total"],
        "n_trainable": n_params["trainable"],
        "config_hash": run_hash,
    }
    if tracker is not None:
        # the rate it trained at, beside config.training.lr, which a variant's own rate overrides
        tracker.log_params({"variant_spec": spec, "n_parameters": n_params["total"], "lr": lr})
    # the model resolution goes with the weights: `ultrasodm predict` then needs no --image-size
    image_size = [int(v) for v in train_data.attrs["image_size"]]
    save = lambda epochs_done: _save_model(  # noqa: E731
        model_out,
        model,
        spec,
        E,
        mean,
        scale,
        run_hash,
        epochs_done=epochs_done,
        window=tc["predict"].get("window") or cur["end"],  # the window it predicts with ("scan": whole scans)
        image_size=image_size,
    )

    if spec["model"] == "constant_motion":  # no network: the mean is the whole model
        save(0)
        stats.update(
            train_steps=0,
            train_windows=0,
            train_pairs=0,
            samples_per_s=None,
            pairs_per_s=None,
            resumed_from_epoch=None,
            peak_rss_mb=peak_rss_mb(),
            peak_cuda_mb=None,
            wall_s=time.perf_counter() - wall_start,
            history=[],
        )
        if stats_out is not None:
            write_json(stats_out, stats)
        return stats

    val_data = load_split(val_files.for_spec(spec), in_memory=tc["in_memory"])
    S, orig_size = np.asarray(train_data.attrs["S_orig"]), train_data.attrs["orig_size"]
    epochs, steps_per_epoch = tc["epochs"], tc["steps_per_epoch"]
    optimizer, scheduler = _make_optimizer(model, tc, epochs * steps_per_epoch, lr)
    cuda = device.type == "cuda"
    if cuda and tc["gradient_checkpointing"]:
        model.gradient_checkpointing = True
    loop = _Loop(
        model=model,
        criterion=PoseLoss(spec["loss"], loss_points_mm(S, orig_size), lever_arm_mm(S, orig_size)).to(device),
        optimizer=optimizer,
        scheduler=scheduler,
        device=device,
        amp=cuda and tc["mixed_precision"],
        scale=torch.as_tensor(scale, dtype=torch.float32, device=device).clamp_min(1e-6),
        grad_clip=tc["grad_clip"],
        weighting=_uncertainty_weighting(cfg, spec, model, seed),
    )

    ckpt_path = Path(checkpoint_path) if checkpoint_path else Path(model_out).with_name("checkpoint.pt")
    start_epoch, history = 0, []
    resumed = _load_checkpoint(ckpt_path, run_hash, model, optimizer, scheduler)
    if resumed is not None:
        start_epoch, history = resumed
        print(f"resuming {variant} seed {seed} after epoch {start_epoch}", file=sys.stderr)
        if tracker is not None:
            tracker.set_tags({"resumed_from_epoch": start_epoch})
            for row in history:  # the earlier epochs' curves, so this run shows the whole history
                tracker.log_metrics({k: v for k, v in row.items() if k != "epoch"}, step=row["epoch"])

    train_ds = WindowDataset(train_data, cur["start"], tc["window_stride"], convert=False)  # _to_device converts
    val_ds = WindowDataset(val_data, cur["end"], 1)
    val_batch = _collate([val_ds[i] for i in evenly_spaced(len(val_ds), tc["val_windows"])])
    train_time = train_cpu = 0.0
    windows_seen = pairs_seen = 0
    bar = tqdm(
        total=epochs * steps_per_epoch,
        initial=start_epoch * steps_per_epoch,
        desc=f"{variant} s{seed}",
        file=sys.stderr,
        mininterval=5.0,
        ascii=True,
        disable=not progress,
    )
    for epoch in range(start_epoch, epochs):
        T = curriculum_window(epoch, epochs, cur["start"], cur["end"])
        train_ds.set_window(T)
        bs = windows_per_step(tc, T)
        order = epoch_order(len(train_ds), steps_per_epoch * bs, seed, epoch)
        loader = window_loader(train_ds, bs, order, tc["num_workers"], pin_memory=cuda)
        means, n_windows, wall, cpu = _train_epoch(loop, loader, epoch, steps_per_epoch, bar)
        train_time, train_cpu = train_time + wall, train_cpu + cpu
        windows_seen, pairs_seen = windows_seen + n_windows, pairs_seen + n_windows * (T - 1)
        row = {
            "epoch": epoch + 1,
            "window": T,
            "batch_windows": bs,
            "lr": optimizer.param_groups[0]["lr"],
            "epoch_s": wall,
            "samples_per_s": n_windows / max(wall, 1e-9),
        }
        row.update({f"train_{n}": v for n, v in means.items()})
        row.update({f"val_{n}": v for n, v in _evaluate(loop, val_batch).items()})
        if _per_epoch(scheduler):
            scheduler.step(row["val_total"])
        history.append(row)
        if tracker is not None:
            tracker.log_metrics({k: v for k, v in row.items() if k != "epoch"}, step=epoch + 1)
        print(
            f"epoch {epoch + 1}/{epochs} T={T} train {row['train_total']:.4g} val {row['val_total']:.4g} "
            f"(point {row['val_point']:.4g} mm^2) {row['samples_per_s']:.1f} windows/s",
            file=sys.stderr,
        )
        _save_checkpoint(ckpt_path, run_hash, epoch + 1, model, optimizer, scheduler, history)
        if stop_after_epochs is not None and epoch + 1 - start_epoch >= stop_after_epochs and epoch + 1 < epochs:
            bar.close()
            return {**stats, "stopped_after_epoch": epoch + 1, "history": history}
    bar.close()

    save(epochs)
    stats.update(
        train_steps=epochs * steps_per_epoch,
        train_windows=windows_seen,
        train_pairs=pairs_seen,
        samples_per_s=windows_seen / train_time if train_time > 0 else None,
        pairs_per_s=pairs_seen / train_time if train_time > 0 else None,
        train_s=train_time,
        train_cpu_s=train_cpu,
        samples_per_cpu_s=windows_seen / train_cpu if train_cpu > 0 else None,
        resumed_from_epoch=start_epoch if resumed is not None else None,
        peak_rss_mb=peak_rss_mb(),
        peak_cuda_mb=torch.cuda.max_memory_allocated() / 2**20 if cuda else None,
        wall_s=time.perf_counter() - wall_start,
        history=history,
        final_train_loss=history[-1]["train_total"] if history else None,
        final_val_loss=history[-1]["val_total"] if history else None,
    )
    if stats_out is not None:
        write_json(stats_out, stats)
    if ckpt_path.exists():
        ckpt_path.unlink()  # finished: model.pt is the result; a stale checkpoint would only confuse
    return stats


def _collate(items):
    return torch.utils.data.default_collate(items)


@torch.no_grad()
def _evaluate(loop: _Loop, batch) -> dict[str, float]:
    """Loss terms on the fixed validation windows (eval mode: no dropout; draws no random numbers)."""
    was_training = loop.model.training
    loop.model.eval()
    batch = _to_device(batch, loop.device)
    with torch.autocast(device_type=loop.device.type, dtype=torch.bfloat16, enabled=loop.amp):
        out = loop.model(batch)
    terms = loop.criterion(out, batch, scale=loop.scale)
    loop.model.train(was_training)
    return {k: float(v) for k, v in terms.items()}


def _save_model(path, model, spec, E, mean, scale, run_hash, epochs_done, window, image_size) -> None:
    record = model_record(
        model,
        spec,
        E,
        target_mean=[float(x) for x in mean],
        target_scale=[float(x) for x in scale],
        config_hash=run_hash,
        epochs=epochs_done,
        window=parse_window(window),
        image_size=list(image_size),
    )
    with atomic_path(path) as tmp:
        torch.save(record, tmp)


def _save_checkpoint(path: Path, run_hash, epoch, model, optimizer, scheduler, history) -> None:
    state = {
        "format": CHECKPOINT_FORMAT,
        "config_hash": run_hash,
        "epoch": int(epoch),
        "model": model.state_dict(),
        "optimizer": optimizer.state_dict(),
        "scheduler": scheduler.state_dict(),
        "rng": rng_state(),
        "history": history,
    }
    with atomic_path(path) as tmp:
        torch.save(state, tmp)


def _load_checkpoint(path: Path, run_hash, model, optimizer, scheduler):
    """Restore a matching checkpoint; returns (epochs done, history) or None."""
    if not path.exists():
        return None
    try:
        state = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # unreadable (e.g. from another torch version): start afresh, say why
        print(f"ignoring checkpoint {path}: {type(exc).__name__}: {exc}", file=sys.stderr)
        return None
    if state.get("format") != CHECKPOINT_FORMAT or state.get("config_hash") != run_hash:
        print(f"ignoring checkpoint {path}: written under another configuration", file=sys.stderr)
        return None
    model.load_state_dict(state["model"])
    optimizer.load_state_dict(state["optimizer"])
    scheduler.load_state_dict(state["scheduler"])
    set_rng_state(state["rng"])
    return int(state["epoch"]), list(state["history"])
