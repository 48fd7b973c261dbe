"""Preprocess cache: resizing, S rescaling, labels, and a tiny dataset through validate -> split -> cache."""

import cv2
import numpy as np
import pytest

from testkit.tinydata import C_TUSREC, make_tiny_dataset, tiny_S
from ultrasodm.core import geometry
from ultrasodm.core.errors import DataError
from ultrasodm.data import io
from ultrasodm.data.preprocess import (
    iter_cache_scans,
    model_scaling,
    open_cache,
    preprocess_split,
    resize_frames,
    write_cache,
)
from ultrasodm.data.split import run_split


def test_resize_is_pixel_area_averaging():
    blocks = np.array([[10, 20, 30], [40, 50, 60]], np.uint8)
    frames = np.kron(blocks, np.ones((2, 2), np.uint8))[None]  # (1, 4, 6): 2x2 blocks
    frames[0, 0, 0] = 14  # block mean becomes 11
    out = resize_frames(frames, (2, 3))
    assert out.shape == (1, 2, 3) and out.dtype == np.uint8
    np.testing.assert_array_equal(out[0], [[11, 20, 30], [40, 50, 60]])


def test_model_scaling_keeps_pixel_centres_in_place():
    S = tiny_S()
    S_model = model_scaling(S, (24, 32), (12, 8))  # r_y = 2, r_x = 4
    np.testing.assert_allclose(np.diag(S_model)[:2], np.diag(S)[:2] * [4, 2])
    # model pixel (1, 1) averages original x 1..4, y 1..2: centre (2.5, 1.5)
    np.testing.assert_allclose(S_model @ [1, 1, 0, 1], S @ [2.5, 1.5, 0, 1])
    np.testing.assert_allclose(S_model @ [8, 12, 0, 1], S @ [30.5, 23.5, 0, 1])
    np.testing.assert_allclose(model_scaling(S, (24, 32), (24, 32)), S)


@pytest.fixture(scope="module")
def pipeline(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("pre")
    root = make_tiny_dataset(tmp / "data", n_subjects=5, n_frames=18)
    f, t = io.read_scan(root / "frames_transfs/003/RH_Per_C_PtD.h5")
    t[2, 3, 0] = 0.3  # a bad scan, skipped
    io.write_scan(root / "frames_transfs/003/RH_Per_C_PtD.h5", f, t)
    from ultrasodm.core.utils import write_json
    from ultrasodm.data.validate import validate_dataset

    report = validate_dataset(root, min_frames=16, skip_bad=True)
    write_json(tmp / "report.json", report)
    splits = run_split(report, tmp / "split.json", {"n_folds": 5, "seed": 4})
    caches = {}
    for split in ("train", "val", "test"):
        n = preprocess_split(
            tmp / "report.json", tmp / "split.json", split, tmp / f"{split}.h5", (12, 16), dataset="tiny"
        )
        caches[split] = (tmp / f"{split}.h5", n)
    return root, report, splits, caches


def test_caches_hold_the_split_subjects_valid_scans(pipeline):
    root, report, splits, caches = pipeline
    valid = {s["key"] for s in report["scans"]}
    assert "sub003__RH_Per_C_PtD" not in valid
    seen = []
    for split, (path, n) in caches.items():
        with open_cache(path) as cache:
            assert len(cache) == n
            assert all(cache[k]["subject"] in splits[split] for k in cache.keys)
            assert set(cache.keys) == {k for k in valid if k[3:6] in splits[split]}
            seen += cache.keys
    assert sorted(seen) == sorted(valid)


def test_cache_contents_match_the_raw_data(pipeline):
    root, report, splits, caches = pipeline
    path, _ = caches["train"]
    with open_cache(path) as cache:
        assert cache.image_size == (12, 16) and cache.orig_size == (24, 32)
        assert cache.split == "train" and cache.dataset == "tiny"
        np.testing.assert_array_equal(cache.S_orig, tiny_S())
        np.testing.assert_allclose(cache.S_model, model_scaling(tiny_S(), (24, 32), (12, 16)))
        np.testing.assert_array_equal(cache.C, C_TUSREC)
        key = cache.keys[0]
        item = cache[key]
        assert cache.dataset_of(key, "frames").chunks == (1, 12, 16)
    ref = next(r for r in io.list_scans(root) if r.key == key)
    raw = io.load_scan(ref)
    assert item["n_frames"] == 18 and item["frames"].shape == (18, 12, 16) and item["frames"].dtype == np.uint8
    np.testing.assert_array_equal(item["frames"][3], cv2.resize(raw.frames[3], (16, 12), interpolation=cv2.INTER_AREA))
    np.testing.assert_array_equal(item["tforms"], raw.tforms)
    np.testing.assert_allclose(item["global"], geometry.global_transforms(raw.tforms, C_TUSREC))
    np.testing.assert_allclose(item["local"], geometry.local_transforms(raw.tforms, C_TUSREC))
    np.testing.assert_allclose(geometry.params_to_matrix(item["local_params"]), item["local"], atol=1e-9)
    np.testing.assert_array_equal(item["landmarks"], raw.landmarks)  # original pixels
    np.testing.assert_array_equal(item["events"], raw.events)


def test_iter_cache_scans_fields_and_write_cache(tmp_path):
    rng = np.random.default_rng(0)
    from testkit.tinydata import random_tforms

    scans = [
        {
            "key": f"sub00{i}__X",
            "subject": f"00{i}",
            "scan": "X",
            "frames": rng.integers(0, 256, (5, 8, 10), dtype=np.uint8),
            "tforms": random_tforms(rng, 5),
        }
        for i in (1, 0)
    ]
    n = write_cache(tmp_path / "c.h5", iter(scans), S_orig=tiny_S(), C=C_TUSREC, orig_size=(24, 32))
    assert n == 2
    items = list(iter_cache_scans(tmp_path / "c.h5", fields=["global", "landmarks"]))
    assert [it["key"] for it in items] == ["sub000__X", "sub001__X"]
    assert set(items[0]) == {"key", "subject", "scan", "n_frames", "global", "landmarks"}
    assert items[0]["landmarks"] is None
    np.testing.assert_allclose(items[0]["global"], geometry.global_transforms(scans[1]["tforms"], C_TUSREC))
    with open_cache(tmp_path / "c.h5") as cache:
        assert cache.image_size == (8, 10)


def test_bad_cache_and_missing_split(tmp_path, pipeline):
    (tmp_path / "x.h5").write_bytes(b"nope")
    with pytest.raises(DataError, match="cannot open cache"):
        open_cache(tmp_path / "x.h5")
    with pytest.raises(DataError, match="not found"):
        open_cache(tmp_path / "none.h5")
    root, report, splits, caches = pipeline
    report_path = caches["train"][0].parent / "report.json"
    with pytest.raises(DataError, match="no split named 'dev'"):
        preprocess_split(report_path, report_path.parent / "split.json", "dev", tmp_path / "d.h5", (12, 16))
    assert not (tmp_path / "d.h5").exists()
