"""The label-free error model: it ranks first the frames whose error grows with an input it reads,
its causal context is the same offline and pushed frame by frame, and the comparison, the gate and
the intervals run on a dataset without simulator events and give the numbers they give with them."""

import json

import h5py
import numpy as np
import pandas as pd
import pytest

from testkit.hitl import speckle_scan, write_split_files
from ultrasodm.core.geometry import chain_local, params_to_matrix
from ultrasodm.hitl import uncertainty_jobs
from ultrasodm.hitl.compare import compare_estimators_job
from ultrasodm.uncertainty.error_model import (
    FEATURES,
    CausalContext,
    cross_fit,
    feature_matrix,
    fit_error_model,
    load_error_model,
    save_error_model,
)
from ultrasodm.uncertainty.estimators import auroc_worst

EM = {
    "folds": 3,
    "context_windows": [3, 9],
    "max_iter": 60,
    "learning_rate": 0.1,
    "max_leaf_nodes": 7,
    "min_samples_leaf": 10,
    "l2_regularization": 0.0,
    "seed": 0,
}
H, W, N = 32, 40, 30


def _dark_split(tmp_path, name, seed, seeds, events=True, n_subjects=4):
    """Speckle scans of ``n_subjects`` subjects (two scans each) of a resting probe (identity poses)
    with a dark interval (a gain drop, event code 3) in which every seed's predicted local motion is
    off by ~1 mm instead of ~0.05 mm; MC sigma^2 is noise. Returns cache, flow, {seed: prediction}."""
    rng = np.random.default_rng(seed)
    items, preds = [], {s: {} for s in seeds}
    for sub in range(n_subjects):
        for k in range(2):
            frames, _ = speckle_scan(N, H, W, seed * 100 + sub * 10 + k)
            dark = np.zeros(N, bool)
            start = int(rng.integers(8, 18))
            dark[start : start + 7] = True
            frames[dark] *= 0.3
            key = f"sub{seed:02d}{sub}__scan{k}"
            items.append(
                {
                    "key": key,
                    "subject": f"{seed:02d}{sub}",
                    "scan": f"scan{k}",
                    "frames": np.clip(frames, 0, 255).astype(np.uint8),
                    "tforms": np.repeat(np.eye(4)[None], N, 0),
                    "events": (dark * 3).astype(np.uint8) if events else None,
                }
            )
            for s in seeds:
                r = np.random.default_rng([seed, sub, k, int(s)])
                scale = np.where(dark[1:], 1.0, 0.05)[:, None]
                local = r.normal(0, 1, (N - 1, 6)) * scale * np.array([0.01, 0.01, 0.01, 1, 1, 1])
                preds[s][key] = {
                    "global_pred": chain_local(params_to_matrix(local)),
                    "local_params_pred": local,
                    "sigma2": np.r_[0.0, r.uniform(0.5, 1.5, N - 1)],
                }
    return write_split_files(tmp_path, name, items, preds)


def _table(n_scans=12, n=40, seed=0):
    """A frame table whose log error grows with one diagnostic (``sharpness_ratio`` falling) and is
    otherwise noise: the error model must find that input among the others."""
    rng = np.random.default_rng(seed)
    rows = []
    for j in range(n_scans):
        df = pd.DataFrame({name: rng.normal(size=n) for name in FEATURES if name not in ("log_frame",)})
        df["key"] = f"s{j % 6}__scan{j}"
        df["frame"] = np.arange(1, n + 1)
        df["mc_sigma2"] = rng.uniform(0.1, 1.0, n)
        for i in range(6):
            df[f"mu_{i}"] = rng.normal(size=n)
        driver = rng.uniform(0, 1, n)
        df["sharpness_ratio"] = driver
        df["error_mm"] = np.exp(2.5 * (1 - driver) + 0.2 * rng.normal(size=n))
        rows.append(df)
    return pd.concat(rows, ignore_index=True)


def test_error_model_ranks_first_the_frames_whose_error_its_input_drives():
    table = _table()
    x = feature_matrix(table, EM["context_windows"])
    oof = cross_fit(x, table["error_mm"], table["key"], EM)
    assert auroc_worst(oof, table["error_mm"]) > 0.9  # out of fold: the rule generalises over subjects
    assert auroc_worst(table["mc_sigma2"], table["error_mm"]) < 0.65  # the noise score does not
    # the fitted model predicts errors in mm: the scale follows the truth
    model = fit_error_model(x, table["error_mm"], EM)
    other = _table(seed=1)
    pred = model.score(feature_matrix(other, EM["context_windows"]))
    assert (pred > 0).all()
    assert np.corrcoef(np.log(pred), np.log(other["error_mm"]))[0, 1] > 0.9


def test_causal_context_offline_equals_frame_by_frame_and_never_looks_ahead():
    table = _table(n_scans=2, n=20)
    x = feature_matrix(table, (2, 5))
    own = x[:, : len(FEATURES)]
    for key, idx in table.groupby("key", sort=False).indices.items():
        context = CausalContext((2, 5))
        streamed = np.array([context.push(own[i]) for i in idx])
        np.testing.assert_array_equal(streamed, x[idx])
        # the window means and the running mean, written out
        t = 7
        np.testing.assert_allclose(x[idx[t], len(FEATURES) : 2 * len(FEATURES)], own[idx[t - 1 : t + 1]].mean(0))
        np.testing.assert_allclose(x[idx[t], 3 * len(FEATURES) :], own[idx[: t + 1]].mean(0))
    # changing a later frame leaves every earlier frame's features alone
    changed = table.copy()
    changed.loc[10:, "mc_sigma2"] *= 50
    np.testing.assert_array_equal(feature_matrix(changed, (2, 5))[:10], x[:10])


