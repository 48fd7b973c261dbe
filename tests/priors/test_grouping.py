"""Motion groups, ground-truth motion phases, agreement (ARI) and the embeddings figure."""

import h5py
import numpy as np
import pandas as pd
import pytest

from testkit.sweeps import back_and_forth, translation_poses, write_sweep_cache
from ultrasodm.priors.contrastive import CacheFrames, ContrastiveConfig, embed_frames, train_encoder
from ultrasodm.priors.grouping import (
    BACKWARD,
    FORWARD,
    TRANSITION,
    contiguous_segments,
    dbscan_groups,
    group_file,
    motion_phases,
    pick_figure_scan,
    plot_embeddings,
    scan_agreement,
    score_motion_phases,
)


def _rotation_z(deg):
    c, s = np.cos(np.radians(deg)), np.sin(np.radians(deg))
    R = np.eye(4)
    R[:2, :2] = [[c, -s], [s, c]]
    return R


def test_phases_of_a_hand_built_trajectory():
    # 30 frames forward at 2 mm/frame, 8 still, 20 backward (positions of frames 0..58)
    phases = motion_phases(translation_poses(back_and_forth(30, 8, 20, 2.0)), smooth=5, speed_frac=0.3)
    assert len(phases) == 59
    assert np.all(phases[2:29] == FORWARD)
    assert np.all(phases[33:37] == TRANSITION)  # the pause
    assert np.all(phases[41:] == BACKWARD)
    # the ramps of the smoothed speed around the pause are the only other transitions
    assert set(np.flatnonzero(phases == TRANSITION)) <= set(range(29, 41))


def test_phases_follow_the_main_direction_in_any_orientation():
    x = back_and_forth(30, 0, 10, 1.0)
    base = translation_poses(x)
    # the same sweep drawn along a diagonal of the image plane, and run the other way round
    turned = _rotation_z(35) @ base
    assert np.array_equal(motion_phases(base), motion_phases(turned))
    mirrored = translation_poses(-x)
    assert np.array_equal(motion_phases(mirrored), motion_phases(base))  # forward = the net direction
    assert np.all(motion_phases(translation_poses(np.zeros(10))) == TRANSITION)


def test_dbscan_groups_finds_separated_clusters_and_noise():
    rng = np.random.default_rng(0)
    a = np.array([1.0, 0, 0]) + 0.02 * rng.normal(size=(10, 3))
    b = np.array([0, 1.0, 0]) + 0.02 * rng.normal(size=(8, 3))
    lone = np.array([[0, 0, 1.0]])
    emb = np.concatenate([a, b, lone])
    emb /= np.linalg.norm(emb, axis=1, keepdims=True)
    labels = dbscan_groups(emb, eps=0.5, min_samples=2)
    assert labels.dtype == np.int64
    assert np.all(labels[:10] == 0) and np.all(labels[10:18] == 1) and labels[18] == -1
    assert np.array_equal(labels, dbscan_groups(emb, eps=0.5, min_samples=2))


def test_agreement_ari_and_contiguous_reference():
    phases = np.array([0] * 10 + [2] * 4 + [1] * 10)
    perfect = np.array([5] * 10 + [7] * 4 + [3] * 10)  # label names do not matter
    got = scan_agreement(perfect, phases)
    assert got["ari"] == pytest.approx(1.0) and got["n_groups"] == 3 and got["n_phases"] == 3
    assert (got["n_forward"], got["n_backward"], got["n_transition"]) == (10, 10, 4)
    assert got["ari"] > got["ari_contiguous"]  # equal thirds in time do not match 10/4/10
    one_group = scan_agreement(np.zeros(24, dtype=int), phases)
    assert one_group["ari"] == pytest.approx(0.0) and one_group["n_groups"] == 1
    assert list(contiguous_segments(7, 3)) == [0, 0, 0, 1, 1, 2, 2]


@pytest.fixture(scope="module")
def tiny_split(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("grouping")
    return tmp, write_sweep_cache(tmp / "test.h5", split="test", n_scans=2, seed=3)


def _embed_and_group(cache, out_dir, seed, eps=0.5):
    cfg = ContrastiveConfig(embedding_dim=8, width=8, steps=10, batch_size=8, seed=seed)
    with CacheFrames(cache) as src:
        model, _ = train_encoder(src, cfg)
        emb_path = out_dir / f"emb{seed}.h5"
        with h5py.File(emb_path, "w") as f:
            for i, key in enumerate(src.keys):
                f.create_dataset(f"scans/{key}/embedding", data=embed_frames(model, src.scan(i)))
    group_path = out_dir / f"groups{seed}.h5"
    group_file(emb_path, group_path, {"eps": eps, "min_samples": 2})
    with h5py.File(group_path, "r") as f:
        return emb_path, group_path, {k: f["scans"][k]["group"][()] for k in f["scans"]}


def test_grouping_is_deterministic_for_a_seed(tiny_split):
    tmp, cache = tiny_split
    # eps small enough for several groups per scan, so that equality is not trivially one group
    _, _, first = _embed_and_group(cache, tmp, seed=0, eps=0.2)
    _, _, again = _embed_and_group(cache, tmp, seed=0, eps=0.2)
    _, _, other = _embed_and_group(cache, tmp, seed=1, eps=0.2)
    assert first.keys() == again.keys() and len(first) == 2
    for key in first:
        assert first[key].dtype == np.int64 and len(first[key]) == 59
        assert len(np.unique(first[key][first[key] >= 0])) >= 3
        assert np.array_equal(first[key], again[key])
    assert any(not np.array_equal(first[k], other[k]) for k in first)  # the seed matters


def test_score_and_figure_on_a_tiny_split(tiny_split, capsys):
    tmp, cache = tiny_split
    emb_path, group_path, _ = _embed_and_group(cache, tmp, seed=0)
    summary = score_motion_phases(
        {"test": cache},
        {"test": group_path},
        tmp / "pa.csv",
        tmp / "pa.json",
        {"eps": 0.5, "min_samples": 2},
        embedding_paths={"test": emb_path},
    )
    sweep = summary["eps_sensitivity"]["test"]
    at_default = next(r for r in sweep if r["eps"] == 0.5)
    assert at_default["ari_mean"] == pytest.approx(summary["per_split"]["test"]["all"]["ari_mean"])
    assert sweep[0]["noise_frac_mean"] > sweep[-1]["noise_frac_mean"]  # smaller eps, more noise
    assert capsys.readouterr().err.count("WARNING") == 0  # no tracking asked for: no warning
    table = pd.read_csv(tmp / "pa.csv")
    assert list(table["split"]) == ["test", "test"] and table["n_frames"].tolist() == [59, 59]
    assert table["ari"].between(-1, 1).all()
    assert summary["per_split"]["test"]["all"]["ari_mean"] == pytest.approx(table["ari"].mean())
    assert summary["overall"]["phase_share"]["forward"] > 0.4
    key = plot_embeddings(cache, emb_path, group_path, tmp / "e.png", tmp / "e.pdf")
    assert key == pick_figure_scan(cache) and (tmp / "e.png").stat().st_size > 10_000
    assert (tmp / "e.pdf").read_bytes()[:4] == b"%PDF"
