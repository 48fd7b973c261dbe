"""Windows over the cache, the curriculum, determinism and kill-and-resume equality of training."""

import json
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import torch

from testkit.config import tiny_config
from testkit.models import write_tiny_split
from ultrasodm.core.errors import DataError
from ultrasodm.models import load_model
from ultrasodm.training.data import SplitFiles, WindowDataset, epoch_order, load_split
from ultrasodm.training.trainer import cosine_factor, curriculum_window, train_variant, windows_per_step

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def splits(tmp_path_factory):
    d = tmp_path_factory.mktemp("tiny")
    tr = write_tiny_split(d, "train", n_scans=2, n_frames=10, seed=1)
    va = write_tiny_split(d, "val", n_scans=1, n_frames=8, seed=2)
    as_files = lambda p: SplitFiles(p["cache"], p["flow"], p["embedding"], p["group"])  # noqa: E731
    return as_files(tr), as_files(va)


def test_curriculum_and_schedule():
    assert [curriculum_window(e, 5, 3, 7) for e in range(5)] == [3, 4, 5, 6, 7]
    assert [curriculum_window(e, 3, 3, 7) for e in range(3)] == [3, 5, 7]
    assert curriculum_window(0, 1, 3, 7) == 7
    assert cosine_factor(0, 100, 10, 0.0) == pytest.approx(0.1)
    assert cosine_factor(10, 100, 10, 0.0) == pytest.approx(1.0)
    assert cosine_factor(100, 100, 10, 0.1) == pytest.approx(0.1)


def test_dynamic_batching_keeps_frames_per_step():
    assert windows_per_step({"batch_size": 8, "batch_frames": None}, 3) == 8
    assert [windows_per_step({"batch_size": 16, "batch_frames": 112}, T) for T in (3, 5, 7)] == [37, 22, 16]
    assert windows_per_step({"batch_size": 16, "batch_frames": 8}, 7) == 2  # the correlation term needs two


def test_dynamic_batching_in_the_training_loop(tmp_path, splits):
    # curriculum 3 -> 4 frames with a 12-frame budget: 4 windows per step, then 3
    stats = _train(tiny_config(epochs=2, steps_per_epoch=1, batch_frames=12), splits, tmp_path, variant="baseline")
    assert [(r["window"], r["batch_windows"]) for r in stats["history"]] == [(3, 4), (4, 3)]
    assert stats["train_windows"] == 7


def test_epoch_order_is_a_pure_function():
    a = epoch_order(10, 25, seed=3, epoch=2)
    assert a == epoch_order(10, 25, seed=3, epoch=2) and len(a) == 25
    assert sorted(a[:10]) == list(range(10))  # a permutation, then the next one
    assert a != epoch_order(10, 25, seed=3, epoch=1) and a != epoch_order(10, 25, seed=4, epoch=2)


def test_windows_carry_consistent_fields(splits):
    data = load_split(splits[0])
    ds = WindowDataset(data, window=4, stride=2)
    assert len(ds) == 2 * len(range(0, 10 - 4 + 1, 2))
    item = ds[1]
    assert item["frames"].shape == (4, 16, 24) and item["frames"].max() <= 1.0
    assert item["flow"].shape == (3, 2, 16, 24) and item["embedding"].shape == (4, 3)
    assert item["group"].dtype == torch.int64 and item["local"].shape == (3, 4, 4)
    si, start = ds.index[1]
    assert np.allclose(item["local_params"].numpy(), data.scans[si].read("local_params")[start : start + 3], atol=1e-6)
    ds.set_window(10)
    assert len(ds) == 2
    with pytest.raises(DataError, match="no scan has 11 frames"):
        ds.set_window(11)
    lazy = load_split(splits[0], in_memory=False)
    assert torch.equal(WindowDataset(lazy, 4, 2)[1]["frames"], item["frames"])