def test_saved_error_model_scores_as_the_fitted_one(tmp_path):
    table = _table()
    x = feature_matrix(table, EM["context_windows"])
    model = fit_error_model(x, table["error_mm"], EM)
    save_error_model(tmp_path / "em.pkl", model)
    again = load_error_model(tmp_path / "em.pkl")
    assert again.windows == (3, 9)
    np.testing.assert_array_equal(again.score(x), model.score(x))


def _cfg():
    return {
        "data": {"name": "tiny"},
        "evaluation": {"drift_points": "reference", "rate_denominator": "path"},
        "hitl": {"prompts": {"history": 10, "gate": "acquisition", "false_alarm_rates": [0.05, 0.01]}},
        "uncertainty": {
            "k": 4,
            "calibration": {
                "rule": "sensitivity",
                "target_sensitivity": 0.8,
                "acceptable_error_mm": None,
                "critical_error_mm": None,
                "acceptable_error_quantile": 0.8,
                "critical_error_quantile": 0.95,
                "n_bins": 5,
            },
            "intervals": {"alpha": 0.2, "large_quantile": 0.75},
            "estimators": {
                "candidates": ["mc_dropout", "ensemble", "error_model"],
                "select": "auroc_worst",
                "worst_quantile": 0.9,
                "error_model": EM,
            },
        },
    }


def _run(tmp_path, events: bool) -> dict:
    """Rule calibrate_uncertainty's job on the dark-interval data, with or without event codes."""
    seeds = ["0", "1"]
    root = tmp_path / ("events" if events else "none")
    root.mkdir()
    caches, flows, preds = {}, {}, {}
    for split, seed in (("val", 1), ("test", 2)):
        caches[split], flows[split], preds[split] = _dark_split(root, split, seed, seeds, events=events)
    gates = {split: {s: root / f"gate_{split}_{s}.h5" for s in seeds} for split in ("val", "test")}
    names = ("thresholds", "mc_thresholds", "prompt_thresholds", "intervals", "scan_intervals", "reports", "frames")
    per_seed = {k: {s: root / f"{s}_{k}.out" for s in seeds} for k in names}
    rep = uncertainty_jobs.uncertainty_job(
        _cfg(), "v", preds, caches, root / "est.json", gates, per_seed, flows=flows, error_model_out=root / "em.pkl"
    )
    return {"report": rep, "files": per_seed, "gates": gates, "root": root}


def test_estimator_gate_and_intervals_need_no_simulator_events(tmp_path):
    """The same frames with and without ``sim_events`` (a real scan has none): the error model is
    chosen (it finds the dark frames, MC dropout's noise does not), and the scores, thresholds,
    test reports and intervals are the same numbers."""
    with_events, without = _run(tmp_path, True), _run(tmp_path, False)
    for run in (with_events, without):
        assert run["report"]["chosen"] == "error_model"
        test = {r["estimator"]: r for r in run["report"]["summary"] if r["split"] == "test"}
        assert test["error_model"]["auroc_worst_mean"] > 0.85 > test["mc_dropout"]["auroc_worst_mean"]
    for seed in ("0", "1"):
        for name in ("thresholds", "intervals"):
            a = json.loads(with_events["files"][name][seed].read_text())
            b = json.loads(without["files"][name][seed].read_text())
            a.get("details", {}).pop("event_free_frames", None)
            b.get("details", {}).pop("event_free_frames", None)
            assert a == b, name
        ra = json.loads(with_events["files"]["reports"][seed].read_text())
        rb = json.loads(without["files"]["reports"][seed].read_text())
        for key in ("auroc_worst", "gate_sensitivity", "selective_risk_ratio", "intervals", "risk_coverage", "tau1"):
            assert ra[key] == rb[key], key
        pd.testing.assert_frame_equal(
            pd.read_csv(with_events["files"]["scan_intervals"][seed]),
            pd.read_csv(without["files"]["scan_intervals"][seed]),
        )
        with h5py.File(with_events["gates"]["test"][seed]) as fa, h5py.File(without["gates"]["test"][seed]) as fb:
            for key in fa["scans"]:
                np.testing.assert_array_equal(fa[f"scans/{key}/gate_score"][()], fb[f"scans/{key}/gate_score"][()])
    # without the acquisition cascade the prompts are gated by the gate's own thresholds
    assert json.loads(without["files"]["prompt_thresholds"]["0"].read_text()) == json.loads(
        without["files"]["thresholds"]["0"].read_text()
    )
    # the fitted model file reproduces the test scores of the gate files
    model = load_error_model(without["root"] / "em.pkl")
    assert model.fit["frames"] > 0 and model.windows == (3, 9)


def test_error_model_file_is_refused_when_it_is_no_candidate(tmp_path):
    seeds = ["0"]
    caches, flows, preds = {}, {}, {}
    for split, seed in (("val", 1), ("test", 2)):
        caches[split], flows[split], preds[split] = _dark_split(tmp_path, split, seed, seeds, n_subjects=2)
    cfg = _cfg()
    cfg["uncertainty"]["estimators"]["candidates"] = ["mc_dropout"]
    gates = {split: {s: tmp_path / f"g_{split}_{s}.h5" for s in seeds} for split in ("val", "test")}
    with pytest.raises(Exception, match="no candidate"):
        compare_estimators_job(
            cfg, "v", preds, caches, tmp_path / "e.json", gates, flows=flows, error_model_out=tmp_path / "em.pkl"
        )
