"""The acquisition estimator: the decorrelation diagnostic, the classifier of acquisition failures
fitted on training frames, and its place in the estimator comparison (constructed data where the
failing frames are known)."""

import h5py
import numpy as np
import pandas as pd
import pytest

from testkit.hitl import left_wedge, speckle_scan
from ultrasodm.core.errors import DataError
from ultrasodm.data.preprocess import write_cache
from ultrasodm.hitl.acquisition import diagnostic_table, failure_probability, fit_classifier, scan_scores
from ultrasodm.hitl.compare import compare_estimators_job
from ultrasodm.hitl.diagnostics import NEUTRAL, decorrelation, relative_features
from ultrasodm.uncertainty.estimators import auroc_of

H, W, N = 48, 64, 40


def test_decorrelation_of_frames():
    frames, _ = speckle_scan(3, H, W, 0)
    a = frames[0]
    assert decorrelation(a, a) == pytest.approx(0.0, abs=1e-9)
    assert decorrelation(a, 0.5 * a + 10) == pytest.approx(0.0, abs=1e-9)  # gain and offset do not count
    fresh = np.random.default_rng(1).uniform(0, 255, a.shape)
    assert decorrelation(a, fresh) == pytest.approx(1.0, abs=0.1)


def test_a_jump_across_the_plane_raises_the_decorrelation_ratio():
    """A slowly drifting speckle scan; frame 25 is fresh speckle (the probe left the plane): only it
    decorrelates from its predecessor, and only causally (frame 24 is unaffected)."""
    frames, _ = speckle_scan(N, H, W, 0)
    frames[25] = np.random.default_rng(5).uniform(0, 255, (H, W))
    u8 = np.clip(frames, 0, 255).astype(np.uint8)
    rel = relative_features(u8, np.zeros((N - 1, 2, H, W), np.float32), history=15)
    ratio = rel["decorrelation_ratio"]
    assert ratio[0] == NEUTRAL["decorrelation_ratio"]
    assert ratio[25] > 3 * np.median(ratio[1:25]) and ratio[24] < 2 * np.median(ratio[1:24])


def _table(rng, n: int, share: float) -> pd.DataFrame:
    """Relative diagnostics of n frames: event-free ones near neutral, poor-contact ones (code 2)
    with one half darkened."""
    ev = np.where(rng.random(n) < share, 2, 0)
    bad = ev > 0
    return pd.DataFrame(
        {
            "key": "k",
            "frame": np.arange(1, n + 1),
            "event": ev,
            "brightness_ratio": np.where(bad, 0.75, 1.0) * rng.lognormal(0, 0.05, n),
            "side_asymmetry": np.where(bad, -0.5, 0.0) + rng.normal(0, 0.08, n),
            "sharpness_ratio": rng.lognormal(0, 0.1, n),
            "speed_ratio": rng.lognormal(0, 0.3, n),
            "dx_jump": rng.normal(0, 0.1, n),
            "decorrelation_ratio": rng.lognormal(0, 0.3, n),
        }
    )


def test_classifier_fitted_on_training_frames_finds_unseen_failures():
    rng = np.random.default_rng(0)
    model = fit_classifier(_table(rng, 400, 0.2), seed=0)
    held_out = _table(rng, 300, 0.2)
    p = failure_probability(model, held_out)
    assert ((p >= 0) & (p <= 1)).all()
    assert auroc_of(p, held_out["event"] > 0) > 0.95
    scores = scan_scores(model, held_out)
    assert scores["k"][0] == 0.0 and np.allclose(scores["k"][1:], p)


def test_classifier_needs_frames_with_and_without_events():
    table = _table(np.random.default_rng(0), 100, 0.0)
    with pytest.raises(DataError, match="train.h5: the acquisition estimator needs"):
        fit_classifier(table, source="train.h5")


# ---------------------------------------------------------------- in the estimator comparison
SEEDS = ["0", "1"]
CFG = {
    "data": {"name": "tiny"},
    "hitl": {"prompts": {"history": 15}},
    "uncertainty": {
        "k": 4,
        "calibration": {"n_bins": 5},
        "estimators": {
            "candidates": ["mc_dropout", "ensemble", "acquisition"],
            "select": "auroc_flag",
            "worst_quantile": 0.9,
            "acquisition": {"C": 1.0, "seed": 0},
        },
    },
}