def test_split_files_keep_what_the_variant_reads_and_refuse_what_it_lacks(splits):
    from dataclasses import replace

    from ultrasodm.core.errors import ConfigError
    from ultrasodm.models.variants import variant_spec

    history = {  # config/ablations/flow_history.yaml's row: the flow context of 31 pairs
        "components": {"encoder": "efficientnet", "flow": "blend", "tokens": "pool"},
        "architecture": {"flow_context": 31},
    }
    cfg = tiny_config({"flow_history": history})
    # the flow variants also read the flow context their architecture names
    assert splits[0].for_spec(variant_spec(cfg, "flow")) == SplitFiles(splits[0].cache, splits[0].flow)
    assert splits[0].for_spec(variant_spec(cfg, "flow_history")) == SplitFiles(
        splits[0].cache, splits[0].flow, flow_context=31
    )
    assert splits[0].for_spec(variant_spec(cfg, "ultrasodm")) == replace(splits[0], flow_context=0)
    assert splits[0].for_spec(variant_spec(cfg, "baseline")) == SplitFiles(splits[0].cache)
    with pytest.raises(ConfigError, match="variant flow uses optical flow but no flow file"):
        SplitFiles(splits[0].cache).for_spec(variant_spec(cfg, "flow"))
    with pytest.raises(ConfigError, match="contrastive priors"):
        SplitFiles(splits[0].cache, splits[0].flow).for_spec(variant_spec(cfg, "ultrasodm"))


def test_mismatched_files_are_reported(tmp_path, splits):
    other = write_tiny_split(tmp_path, "x", n_scans=2, n_frames=9, seed=5)
    with pytest.raises(DataError, match="flow has 8 rows, expected 9"):
        load_split(SplitFiles(splits[0].cache, flow=other["flow"]))
    with pytest.raises(DataError, match="file not found"):
        load_split(SplitFiles(splits[0].cache, embedding=str(tmp_path / "missing.h5")))


def _train(cfg, splits, out: Path, variant="ultrasodm", seed=0, **kw):
    return train_variant(
        cfg, variant, seed, splits[0], splits[1], out / "model.pt", out / "stats.json", progress=False, **kw
    )


def _weights(path):
    return torch.load(path, weights_only=True)["state_dict"]


def test_linear_row_is_the_training_mean(tmp_path, splits):
    cfg = tiny_config()
    _train(cfg, splits, tmp_path, variant="linear")
    model, record = load_model(tmp_path / "model.pt")
    assert record["image_size"] == [16, 24] and record["window"] == 4  # what `ultrasodm predict` defaults to
    mean = load_split(splits[0]).all_local_params().mean(0)
    batch = {"frames": torch.zeros(1, 3, 16, 24)}
    assert np.allclose(model(batch)["params"][0].numpy(), mean[None].repeat(2, 0), atol=1e-6)
    assert json.loads((tmp_path / "stats.json").read_text())["n_parameters"] == 0


def test_same_seed_same_numbers_and_resume_equality(tmp_path, splits):
    cfg = tiny_config(epochs=3, steps_per_epoch=2)
    full = _train(cfg, splits, tmp_path / "a")
    again = _train(cfg, splits, tmp_path / "b")
    wa, wb = _weights(tmp_path / "a/model.pt"), _weights(tmp_path / "b/model.pt")
    assert all(torch.equal(wa[k], wb[k]) for k in wa)
    assert [r["train_total"] for r in full["history"]] == [r["train_total"] for r in again["history"]]
    # stopped after epoch 1 (the state a kill leaves behind), then started again
    part = _train(cfg, splits, tmp_path / "c", stop_after_epochs=1)
    assert part["stopped_after_epoch"] == 1 and not (tmp_path / "c/model.pt").exists()
    ckpt = torch.load(tmp_path / "c/checkpoint.pt", weights_only=True)
    assert ckpt["epoch"] == 1
    resumed = _train(cfg, splits, tmp_path / "c")
    assert resumed["resumed_from_epoch"] == 1 and not (tmp_path / "c/checkpoint.pt").exists()
    wc = _weights(tmp_path / "c/model.pt")
    assert all(torch.equal(wa[k], wc[k]) for k in wa)
    assert [r["val_total"] for r in resumed["history"]] == [r["val_total"] for r in full["history"]]
    other = _train(cfg, splits, tmp_path / "d", seed=1)
    wd = _weights(tmp_path / "d/model.pt")
    assert not all(torch.equal(wa[k], wd[k]) for k in wa)
    assert other["n_parameters"] == full["n_parameters"]


