"""Sliding-window prediction, chaining into global transforms, and evaluation of a split."""

import json

import h5py
import numpy as np
import pandas as pd
import pytest

from testkit.config import tiny_config
from testkit.models import write_tiny_split
from ultrasodm.core.errors import DataError
from ultrasodm.data.lazy import LazyH5Dataset
from ultrasodm.metrics.evaluation import evaluate_predictions, read_predictions
from ultrasodm.predict.window import (
    average_over_windows,
    params_to_global,
    predict_scan_params,
    predict_scans,
    window_starts,
)
from ultrasodm.training.data import SplitFiles, load_split
from ultrasodm.training.trainer import train_variant


@pytest.fixture(scope="module")
def split(tmp_path_factory):
    d = tmp_path_factory.mktemp("tiny")
    p = write_tiny_split(d, "test", n_scans=2, n_frames=11, seed=3)
    return SplitFiles(p["cache"], p["flow"], p["embedding"], p["group"])


def test_window_starts_cover_every_pair():
    assert window_starts(10, 4, 3) == [0, 3, 6]
    assert window_starts(11, 4, 3) == [0, 3, 6, 7]  # the last window ends on the last frame
    assert window_starts(3, 7, 1) == [0]
    assert window_starts(20, 4, 9) == [0, 3, 6, 9, 12, 15, 16]  # a longer stride is capped at T-1 pairs
    for n, T, s in [(20, 7, 1), (20, 7, 5), (8, 3, 2), (20, 4, 9), (121, 7, 6)]:
        covered = {p for st in window_starts(n, T, s) for p in range(st, st + T - 1)}
        assert covered == set(range(n - 1))


def test_overlapping_predictions_are_averaged():
    values = np.array([[[1.0], [2.0]], [[4.0], [6.0]]])  # two windows of 3 frames: pairs 0-1 and 1-2
    assert average_over_windows(3, [0, 1], values).ravel().tolist() == [1.0, 3.0, 6.0]
    with pytest.raises(ValueError, match="covered by no window"):
        average_over_windows(4, [0, 1], values)


def test_true_local_params_give_the_true_trajectory(split):
    """An oracle that predicts each window's true local parameters must reproduce T_{0<-i}."""
    data = load_split(split)
    oracle = lambda batch: batch["local_params"]  # noqa: E731
    for scan in data.scans:
        for T, stride in [(4, 1), (5, 3), (20, 1)]:
            params = predict_scan_params(oracle, scan, data.has, T, stride, batch_size=3)
            assert np.allclose(params, scan.read("local_params"), atol=1e-6)
            with h5py.File(split.cache) as f:
                gt = f["scans"][scan.key]["global"][()]
            assert np.allclose(params_to_global(params), gt, atol=1e-5)


def test_predict_and_evaluate_a_split(tmp_path, split):
    cfg = tiny_config(epochs=1, steps_per_epoch=1)
    train_variant(cfg, "ultrasodm", 0, split, split, tmp_path / "model.pt", None, progress=False)
    predict_scans(tmp_path / "model.pt", split, tmp_path / "test.h5", stride=2, batch_size=4, split="test", seed=0)
    pred = read_predictions(tmp_path / "test.h5")
    assert set(pred) == {"sub000__LH_Par_L_DtP", "sub001__LH_Par_L_DtP"}
    for T in pred.values():
        assert T.shape == (11, 4, 4) and np.allclose(T[0], np.eye(4))
    with h5py.File(tmp_path / "test.h5") as f:
        assert f.attrs["variant"] == "ultrasodm" and f.attrs["window"] == 4  # curriculum end
    summary = evaluate_predictions(
        tmp_path / "test.h5",
        split.cache,
        tmp_path / "t.csv",
        tmp_path / "s.json",
        {"chunk_frames": 3},
        variant="ultrasodm",
        seed=0,
        split="test",
    )
    table = pd.read_csv(tmp_path / "t.csv")
    assert len(table) == 2 and {"DE", "FD", "HD", "MEA", "GPE", "LPE", "GLE"} <= set(table.columns)
    assert summary["metrics"]["DE"]["mean"] == pytest.approx(table["DE"].mean())
    assert json.loads((tmp_path / "s.json").read_text())["variant"] == "ultrasodm"


@pytest.mark.parametrize("path", ["window", "mc"])
def test_a_split_is_predicted_one_scan_in_memory_at_a_time(tmp_path, monkeypatch, path):
    # training.in_memory: false promises that no job holds a whole split: each scan's arrays must be
    # freed before the next scan is read (a TUS-REC test split is tens of GB at 240 x 320)
    import gc
    import weakref

    import torch

    from ultrasodm.models import build_model, model_record, variant_spec
    from ultrasodm.predict.mc import mc_predict_split
    from ultrasodm.training.data import Scan

    p = write_tiny_split(tmp_path / "split", "test", n_scans=3, n_frames=9, seed=5)
    files = SplitFiles(p["cache"], p["flow"], p["embedding"], p["group"])
    cfg = tiny_config()
    torch.manual_seed(0)
    torch.save(model_record(build_model("flow", cfg), variant_spec(cfg, "flow"), None, window=4), tmp_path / "m.pt")
    read, load = [], Scan.loaded

    def loaded_alone(scan):
        gc.collect()
        assert all(ref() is None for ref in read), f"a scan read before {scan.key} is still in memory"
        out = load(scan)
        read.append(weakref.ref(out.arrays["frames"]))
        return out

    monkeypatch.setattr(Scan, "loaded", loaded_alone)
    if path == "window":
        predict_scans(tmp_path / "m.pt", files, tmp_path / "p.h5", stride=2, batch_size=2)
    else:
        mc_predict_split(tmp_path / "m.pt", files, tmp_path / "p.h5", k=2, seed=0, stride=2, batch_size=2)
    assert len(read) == 3 and len(read_predictions(tmp_path / "p.h5")) == 3
    assert all(isinstance(s.arrays["frames"], LazyH5Dataset) for s in load_split(files, in_memory=False).scans)


def test_perfect_predictions_score_zero(tmp_path, split):
    with h5py.File(split.cache) as c, h5py.File(tmp_path / "p.h5", "w") as f:
        for key in c["scans"]:
            f[f"scans/{key}/global_pred"] = c["scans"][key]["global"][()]
    s = evaluate_predictions(tmp_path / "p.h5", split.cache, tmp_path / "t.csv", tmp_path / "s.json")
    assert s["metrics"]["DE"]["mean"] == pytest.approx(0.0, abs=1e-9)
    assert s["metrics"]["GPE"]["mean"] == pytest.approx(0.0, abs=1e-9)


def test_missing_scan_is_a_data_error(tmp_path, split):
    with h5py.File(tmp_path / "p.h5", "w") as f:
        f["scans/sub000__LH_Par_L_DtP/global_pred"] = np.tile(np.eye(4), (11, 1, 1))
    with pytest.raises(DataError, match="no prediction for scan"):
        evaluate_predictions(tmp_path / "p.h5", split.cache, tmp_path / "t.csv", tmp_path / "s.json")


def test_scoring_does_not_import_torch():
    """The many evaluate_predictions jobs skip the ~2 s torch import: keep ultrasodm.metrics.evaluation
    (and what it imports when scoring and logging) free of torch."""
    import subprocess
    import sys

    code = (
        "import sys; import ultrasodm.metrics.evaluation, ultrasodm.metrics, ultrasodm.data.preprocess, ultrasodm.core.tracking;"
        "print('torch' in sys.modules)"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"
