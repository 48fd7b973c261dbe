"""Windows of consecutive frames over the preprocessed cache, with their flow, contrastive
embeddings, DBSCAN groups and ground-truth local transforms (file formats: docs/design.md).

``load_split`` reads one split (cache + optional flow / embedding / group files, checked against
each other) into :class:`SplitData`; :class:`WindowDataset` cuts it into windows of T frames:

    frames       float32 (T, h, w) in [0, 1]
    flow         float32 (T-1, 2, h, w) pixels          (if a flow file is given; (T-1, 4, h, w) with
                 a flow context C: channels 2-3 the mean flow of the C pairs ending at each pair,
                 read from before the window, ``priors.flow.with_flow_context``)
    embedding    float32 (T, E)                          (if an embedding file is given)
    group        int64   (T,)                            (if a group file is given)
    local        float32 (T-1, 4, 4)  T_{t-1<-t}, image mm
    local_params float32 (T-1, 6)     its 6-DoF (ZYX rad, mm)

so that ``torch.utils.data.default_collate`` gives the model's batch (``[B, T, ...]``). The
trainer's windows keep frames uint8 and a pair's flow float16, as stored (``convert=False``), and
``convert_batch`` converts the batch on the training device.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import h5py
import numpy as np
import torch

from ultrasodm.core.errors import ConfigError, DataError
from ultrasodm.data.lazy import LazyH5Dataset
from ultrasodm.data.preprocess import open_cache
from ultrasodm.models.variants import needs_flow, needs_priors
from ultrasodm.priors.flow import window_flow


@dataclass(frozen=True)
class SplitFiles:
    """The files of one split that a variant reads (None: not used by that variant)."""

    cache: str
    flow: str | None = None
    embedding: str | None = None
    group: str | None = None
    flow_context: int = 0  # pairs of causal flow context appended to each pair's flow (0: none)
    scan_positions: bool = False  # windows carry their first pair ("start"): architecture.time_positions scan

    @classmethod
    def from_inputs(cls, inputs, split: str) -> "SplitFiles":
        """The files of ``split`` among a rule's inputs keyed ``{split}_cache``, ``{split}_flow``,
        ``{split}_embedding``, ``{split}_group`` (``ultrasodm.models.variants.variant_inputs``)."""
        get = inputs.get
        return cls(inputs[f"{split}_cache"], get(f"{split}_flow"), get(f"{split}_embedding"), get(f"{split}_group"))

    def for_spec(self, spec) -> "SplitFiles":
        """Only the inputs variant ``spec`` reads; a file it needs but lacks is a ConfigError (not zeros)."""
        flow, priors = needs_flow(spec), needs_priors(spec)
        if flow and self.flow is None:
            raise ConfigError(f"variant {spec['name']} uses optical flow but no flow file was given")
        if priors and (self.embedding is None or self.group is None):
            raise ConfigError(f"variant {spec['name']} uses contrastive priors but no embedding/group file was given")
        return SplitFiles(
            self.cache,
            self.flow if flow else None,
            self.embedding if priors else None,
            self.group if priors else None,
            flow_context_pairs(spec),
            scan_positions(spec),
        )


def flow_context_pairs(spec) -> int:
    """The flow context (pairs) a variant's model reads: ``architecture.flow_context`` for variants
    with optical flow, else 0."""
    return int(spec.get("architecture", {}).get("flow_context", 0) or 0) if needs_flow(spec) else 0


def scan_positions(spec) -> bool:
    """Whether a variant's network times each pair by its place in the scan (its windows then carry
    their first pair, ``start``): ``architecture.time_positions: scan``."""
    return spec.get("architecture", {}).get("time_positions", "window") == "scan"


@dataclass
class Scan:
    key: str
    n_frames: int
    arrays: dict = field(repr=False)  # name -> numpy array (in memory) or LazyH5Dataset (lazy)

    def read(self, name: str, start: int = 0, stop: int | None = None) -> np.ndarray:
        return np.asarray(self.arrays[name][start:stop])

    def loaded(self) -> "Scan":
        """This scan with every array read into memory: a job that goes through a lazily opened
        split (``load_split(..., in_memory=False)``) scan by scan holds one scan at a time."""
        return Scan(self.key, self.n_frames, {name: np.asarray(a[()]) for name, a in self.arrays.items()})


@dataclass
class SplitData:
    scans: list[Scan]
    attrs: dict  # cache root attributes (image_size, orig_size, S_orig, S_model, ...)
    has: dict  # which optional inputs are present: flow / embedding / group; flow_context (pairs)
    embedding_dim: int | None

    def all_local_params(self) -> np.ndarray:
        """Every ground-truth local 6-DoF of the split: (sum N-1, 6) float64."""
        return np.concatenate([s.read("local_params") for s in self.scans], axis=0)


def _scan_group(f: h5py.File, path: str) -> h5py.Group:
    if "scans" not in f:
        raise DataError(f"{path}: no /scans group")
    return f["scans"]


def load_split(files: SplitFiles, in_memory: bool = True) -> SplitData:
    """Read (or, with ``in_memory=False``, open for lazy slicing) one split; check that its files
    agree scan by scan (same keys, N-1 flows, N embeddings and groups, one embedding size)."""
    cache = open_cache(files.cache)  # checks the cache's root attributes
    handles: list = [cache]

    def open_h5(p):
        if not Path(p).exists():
            raise DataError(f"{p}: file not found")
        try:
            h = h5py.File(p, "r")
        except OSError as exc:
            raise DataError(f"{p}: cannot open HDF5 file ({exc})") from None
        handles.append(h)
        return h

    attrs = {
        "image_size": cache.image_size,
        "orig_size": cache.orig_size,
        "S_orig": cache.S_orig,
        "S_model": cache.S_model,
        "split": cache.split,
        "dataset": cache.dataset,
    }
    optional = {"flow": files.flow, "embedding": files.embedding, "group": files.group}
    opened = {name: (open_h5(p), p) for name, p in optional.items() if p is not None}
    scans: list[Scan] = []
    embedding_dim = None
    for key in cache.keys:
        arrays = {name: cache.dataset_of(key, name) for name in ("frames", "local", "local_params")}
        n = int(arrays["frames"].shape[0])
        if n < 2:
            raise DataError(f"{files.cache}: scan {key} has {n} frame(s); at least 2 are needed")
        if arrays["local_params"].shape != (n - 1, 6) or arrays["local"].shape != (n - 1, 4, 4):
            raise DataError(
                f"{files.cache}: scan {key} has {n} frames but local {arrays['local'].shape} / "
                f"local_params {arrays['local_params'].shape} (expected {n - 1} rows)"
            )
        for name, (h, p) in opened.items():
            grp = _scan_group(h, p)
            if key not in grp or name not in grp[key]:
                raise DataError(f"{p}: scan {key} (in {files.cache}) has no {name!r} dataset")
            ds = grp[key][name]
            expected = {"flow": n - 1, "embedding": n, "group": n}[name]
            if ds.shape[0] != expected:
                raise DataError(f"{p}: scan {key} {name} has {ds.shape[0]} rows, expected {expected} ({n} frames)")
            if name == "flow" and tuple(ds.shape[1:]) != (2, *arrays["frames"].shape[1:]):
                raise DataError(
                    f"{p}: scan {key} flow has shape {ds.shape}, expected "
                    f"[{n - 1},2,{arrays['frames'].shape[1]},{arrays['frames'].shape[2]}]"
                )
            if name == "embedding":
                if ds.ndim != 2 or (embedding_dim is not None and ds.shape[1] != embedding_dim):
                    raise DataError(f"{p}: scan {key} embedding has shape {ds.shape}, others [N,{embedding_dim}]")
                embedding_dim = int(ds.shape[1])
            arrays[name] = ds
        # in memory, or a lazy view that each process (a DataLoader worker too) opens for itself
        arrays = {k: v[()] if in_memory else LazyH5Dataset.of(v) for k, v in arrays.items()}
        scans.append(Scan(key, n, arrays))
    for h in handles:
        h.close()
    if not scans:
        raise DataError(f"{files.cache}: no scans")
    has = {k: k in opened for k in optional}
    has["flow_context"] = int(files.flow_context) if has["flow"] else 0
    has["scan_positions"] = bool(files.scan_positions)
    return SplitData(scans, attrs, has, embedding_dim)


def scan_window(scan: Scan, start: int, T: int, has: dict, convert: bool = True) -> dict[str, torch.Tensor]:
    """One window of T frames starting at ``start`` (see the module docstring for the fields).

    ``convert=False`` leaves the frames uint8 and a pair's flow float16, as stored: a quarter and
    a half of the bytes for a DataLoader to pass, converted by ``convert_batch`` where the batch is
    used (on the GPU, in training). ``convert_batch`` of such a batch equals the converted batch."""
    stop = start + T
    frames = scan.read("frames", start, stop)
    item = {
        "frames": torch.from_numpy(frames.astype(np.float32) / 255.0 if convert else frames),
        "local": torch.from_numpy(scan.read("local", start, stop - 1).astype(np.float32)),
        "local_params": torch.from_numpy(scan.read("local_params", start, stop - 1).astype(np.float32)),
    }
    if has.get("flow"):
        # each pair's flow [and the mean flow of the context pairs ending at it, float32 always]
        context = has.get("flow_context", 0)
        stored = not convert and not context
        flow = (
            scan.read("flow", start, stop - 1) if stored else window_flow(scan.arrays["flow"], start, stop - 1, context)
        )
        item["flow"] = torch.from_numpy(flow)
    if has.get("embedding"):
        item["embedding"] = torch.from_numpy(scan.read("embedding", start, stop).astype(np.float32))
    if has.get("group"):
        item["group"] = torch.from_numpy(scan.read("group", start, stop).astype(np.int64))
    if has.get("scan_positions"):  # the window's first pair, for a network timing pairs in the scan
        item["start"] = torch.tensor(start, dtype=torch.int64)
    return item


def convert_batch(batch: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    """A batch as the model reads it: uint8 frames to float32 / 255 and float16 flow to float32
    (windows of ``scan_window(..., convert=False)``; a converted batch is returned as it is)."""
    out = dict(batch)
    if out["frames"].dtype == torch.uint8:
        out["frames"] = out["frames"].to(torch.float32) / 255.0
    if "flow" in out and out["flow"].dtype == torch.float16:
        out["flow"] = out["flow"].to(torch.float32)
    return out


def window_loader(
    dataset: "WindowDataset", batch_size: int, order: list[int], num_workers: int = 0, pin_memory: bool = False
) -> torch.utils.data.DataLoader:
    """The trainer's DataLoader: ``batch_size`` windows a step in the given ``order``
    (``epoch_order``), read by ``num_workers`` worker processes (0: the caller's own)."""
    return torch.utils.data.DataLoader(
        dataset, batch_size=batch_size, sampler=order, num_workers=num_workers, pin_memory=pin_memory
    )


class WindowDataset(torch.utils.data.Dataset):
    """All windows of ``window`` consecutive frames (every ``stride`` frames) of a split.

    ``set_window`` changes T in place (the curriculum); scans shorter than T contribute nothing.
    ``convert=False``: windows as stored (``scan_window``), for ``convert_batch`` to convert.
    """

    def __init__(self, data: SplitData, window: int, stride: int = 1, convert: bool = True):
        self.data = data
        self.stride = int(stride)
        self.convert = bool(convert)
        self.set_window(window)

    def set_window(self, window: int) -> None:
        if window < 2:
            raise ValueError(f"a window needs at least 2 frames, got {window}")
        self.window = int(window)
        self.index = [
            (si, start)
            for si, scan in enumerate(self.data.scans)
            for start in range(0, scan.n_frames - self.window + 1, self.stride)
        ]
        if not self.index:
            longest = max(s.n_frames for s in self.data.scans)
            raise DataError(f"no scan has {self.window} frames (longest: {longest})")

    def __len__(self) -> int:
        return len(self.index)

    def __getitem__(self, i: int) -> dict[str, torch.Tensor]:
        si, start = self.index[i]
        return scan_window(self.data.scans[si], start, self.window, self.data.has, self.convert)


def evenly_spaced(n_items: int, count: int) -> list[int]:
    """``count`` indices spread evenly over ``range(n_items)`` (all of them if fewer)."""
    if count >= n_items:
        return list(range(n_items))
    return [int(round(x)) for x in np.linspace(0, n_items - 1, count)]


def epoch_order(n_items: int, count: int, seed: int, epoch: int) -> list[int]:
    """The sample order of one epoch: ``count`` indices from a permutation seeded by (seed, epoch)
    (permutations are chained if ``count`` > ``n_items``). A pure function of its arguments, so a
    resumed run draws exactly the batches the uninterrupted run would have."""
    rng = np.random.default_rng([int(seed), int(epoch)])
    reps = -(-count // n_items)
    return np.concatenate([rng.permutation(n_items) for _ in range(reps)])[:count].tolist()