@pytest.mark.parametrize("flow_context", [0, 3])
def test_windows_as_stored_convert_to_the_converted_windows_exactly(splits, flow_context):
    """The trainer's loader passes frames and flow as stored (uint8, float16) and converts them on
    the device (convert_batch): the batch the model sees must be the converted one, bit for bit."""
    from dataclasses import replace

    from ultrasodm.training.data import convert_batch

    data = load_split(replace(splits[0], flow_context=flow_context), in_memory=False)
    stored, converted = WindowDataset(data, 4, convert=False), WindowDataset(data, 4)
    raw = torch.utils.data.default_collate([stored[i] for i in range(3)])
    assert raw["frames"].dtype == torch.uint8
    assert raw["flow"].dtype == (torch.float16 if not flow_context else torch.float32)  # a context is computed
    want = torch.utils.data.default_collate([converted[i] for i in range(3)])
    got = convert_batch(raw)
    assert got.keys() == want.keys()
    assert all(got[k].dtype == want[k].dtype and torch.equal(got[k], want[k]) for k in want)


def test_lazy_split_trains_in_worker_processes_to_the_same_weights(tmp_path, splits):
    """training.in_memory: false with num_workers > 0 (the paper-scale run's input path): each
    DataLoader worker opens the HDF5 files for itself, and the model is the one the in-memory
    split trains in the main process."""
    cfg = tiny_config(epochs=2, steps_per_epoch=2)
    _train(cfg, splits, tmp_path / "memory", variant="flow")
    lazy = tiny_config(epochs=2, steps_per_epoch=2, in_memory=False, num_workers=2)
    _train(lazy, splits, tmp_path / "workers", variant="flow")
    wa, wb = _weights(tmp_path / "memory/model.pt"), _weights(tmp_path / "workers/model.pt")
    assert all(torch.equal(wa[k], wb[k]) for k in wa)


def test_checkpoint_of_another_config_is_ignored(tmp_path, splits):
    cfg = tiny_config(epochs=2, steps_per_epoch=1)
    _train(cfg, splits, tmp_path, variant="baseline", stop_after_epochs=1)
    changed = tiny_config(epochs=2, steps_per_epoch=1, lr=1e-3)
    stats = _train(changed, splits, tmp_path, variant="baseline")
    assert stats["resumed_from_epoch"] is None


def test_training_reduces_the_loss(tmp_path, splits):
    cfg = tiny_config(
        epochs=5, steps_per_epoch=15, lr=3e-3, warmup_steps=0, schedule="constant", curriculum={"start": 4, "end": 4}
    )
    fit = (splits[0], splits[0])  # scored on its own training scans: can it fit them at all?
    stats = _train(cfg, fit, tmp_path, variant="cnn_of")
    first, last = stats["history"][0], stats["history"][-1]
    assert last["train_total"] < first["train_total"]
    assert last["val_point"] < 0.5 * first["val_point"]


_KILL_SCRIPT = """
import sys
sys.path.insert(0, {tests!r})
from testkit.config import tiny_config
from ultrasodm.training.data import SplitFiles
from ultrasodm.training.trainer import train_variant
from ultrasodm.core.utils import set_threads
set_threads(1)
cfg = tiny_config(epochs=4, steps_per_epoch=3)
tr, va = {files!r}
train_variant(cfg, "flow_mamba", 0, SplitFiles(*tr), SplitFiles(*va), {out!r} + "/model.pt",
              {out!r} + "/stats.json", progress=False)
"""


