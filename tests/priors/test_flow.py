"""Optical flow: a known shift of a speckle image is recovered; the flow cache follows design.md."""

import json

import cv2
import h5py
import numpy as np
import pytest

from testkit.sweeps import back_and_forth, speckle, write_sweep_cache
from ultrasodm.core.errors import DataError
from ultrasodm.priors.flow import flow_estimator, precompute_flow, scan_flow, with_flow_context


def _shifted_pair(dx, dy, h=64, w=80, seed=0):
    """A speckle frame and the same frame with its content moved by (dx, dy) px (cubic resampling),
    both cropped from a larger image so that no border is invented."""
    big = speckle(2 * h, 2 * w, np.random.default_rng(seed))
    moved = cv2.warpAffine(big, np.float32([[1, 0, dx], [0, 1, dy]]), (2 * w, 2 * h), flags=cv2.INTER_CUBIC)
    crop = (slice(h // 2, h // 2 + h), slice(w // 2, w // 2 + w))
    return np.ascontiguousarray(big[crop]), np.ascontiguousarray(moved[crop])


@pytest.mark.parametrize("method", ["dis", "farneback"])
@pytest.mark.parametrize("shift", [(2.0, 1.0), (-3.0, 2.0), (1.5, -0.5), (0.3, 0.7)])
def test_known_shift_of_speckle_is_recovered(method, shift):
    prev, nxt = _shifted_pair(*shift)
    flow = flow_estimator(method)(prev, nxt)  # (2, h, w)
    assert flow.shape == (2, 64, 80) and flow.dtype == np.float32
    interior = flow[:, 8:-8, 8:-8]
    error = np.abs(interior - np.array(shift)[:, None, None]).mean(axis=(1, 2))  # (2,) px
    assert np.all(error < 0.08), error
    # and the sign convention: content moved by +dx gives flow +dx (channel 0 = x)
    assert np.allclose(np.median(interior, axis=(1, 2)), shift, atol=0.06)


def test_unknown_method_is_rejected():
    with pytest.raises(ValueError, match="flow.method"):
        flow_estimator("tvl1")


def test_scan_flow_shape_and_dtype():
    frames = np.stack([_shifted_pair(0, 0)[0]] * 4)
    flow = scan_flow(frames, flow_estimator("dis"))
    assert flow.shape == (3, 2, 64, 80) and flow.dtype == np.float16
    assert np.abs(flow.astype(np.float32)).max() < 0.05  # identical frames: no motion


def test_precompute_flow_follows_the_contract(tmp_path):
    cache = write_sweep_cache(tmp_path / "cache.h5", n_scans=2, h=32, w=48)
    out = tmp_path / "flow.h5"
    summary = precompute_flow(cache, out, {"method": "dis", "dis_preset": "medium"}, tmp_path / "bench.json")
    n = len(back_and_forth())
    assert summary["n_scans"] == 2 and summary["n_pairs"] == 2 * (n - 1)
    assert json.loads((tmp_path / "bench.json").read_text())["pairs_per_s"] > 0
    with h5py.File(out, "r") as f:
        assert list(f.attrs["image_size"]) == [32, 48] and f.attrs["method"] == "dis"
        keys = sorted(f["scans"])
        assert len(keys) == 2
        flow = f["scans"][keys[0]]["flow"]
        assert flow.shape == (n - 1, 2, 32, 48) and flow.dtype == np.float16 and flow.chunks == (1, 2, 32, 48)
        dx = np.median(flow[:, 0, 6:-6, 6:-6].astype(np.float32), axis=(1, 2))  # (N-1,)
    # The window moves right by 2 px per frame (30 pairs), pauses (8), then moves left (20):
    # the image content moves the other way.
    assert np.allclose(dx[:30], -2.0, atol=0.1)
    assert np.allclose(dx[30:38], 0.0, atol=0.1)
    assert np.allclose(dx[38:], 2.0, atol=0.1)
    assert not list(tmp_path.glob(".*tmp"))  # atomic write left no temporary file


def test_precompute_flow_rejects_a_non_cache(tmp_path):
    bad = tmp_path / "bad.h5"
    with h5py.File(bad, "w") as f:
        f.create_dataset("x", data=[1])
    with pytest.raises(DataError, match="bad.h5"):
        precompute_flow(bad, tmp_path / "flow.h5", {})
    assert not (tmp_path / "flow.h5").exists()


def test_flow_context_is_the_causal_mean_of_the_recent_pairs():
    flows = np.arange(8, dtype=np.float32)[:, None, None, None] * np.ones((8, 2, 3, 4), np.float32)
    out = with_flow_context(flows, 3)
    assert out.shape == (8, 4, 3, 4)
    np.testing.assert_array_equal(out[:, :2], flows)  # each pair's own flow first
    means = [0.0, 0.5, 1.0, 2.0, 3.0, 4.0, 5.0, 6.0]  # pairs k-2..k, fewer at the start
    np.testing.assert_allclose(out[:, 2:, 0, 0], np.repeat(np.array(means)[:, None], 2, axis=1))
    # a slice that starts context - 1 pairs early gives the whole scan's rows
    np.testing.assert_array_equal(with_flow_context(flows[3:], 3, first=2), out[5:])


def test_loader_reads_the_flow_context_from_before_the_window():
    from ultrasodm.training.data import Scan, scan_window

    rng = np.random.default_rng(0)
    n = 12
    arrays = {
        "frames": rng.integers(0, 255, (n, 6, 8), dtype=np.uint8),
        "flow": rng.normal(size=(n - 1, 2, 6, 8)).astype(np.float16),
        "local": np.zeros((n - 1, 4, 4), np.float32),
        "local_params": np.zeros((n - 1, 6), np.float32),
    }
    scan = Scan("k", n, arrays)
    whole = with_flow_context(arrays["flow"], 5)
    item = scan_window(scan, 6, 4, {"flow": True, "flow_context": 5})
    assert tuple(item["flow"].shape) == (3, 4, 6, 8)
    np.testing.assert_array_equal(item["flow"].numpy(), whole[6:9])
    plain = scan_window(scan, 6, 4, {"flow": True})["flow"].numpy()
    np.testing.assert_array_equal(plain, arrays["flow"][6:9].astype(np.float32))