def _split(tmp_path, name: str, seed: int):
    """Two speckle scans with dark-wedge (poor contact) intervals, their flow (zero: a resting probe)
    and, for two training seeds, exact predictions whose sigma2 is noise."""
    rng = np.random.default_rng(seed)
    items, preds = [], {s: {} for s in SEEDS}
    for k in range(2):
        frames, _ = speckle_scan(N, H, W, seed * 10 + k)
        events = np.zeros(N, np.uint8)
        start = int(rng.integers(18, 28))
        events[start : start + 6] = 2
        wedge = left_wedge(H, W)
        for t in np.flatnonzero(events):
            frames[t][wedge] *= 0.1
        key = f"sub{seed:03d}__scan{k}"
        items.append(
            {
                "key": key,
                "subject": f"{seed:03d}",
                "scan": f"scan{k}",
                "frames": np.clip(frames, 0, 255).astype(np.uint8),
                "tforms": np.repeat(np.eye(4)[None], N, 0),
                "events": events,
            }
        )
        for s in SEEDS:
            preds[s][key] = {
                "global_pred": np.repeat(np.eye(4)[None], N, 0),
                "local_params_pred": rng.normal(0, 0.01, (N - 1, 6)),
                "sigma2": np.r_[0.0, rng.uniform(0, 1, N - 1)],
            }
    cache, flow = tmp_path / f"{name}_cache.h5", tmp_path / f"{name}_flow.h5"
    write_cache(cache, items, S_orig=np.diag([0.5, 0.5, 1.0, 1.0]), C=np.eye(4), orig_size=(H, W), split=name)
    with h5py.File(flow, "w") as f:
        for it in items:
            f[f"scans/{it['key']}/flow"] = np.zeros((N - 1, 2, H, W), np.float16)
    paths = {}
    for s in SEEDS:
        paths[s] = tmp_path / f"{name}_seed{s}.h5"
        with h5py.File(paths[s], "w") as f:
            for key, p in preds[s].items():
                for field, v in p.items():
                    f[f"scans/{key}/{field}"] = v
    return cache, flow, paths


def test_comparison_fits_the_classifier_on_train_and_chooses_it_for_the_events(tmp_path):
    caches, flows, preds = {}, {}, {}
    for split, seed in (("train", 0), ("val", 1), ("test", 2)):
        caches[split], flows[split], p = _split(tmp_path, split, seed)
        if split != "train":
            preds[split] = p
    gates = {split: {s: tmp_path / f"gate_{split}_{s}.h5" for s in SEEDS} for split in ("val", "test")}
    rep = compare_estimators_job(
        CFG,
        "v",
        preds,
        {k: caches[k] for k in ("val", "test")},
        tmp_path / "est.json",
        gates,
        train_cache=caches["train"],
        flows=flows,
    )
    assert rep["estimators"] == ["mc_dropout", "ensemble", "acquisition"]
    assert rep["acquisition"]["split"] == "train" and rep["acquisition"]["event_frames"]["2"] == 12
    test = {r["estimator"]: r for r in rep["summary"] if r["split"] == "test"}
    assert test["acquisition"]["auroc_event_mean"] > 0.95 and test["mc_dropout"]["auroc_event_mean"] < 0.8
    assert rep["chosen"] == "acquisition"
    table = diagnostic_table(caches["test"], flows["test"], 15)
    with h5py.File(gates["test"]["0"], "r") as f:
        key = table["key"].iloc[0]
        g = f[f"scans/{key}"]
        assert np.array_equal(g["sigma2"][()], g["score_acquisition"][()]) and "score_mc_dropout" in g
    # without the train split's diagnostics the estimator is no candidate
    rep2 = compare_estimators_job(CFG, "v", preds, {k: caches[k] for k in ("val", "test")}, tmp_path / "e2.json", gates)
    assert rep2["estimators"] == ["mc_dropout", "ensemble"]


def test_scores_are_causal():
    """Streaming: the score of frame t depends on frames 0..t only (the scan cut after frame 24
    scores its frames exactly as the whole scan does)."""
    model = fit_classifier(_table(np.random.default_rng(0), 400, 0.2), seed=0)
    frames, _ = speckle_scan(N, H, W, 3)
    frames[20:30][:, left_wedge(H, W)] *= 0.1
    u8 = np.clip(frames, 0, 255).astype(np.uint8)
    flow = np.random.default_rng(4).normal(0, 0.3, (N - 1, 2, H, W)).astype(np.float32)
    whole = failure_probability(model, relative_features(u8, flow, history=15))
    cut = failure_probability(model, relative_features(u8[:25], flow[:24], history=15))
    assert np.array_equal(whole[:25], cut)
    assert whole[20:25].min() > whole[5:20].max()  # and the wedge frames score above the quiet ones
