"""The estimator comparison job on constructed predictions of three seeds where the answer is known:
the seeds disagree exactly on the frames they get wrong, MC-dropout sigma^2 is noise."""

import h5py
import numpy as np
import pandas as pd
import pytest

from ultrasodm.core.geometry import chain_local, params_to_matrix
from ultrasodm.data.preprocess import write_cache
from ultrasodm.hitl import uncertainty_jobs
from ultrasodm.hitl.compare import compare_estimators_job, gate_estimator
from ultrasodm.uncertainty.gate import load_thresholds

H, W, N = 24, 32, 60
S = np.diag([0.5, 0.5, 1.0, 1.0])
SEEDS = ["0", "1", "2"]
CFG = {
    "data": {"name": "tiny"},
    "uncertainty": {
        "k": 4,
        "calibration": {
            "rule": "isotonic",
            "acceptable_error_mm": None,
            "critical_error_mm": None,
            "acceptable_error_quantile": 0.8,
            "critical_error_quantile": 0.95,
            "n_bins": 5,
        },
        "estimators": {
            "candidates": ["mc_dropout", "ensemble", "heteroscedastic", "combined"],
            "select": "auroc_worst",
            "worst_quantile": 0.9,
        },
    },
}


def _split(tmp_path, name: str, seed: int, aleatoric: bool):
    """A cache of 2 scans and, per training seed, an MC file: on the hard frames (15 %) every seed
    adds its own large x-shift (so they err and disagree), elsewhere a tiny one; sigma2 is random."""
    rng = np.random.default_rng(seed)
    items, preds = [], {s: {} for s in SEEDS}
    for k in range(2):
        steps = np.column_stack([np.zeros((N - 1, 3)), rng.normal([0, 0.5, 0], 0.05, (N - 1, 3))])
        key = f"sub{seed:03d}__scan{k}"
        frames = rng.integers(0, 255, (N, H, W), dtype=np.uint8)
        items.append(
            {
                "key": key,
                "subject": f"{seed:03d}",
                "scan": f"scan{k}",
                "frames": frames,
                "tforms": chain_local(params_to_matrix(steps)),
                "events": np.zeros(N, np.uint8),
            }
        )
        hard = rng.random(N - 1) < 0.15
        for s in SEEDS:
            noisy = steps.copy()
            noisy[:, 3] += np.where(hard, rng.normal(0, 2.0, N - 1), rng.normal(0, 0.01, N - 1))
            preds[s][key] = {
                "global_pred": chain_local(params_to_matrix(noisy)),
                "local_params_pred": noisy,
                "sigma2": np.r_[0.0, rng.uniform(0, 1, N - 1)],
                # random and large: it swamps the ensemble's variance in `combined`
                "aleatoric": np.r_[0.0, rng.uniform(0, 100, N - 1)],
            }
    cache = tmp_path / f"{name}_cache.h5"
    write_cache(cache, items, S_orig=S, C=np.eye(4), orig_size=(H, W), split=name)
    paths = {}
    for s in SEEDS:
        paths[s] = tmp_path / f"{name}_seed{s}.h5"
        with h5py.File(paths[s], "w") as f:
            for key, p in preds[s].items():
                for field, v in p.items():
                    if field != "aleatoric" or aleatoric:
                        f[f"scans/{key}/{field}"] = v
    return cache, paths


@pytest.mark.parametrize("aleatoric", [True, False])
def test_compare_chooses_the_ensemble_and_writes_gate_files(tmp_path, aleatoric):
    caches, preds = {}, {}
    for split, seed in (("val", 1), ("test", 2)):
        caches[split], preds[split] = _split(tmp_path, split, seed, aleatoric)
    gates = {split: {s: tmp_path / f"gate_{split}_{s}.h5" for s in SEEDS} for split in ("val", "test")}
    rep = compare_estimators_job(CFG, "v", preds, caches, tmp_path / "est.json", gates)
    expected = ["mc_dropout", "ensemble", "heteroscedastic", "combined"] if aleatoric else ["mc_dropout", "ensemble"]
    assert rep["estimators"] == expected and rep["chosen"] == "ensemble"
    by = {(r["split"], r["estimator"]): r for r in rep["summary"]}
    assert by[("test", "ensemble")]["auroc_worst_mean"] > 0.9  # the seeds disagree where they are wrong
    assert abs(by[("test", "mc_dropout")]["auroc_worst_mean"] - 0.5) < 0.2  # random sigma2
    assert gate_estimator(gates["test"]["0"]) == "ensemble"
    with h5py.File(gates["test"]["1"]) as f:
        g = f["scans/sub002__scan0"]
        np.testing.assert_array_equal(g["gate_score"][()], g["score_ensemble"][()])
        assert g["score_mc_dropout"].shape == (N,)

    # the calibration reads the gate files: thresholds of the chosen estimator, and the paper's apart
    out = {k: tmp_path / k for k in ("th.json", "mc.json", "rep.json", "frames.csv")}
    report = uncertainty_jobs.calibrate_uncertainty_job(
        CFG,
        "v",
        1,
        gates["val"]["1"],
        caches["val"],
        gates["test"]["1"],
        caches["test"],
        out["th.json"],
        out["rep.json"],
        out["frames.csv"],
        mc_thresholds_out=out["mc.json"],
    )
    th, mc = load_thresholds(out["th.json"]), load_thresholds(out["mc.json"])
    assert th.details["estimator"] == "ensemble" and mc.details["estimator"] == "mc_dropout"
    assert th.tau2 != mc.tau2
    assert report["estimator"] == "ensemble" and report["auroc_worst"] > 0.9
    frames = pd.read_csv(out["frames.csv"])
    assert set(frames["estimator"]) == {"ensemble"} and "score_mc_dropout" in frames
    # the gate flags the bad frames: most frames above the acceptable error are caution / critical
    assert report["gate_sensitivity"] > 0.7

    # the estimator table and figure of the report
    table = uncertainty_jobs.estimator_table({"v": rep})
    assert set(table["estimator"]) == set(expected) and table.loc[table["gate"], "estimator"].eq("ensemble").all()
    uncertainty_jobs.summarize_uncertainty_job(
        {"a": out["rep.json"]},
        tmp_path / "cal.csv",
        tmp_path / "rel.png",
        None,
        estimators=[tmp_path / "est.json"],
        estimators_out=tmp_path / "est.csv",
    )
    assert (tmp_path / "rel.png").stat().st_size > 0
    assert len(pd.read_csv(tmp_path / "est.csv")) == 2 * len(expected)


