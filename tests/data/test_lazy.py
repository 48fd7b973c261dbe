"""Lazy HDF5 views: slices as h5py gives them, and every process reads through its own handle."""

import multiprocessing
import pickle

import h5py
import numpy as np

from ultrasodm.data import lazy
from ultrasodm.data.lazy import LazyH5Dataset


def _write(path):
    values = np.arange(60, dtype=np.float32).reshape(5, 3, 4)
    with h5py.File(path, "w") as f:
        f["scans/a/frames"] = values
    return values


def _read_in_child(view, queue):
    queue.put((view[1:3].tolist(), [pid for pid, _ in lazy._FILES]))


def test_slices_shape_and_whole_array_match_the_file(tmp_path):
    values = _write(tmp_path / "x.h5")
    with h5py.File(tmp_path / "x.h5") as f:
        view = LazyH5Dataset.of(f["scans/a/frames"])
    assert view.shape == (5, 3, 4) and len(view) == 5 and view.ndim == 3 and view.dtype == np.float32
    assert np.array_equal(view[2:4, 1], values[2:4, 1]) and np.array_equal(view[()], values)
    assert np.array_equal(np.asarray(view), values) and np.asarray(view, dtype=np.float64).dtype == np.float64


def test_a_replaced_file_is_read_anew(tmp_path):
    values = _write(tmp_path / "x.h5")
    view = LazyH5Dataset(tmp_path / "x.h5", "/scans/a/frames", values.shape, values.dtype)
    assert view[0, 0, 0] == 0
    with h5py.File(tmp_path / "y.h5", "w") as f:
        f["scans/a/frames"] = values + 1
    (tmp_path / "y.h5").replace(tmp_path / "x.h5")  # a rerun's atomic rename onto the same path
    assert view[0, 0, 0] == 1


def test_a_forked_or_unpickled_view_opens_the_file_in_its_own_process(tmp_path):
    values = _write(tmp_path / "x.h5")
    view = LazyH5Dataset(tmp_path / "x.h5", "/scans/a/frames", values.shape, values.dtype)
    view[0]  # the parent's handle is open before the child starts, as the trainer's is
    queue = multiprocessing.get_context("fork").Queue()
    child = multiprocessing.get_context("fork").Process(
        target=_read_in_child, args=(pickle.loads(pickle.dumps(view)), queue)
    )
    child.start()
    read, pids = queue.get(timeout=60)
    child.join(timeout=60)
    assert np.array_equal(read, values[1:3])
    assert child.pid in pids  # the child read through a handle of its own, not the parent's
