"""HDF5 datasets read lazily, safe to hand to DataLoader worker processes.

An h5py handle must not cross a process boundary: a worker forked from the trainer that slices the
parent's open file shares HDF5's state with it, and a spawned worker cannot unpickle it at all.
``LazyH5Dataset`` holds only the file's path and the dataset's name, and each process opens the
file for itself on its first read (one handle per file and process, shared by the file's
datasets). Under ``training.in_memory: false`` this is what lets ``training.num_workers > 0`` read
the training windows in parallel instead of in the trainer's main process.
"""

from __future__ import annotations

import os
from typing import Any

import h5py
import numpy as np

# (process id, path) -> that process's read handle and the (inode, mtime) of the file it opened
_FILES: dict[tuple[int, str], tuple[h5py.File, tuple[int, int]]] = {}


def _file(path: str) -> h5py.File:
    """This process's read handle of ``path``, opened again when the file was replaced since."""
    stat = os.stat(path)
    version = (stat.st_ino, stat.st_mtime_ns)
    key = (os.getpid(), path)
    entry = _FILES.get(key)
    if entry is None or not entry[0].id.valid or entry[1] != version:
        if entry is not None and entry[0].id.valid:
            entry[0].close()
        entry = _FILES[key] = (h5py.File(path, "r"), version)
    return entry[0]


class LazyH5Dataset:
    """A read-only view of one HDF5 dataset: ``shape``, ``dtype``, ``len`` and numpy-style slicing,
    each slice read from the file by the process that asks for it."""

    def __init__(self, path: str | os.PathLike, name: str, shape: tuple[int, ...], dtype: np.dtype):
        self.path = os.fspath(path)
        self.name = name
        self.shape = tuple(int(n) for n in shape)
        self.dtype = np.dtype(dtype)

    @classmethod
    def of(cls, dataset: h5py.Dataset) -> "LazyH5Dataset":
        """The lazy view of an open dataset (its file's path and its name in the file)."""
        return cls(dataset.file.filename, dataset.name, dataset.shape, dataset.dtype)

    def __getitem__(self, index: Any) -> np.ndarray:
        return _file(self.path)[self.name][index]

    def __len__(self) -> int:
        return self.shape[0]

    def __array__(self, dtype=None, copy=None) -> np.ndarray:
        """The whole dataset, read now (``np.asarray``)."""
        whole = self[()]
        return whole if dtype is None else whole.astype(dtype, copy=False)

    @property
    def ndim(self) -> int:
        return len(self.shape)

    def __repr__(self) -> str:
        return f"LazyH5Dataset({self.path!r}, {self.name!r}, shape={self.shape}, dtype={self.dtype})"