def test_uncertainty_job_compares_then_calibrates_every_seed(tmp_path, capsys):
    """Rule calibrate_uncertainty (one job per variant): step compare_estimators over all seeds,
    then step calibrate_uncertainty of each seed on its gate files; the same files as the steps
    run one after the other. Without a heteroscedastic head: MC dropout and the ensemble."""
    caches, preds = {}, {}
    for split, seed in (("val", 1), ("test", 2)):
        caches[split], preds[split] = _split(tmp_path, split, seed, False)

    def outs(tag):
        d = tmp_path / tag
        gates = {split: {s: d / f"gate_{split}_{s}.h5" for s in SEEDS} for split in ("val", "test")}
        names = {"thresholds": "th.json", "mc_thresholds": "mc.json", "reports": "rep.json", "frames": "f.csv"}
        return d / "est.json", gates, {k: {s: d / f"{s}_{v}" for s in SEEDS} for k, v in names.items()}

    est, gates, per_seed = outs("job")
    capsys.readouterr()
    result = uncertainty_jobs.uncertainty_job(CFG, "v", preds, caches, est, gates, per_seed)
    log = capsys.readouterr().err
    for name in ("compare_estimators", *(f"calibrate_uncertainty seed{s}" for s in SEEDS)):
        assert f"step {name}: " in log
    assert result["estimators"] == ["mc_dropout", "ensemble"] and result["chosen"] == "ensemble"
    assert set(result["calibration"]) == set(SEEDS)
    got = uncertainty_jobs.estimator_metrics_of_seed(result, 1)  # what seed 1's MLflow run gets
    want = next(r for r in result["splits"]["test"]["ensemble"] if r["seed"] == 1)["auroc_worst"]
    assert got["test_auroc_worst_ensemble"] == want and set(got) == {
        f"{split}_{m}_{e}"
        for split in ("val", "test")
        for m in ("auroc_worst", "spearman")
        for e in result["estimators"]
    }
    for s in SEEDS:
        assert load_thresholds(per_seed["thresholds"][s]).details["estimator"] == "ensemble"
        assert load_thresholds(per_seed["mc_thresholds"][s]).details["estimator"] == "mc_dropout"

    est2, gates2, per_seed2 = outs("alone")
    compare_estimators_job(CFG, "v", preds, caches, est2, gates2)
    ref = uncertainty_jobs.calibrate_uncertainty_job(
        CFG,
        "v",
        2,
        gates2["val"]["2"],
        caches["val"],
        gates2["test"]["2"],
        caches["test"],
        per_seed2["thresholds"]["2"],
        per_seed2["reports"]["2"],
        per_seed2["frames"]["2"],
        mc_thresholds_out=per_seed2["mc_thresholds"]["2"],
    )
    assert result["calibration"]["2"]["tau1"] == pytest.approx(ref["tau1"])
    pd.testing.assert_frame_equal(pd.read_csv(per_seed["frames"]["2"]), pd.read_csv(per_seed2["frames"]["2"]))


def test_one_seed_without_variance_head_has_only_the_paper_estimator(tmp_path):
    caches, preds = {}, {}
    for split, seed in (("val", 1), ("test", 2)):
        caches[split], p = _split(tmp_path, split, seed, False)
        preds[split] = {"0": p["0"]}
    gates = {split: {"0": tmp_path / f"gate_{split}.h5"} for split in ("val", "test")}
    rep = compare_estimators_job(CFG, "v", preds, caches, tmp_path / "est.json", gates)
    assert rep["estimators"] == ["mc_dropout"] and rep["chosen"] == "mc_dropout"
    assert gate_estimator(gates["val"]["0"]) == "mc_dropout"
