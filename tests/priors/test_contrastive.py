"""Contrastive frame embedding: triplet sampling, the paper's loss, training, saving, embedding."""

import h5py
import numpy as np
import pytest
import torch

from testkit.sweeps import write_sweep_cache
from ultrasodm.core.errors import ConfigError, DataError
from ultrasodm.priors.contrastive import (
    CacheFrames,
    ContrastiveConfig,
    FrameEncoder,
    embed_cache,
    embed_frames,
    load_encoder,
    pretrain_contrastive,
    sample_triplets,
    save_encoder,
    train_encoder,
    triplet_loss,
)

TINY = dict(embedding_dim=8, width=8, steps=40, batch_size=16, lr=3e-3, eval_every=20, eval_triplets=64)


@pytest.fixture(scope="module")
def caches(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("contrastive")
    return (
        write_sweep_cache(tmp / "train.h5", split="train", n_scans=3, seed=0),
        write_sweep_cache(tmp / "val.h5", split="val", n_scans=1, seed=1),
    )


@pytest.mark.parametrize("delta,delta_neg", [(2, 4), (1, 3), (3, 10)])
def test_triplets_respect_delta_and_Delta(delta, delta_neg):
    lengths = [12, 60, 4, 7]  # a 4-frame scan has no frame 4 apart: never sampled with Delta >= 4
    t = sample_triplets(lengths, 5000, delta, delta_neg, np.random.default_rng(0))
    s, a, p, n = t.T
    n_frames = np.asarray(lengths)[s]
    assert t.shape == (5000, 4) and t.dtype == np.int64
    assert np.all((0 <= a) & (a < n_frames) & (0 <= p) & (p < n_frames) & (0 <= n) & (n < n_frames))
    assert np.all((np.abs(a - p) >= 1) & (np.abs(a - p) <= delta))
    assert np.all(np.abs(a - n) >= delta_neg)
    # every allowed positive offset occurs, and negatives come from both sides of the anchor
    assert set(np.unique(p - a)) == set(range(-delta, 0)) | set(range(1, delta + 1))
    assert (n < a).any() and (n > a).any()
    if delta_neg >= 4:
        assert 2 not in set(s)
    # anchors are spread over frames: each frame of the long scan is an anchor about equally often
    counts = np.bincount(a[s == 1], minlength=60)
    assert counts.min() > 0.4 * counts.mean()


def test_triplets_are_reproducible_and_need_long_enough_scans():
    one = sample_triplets([30, 40], 100, 2, 4, np.random.default_rng(7))
    two = sample_triplets([30, 40], 100, 2, 4, np.random.default_rng(7))
    assert np.array_equal(one, two)
    with pytest.raises(DataError, match="delta_neg=4"):
        sample_triplets([3, 4], 10, 2, 4, np.random.default_rng(0))


def test_config_checks_keys_and_delta_order():
    assert ContrastiveConfig.from_dict({}).delta_neg == 4
    with pytest.raises(ConfigError, match="delta_neg"):
        ContrastiveConfig.from_dict({"delta": 4, "delta_neg": 4})
    with pytest.raises(ConfigError, match="unknown"):
        ContrastiveConfig.from_dict({"Delta": 5})


def test_triplet_loss_is_the_papers_equation():
    e_a = torch.tensor([[1.0, 0.0], [1.0, 0.0]])
    e_p = torch.tensor([[0.0, 1.0], [1.0, 0.0]])  # d_ap^2 = 2, 0
    e_n = torch.tensor([[-1.0, 0.0], [0.6, 0.8]])  # d_an^2 = 4, 0.16 + 0.64 = 0.8
    per = triplet_loss(e_a, e_p, e_n, margin=0.2, reduce=False)
    # max(2 - 4 + 0.2, 0) = 0 ; max(0 - 0.8 + 0.2, 0) = 0 ; with margin 1.0: 0 and 0.2
    assert torch.allclose(per, torch.tensor([0.0, 0.0]))
    assert torch.allclose(triplet_loss(e_a, e_p, e_n, margin=1.0, reduce=False), torch.tensor([0.0, 0.2]))
    e_p2 = torch.tensor([[0.0, 1.0], [0.0, -1.0]])  # d_ap^2 = 2, 2
    # mean(max(2 - 4 + 0.2, 0), max(2 - 0.8 + 0.2, 0)) = (0 + 1.4) / 2; squared, not plain, distances
    assert torch.allclose(triplet_loss(e_a, e_p2, e_n, margin=0.2), torch.tensor(0.7))


def test_encoder_outputs_unit_embeddings():
    e = FrameEncoder(embedding_dim=12, width=8)(torch.rand(5, 32, 40))
    assert e.shape == (5, 12)
    assert torch.allclose(e.norm(dim=1), torch.ones(5), atol=1e-5)


def test_loss_decreases_on_a_tiny_run(caches):
    train, val = caches
    with CacheFrames(train) as src, CacheFrames(val) as vsrc:
        _, history = train_encoder(src, ContrastiveConfig(**TINY), val_source=vsrc)
    loss = np.array([r["loss"] for r in history])
    assert len(history) == TINY["steps"]
    assert loss[-10:].mean() < 0.6 * loss[:10].mean(), loss
    val_rows = [r for r in history if not np.isnan(r["val_loss"])]
    assert [r["step"] for r in val_rows] == [20, 40]
    assert val_rows[-1]["val_triplet_acc"] > 0.6  # held-out triplets are mostly ordered correctly


def test_same_seed_same_weights_and_different_seed_differs(caches):
    train, _ = caches
    cfg = ContrastiveConfig(**{**TINY, "steps": 5})
    with CacheFrames(train) as src:
        a, _ = train_encoder(src, cfg)
        b, _ = train_encoder(src, cfg)
        c, _ = train_encoder(src, ContrastiveConfig(**{**TINY, "steps": 5, "seed": 1}))
    for (k, va), vb, vc in zip(a.state_dict().items(), b.state_dict().values(), c.state_dict().values()):
        assert torch.equal(va, vb), k
    assert any(not torch.equal(va, vc) for va, vc in zip(a.state_dict().values(), c.state_dict().values()))


def test_save_load_weights_only_and_embed_cache(caches, tmp_path):
    train, val = caches
    model = FrameEncoder(embedding_dim=8, width=8).eval()
    save_encoder(tmp_path / "enc.pt", model, ContrastiveConfig(**TINY), (32, 40))
    ckpt = torch.load(tmp_path / "enc.pt", weights_only=True)
    assert ckpt["image_size"] == [32, 40] and ckpt["contrastive"]["delta_neg"] == 4
    loaded, _ = load_encoder(tmp_path / "enc.pt")

    embed_cache(tmp_path / "enc.pt", val, tmp_path / "emb.h5")
    with CacheFrames(val) as src, h5py.File(tmp_path / "emb.h5", "r") as f:
        (key,) = f["scans"]
        emb = f["scans"][key]["embedding"][()]
        frames = src.scan(0)
        assert f.attrs["split"] == "val" and f.attrs["embedding_dim"] == 8
    assert emb.dtype == np.float32 and emb.shape == (len(frames), 8)
    assert np.allclose(np.linalg.norm(emb, axis=1), 1, atol=1e-5)
    assert np.allclose(emb, embed_frames(model, frames), atol=1e-6)  # the loaded model is the saved one


def test_embed_cache_rejects_a_resolution_mismatch(caches, tmp_path):
    save_encoder(tmp_path / "enc.pt", FrameEncoder(8, 8), ContrastiveConfig(**TINY), (64, 80))
    with pytest.raises(DataError, match=r"\[32, 40\]"):
        embed_cache(tmp_path / "enc.pt", caches[1], tmp_path / "emb.h5")


def test_pretrain_contrastive_writes_encoder_and_curve_even_without_tracking(caches, tmp_path, capsys):
    train, val = caches
    bad_store = {"uri": "bogus://no-store", "artifact_root": str(tmp_path), "experiment": "x"}
    summary = pretrain_contrastive(
        train,
        tmp_path / "encoder.pt",
        tmp_path / "loss.csv",
        {**TINY, "steps": 6, "eval_every": 3},
        val_cache=val,
        tracking_cfg=bad_store,
        dataset="tiny",
    )
    assert "WARNING: MLflow tracking failed" in capsys.readouterr().err
    lines = (tmp_path / "loss.csv").read_text().splitlines()
    assert lines[0] == "step,loss,active_frac,triplet_acc,val_loss,val_triplet_acc" and len(lines) == 7
    assert lines[3].split(",")[4] != "" and lines[1].split(",")[4] == ""  # val at step 3 only
    model, ckpt = load_encoder(tmp_path / "encoder.pt")
    assert ckpt["extra"]["steps"] == 6 and summary["steps"] == 6 and model.embedding_dim == 8