@pytest.mark.slow
def test_sigkill_and_restart_gives_the_uninterrupted_result(tmp_path, splits):
    files = tuple((f.cache, f.flow, f.embedding, f.group) for f in splits)
    out = tmp_path / "killed"
    out.mkdir()
    script = _KILL_SCRIPT.format(tests=str(ROOT / "tests"), files=files, out=str(out))
    proc = subprocess.Popen([sys.executable, "-c", script], env={**os.environ, "OMP_NUM_THREADS": "1"})
    deadline = time.time() + 120
    while not (out / "checkpoint.pt").exists() and time.time() < deadline and proc.poll() is None:
        time.sleep(0.05)
    proc.send_signal(signal.SIGKILL)  # somewhere after the first epoch's checkpoint
    proc.wait()
    assert not (out / "model.pt").exists()
    subprocess.run([sys.executable, "-c", script], check=True, env={**os.environ, "OMP_NUM_THREADS": "1"})
    cfg = tiny_config(epochs=4, steps_per_epoch=3)
    _train(cfg, splits, tmp_path / "whole", variant="flow_mamba")
    wk, ww = _weights(out / "model.pt"), _weights(tmp_path / "whole/model.pt")
    assert all(torch.allclose(wk[k].float(), ww[k].float(), atol=1e-6) for k in ww)


def test_uncertainty_weighted_training_changes_the_result(tmp_path, splits):
    base = {"components": {"encoder": "cnn", "flow": "input", "tokens": "pool"}}
    cfg = tiny_config(
        variants={"plain": dict(base, uncertainty_weighting=False), "weighted": dict(base, uncertainty_weighting=True)},
        epochs=1,
        steps_per_epoch=3,
        architecture={"dropout": 0.5},
    )
    _train(cfg, splits, tmp_path / "p", variant="plain")
    _train(cfg, splits, tmp_path / "w", variant="weighted")
    wp, ww = _weights(tmp_path / "p/model.pt"), _weights(tmp_path / "w/model.pt")
    assert wp.keys() == ww.keys() and not all(torch.equal(wp[k], ww[k]) for k in wp)


def test_heteroscedastic_variant_trains_its_nll_term(tmp_path, splits):
    cfg = tiny_config(
        variants={"het": {"components": {"encoder": "cnn", "tokens": "pool"}, "heteroscedastic": True}},
        epochs=2,
        steps_per_epoch=2,
    )
    stats = _train(cfg, splits, tmp_path, variant="het")
    assert all("train_nll" in row and math.isfinite(row["train_nll"]) for row in stats["history"])
    model, record = load_model(tmp_path / "model.pt")
    assert record["spec"]["heteroscedastic"] and model.heteroscedastic


def test_a_variant_learning_rate_replaces_the_shared_one(tmp_path, splits):
    """A variant's ``lr`` is the peak of the same schedule (the logged rates scale by it); a
    variant without one keeps the shared rate and its spec has no ``lr``."""
    base = {"components": {"encoder": "cnn", "tokens": "pool"}}
    cfg = tiny_config(variants={"shared": base, "own": dict(base, lr=0.25)}, epochs=2, steps_per_epoch=2)
    shared = _train(cfg, splits, tmp_path / "s", variant="shared")
    own = _train(cfg, splits, tmp_path / "o", variant="own")
    ratio = [o["lr"] / s["lr"] for o, s in zip(own["history"], shared["history"])]
    np.testing.assert_allclose(ratio, 0.25 / cfg["training"]["lr"])
    assert "lr" not in load_model(tmp_path / "s/model.pt")[1]["spec"]
    assert load_model(tmp_path / "o/model.pt")[1]["spec"]["lr"] == 0.25
