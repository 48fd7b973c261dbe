"""The HITL rule jobs on a tiny constructed split: per-frame table, calibration files, prompt
evaluation against events, summaries and figures."""

import h5py
import numpy as np
import pandas as pd
import pytest

from testkit.hitl import left_wedge, speckle_scan
from ultrasodm.core.geometry import chain_local, params_to_matrix
from ultrasodm.data.preprocess import write_cache
from ultrasodm.hitl import prompt_jobs, uncertainty_jobs
from ultrasodm.hitl.frames import frame_table
from ultrasodm.priors.flow import flow_estimator, scan_flow
from ultrasodm.uncertainty.gate import load_thresholds

H, W, N = 48, 64, 40
S = np.diag([0.9, 0.9, 1.0, 1.0])
C = np.eye(4)
CFG = {
    "data": {"name": "tiny"},
    "uncertainty": {
        "k": 4,
        "calibration": {
            "acceptable_error_mm": None,
            "critical_error_mm": None,
            "acceptable_error_quantile": 0.6,
            "critical_error_quantile": 0.9,
            "n_bins": 5,
        },
        "estimators": {"worst_quantile": 0.9},
    },
    "hitl": {
        "prompts": {
            "generator": "rules",
            "history": 10,
            "contact_asymmetry": 0.2,
            "contact_brightness_ratio": 0.95,
            "blur_sharpness_ratio": 0.6,
            "slip_dx_mm": 1.0,
            "fast_speed_ratio": 2.5,
            "fast_elevational_decorrelation": 0.3,
        }
    },
}


def _split(tmp_path, name, seed):
    """A cache of 2 scans and an MC prediction whose local error grows with its sigma^2."""
    rng = np.random.default_rng(seed)
    items, preds = [], {}
    for s in range(2):
        frames, _ = speckle_scan(N, H, W, seed=seed * 10 + s)
        events = np.zeros(N, np.uint8)
        events[20:26] = 2  # poor contact: left wedge dark
        for t in range(20, 26):
            frames[t][left_wedge(H, W)] *= 0.1
        steps = np.column_stack([np.zeros((N - 1, 3)), rng.normal([0, 0.5, 0], 0.05, (N - 1, 3))])
        tforms = chain_local(params_to_matrix(steps))
        key = f"sub{seed:03d}__scan{s}"
        items.append(
            {
                "key": key,
                "subject": f"{seed:03d}",
                "scan": f"scan{s}",
                "frames": np.clip(frames, 0, 255).astype(np.uint8),
                "tforms": tforms,
                "events": events,
            }
        )
        sigma2 = rng.uniform(0.01, 1.0, N - 1)
        noisy = steps.copy()
        noisy[:, 3] += np.sqrt(sigma2)  # x-translation error of sqrt(sigma^2) mm
        preds[key] = (chain_local(params_to_matrix(noisy)), np.r_[0.0, sigma2])
    cache = tmp_path / f"{name}_cache.h5"
    write_cache(cache, items, S_orig=S, C=C, orig_size=(H, W), split=name)
    pred = tmp_path / f"{name}_pred.h5"
    with h5py.File(pred, "w") as f:
        for key, (g, s2) in preds.items():
            f[f"scans/{key}/global_pred"] = g
            f[f"scans/{key}/sigma2"] = s2
    flow = tmp_path / f"{name}_flow.h5"
    with h5py.File(flow, "w") as f:
        for it in items:
            f[f"scans/{it['key']}/flow"] = scan_flow(it["frames"], flow_estimator("dis"))
    return cache, pred, flow


def test_calibration_and_prompt_jobs_end_to_end(tmp_path):
    val_cache, val_pred, _ = _split(tmp_path, "val", 1)
    test_cache, test_pred, test_flow = _split(tmp_path, "test", 2)

    table = frame_table(test_pred, test_cache)
    assert len(table) == 2 * (N - 1)
    # error of a pure x-shift of sqrt(sigma^2) mm is sqrt(sigma^2) at every corner
    np.testing.assert_allclose(table["error_mm"], np.sqrt(table["gate_score"]), rtol=1e-9)

    out = {k: tmp_path / f"{k}" for k in ("th.json", "rep.json", "frames.csv")}
    rep = uncertainty_jobs.calibrate_uncertainty_job(
        CFG, "v", 0, val_pred, val_cache, test_pred, test_cache, out["th.json"], out["rep.json"], out["frames.csv"]
    )
    th = load_thresholds(out["th.json"])
    val = frame_table(val_pred, val_cache)
    # error = sqrt(sigma^2) exactly (monotone), so tau is the first validation sigma^2 whose error
    # reaches the error level
    for tau, q in ((th.tau1, 0.6), (th.tau2, 0.9)):
        level = np.quantile(val["error_mm"], q)
        assert tau == pytest.approx(val.loc[val["error_mm"] >= level, "gate_score"].min(), rel=1e-12)
    assert rep["auroc_unacceptable"] == pytest.approx(1.0) and rep["spearman_rho"] == pytest.approx(1.0)
    frames = pd.read_csv(out["frames.csv"])
    assert set(frames["level"]) == {"safe", "caution", "critical"}

    conf, summ, pf = tmp_path / "conf.csv", tmp_path / "summ.json", tmp_path / "pframes.csv"
    s = prompt_jobs.evaluate_prompts_job(CFG, "v", 0, test_pred, test_cache, test_flow, out["th.json"], conf, summ, pf)
    # ungated, every poor-contact frame at the wedge onset and inside it gets the contact prompt
    assert s["ungated"]["per_event"]["poor_contact"]["share_expected_prompt"] >= 0.8
    # two 6-frame contact losses, the only events with a prompt: frames 1-5 of each, then one each
    assert [b["frames"] for b in s["gated"]["by_event_frame"]] == [10, 2, 0]
    counts = pd.read_csv(conf)
    assert counts.groupby("mode")["count"].sum().tolist() == [2 * (N - 1)] * 2
    gated = pd.read_csv(pf)
    assert (gated.loc[gated["level"] == "safe", "prompt_gated"] == "(no prompt)").all()
    assert (gated.loc[gated["event"] == 0, "event_frame"] == 0).all() and gated["event_frame"].max() > 1

    table_out = tmp_path / "unc.csv"
    uncertainty_jobs.summarize_uncertainty_job(
        {"a": out["rep.json"]}, table_out, tmp_path / "rel.png", tmp_path / "rel.pdf"
    )
    assert (tmp_path / "rel.png").stat().st_size > 0 and (tmp_path / "rel.pdf").stat().st_size > 0
    assert list(pd.read_csv(table_out)["seed"].astype(str)) == ["0", "mean", "sd"]
    acc = prompt_jobs.plot_prompts_job(
        {0: conf}, {0: summ}, tmp_path / "acc.csv", tmp_path / "c.png", tmp_path / "c.pdf"
    )
    assert set(acc["mode"]) == {"gated", "ungated"} and (tmp_path / "c.png").exists()


def test_saliency_examples_prefer_one_flagged_frame_per_event():
    table = pd.DataFrame(
        {
            "key": ["a"] * 6,
            "frame": range(1, 7),
            "event": [0, 2, 2, 1, 0, 3],
            "gate_score": [0.9, 0.5, 0.6, 0.2, 0.8, 0.1],
            "level": ["critical", "caution", "critical", "caution", "safe", "caution"],
        }
    )
    picked = prompt_jobs.pick_examples(table, 3)
    assert picked["frame"].tolist() == [3, 4, 6]  # contact (most uncertain of its two), rapid, gain
    assert prompt_jobs.pick_examples(table, 5)["frame"].tolist() == [3, 4, 6, 1, 2]  # then by sigma^2; never safe
    calm = table.assign(level="safe")
    assert prompt_jobs.pick_examples(calm, 2)["frame"].tolist() == [3, 4]  # nothing flagged: the same order


def test_predict_job_runs_both_splits_as_the_step_alone(tmp_path, capsys):
    """Rule predict_uncertainty: MC-dropout prediction of validation and test in one process,
    each step named in the log; the same files as the step run alone."""
    import torch

    from testkit.config import tiny_config
    from testkit.models import write_tiny_split
    from ultrasodm.models.registry import build_model, model_record
    from ultrasodm.models.variants import variant_spec
    from ultrasodm.training.data import SplitFiles

    cfg = tiny_config()
    cfg["uncertainty"]["k"] = 3
    cfg["tracking"] = None
    torch.manual_seed(0)
    model = build_model("flow", cfg, None)
    with torch.no_grad():
        for p in model.regressor.parameters():
            p.normal_(0, 0.5)
    model.set_target_stats(np.array([0, 0, 0, 0, 0, 0.5]), np.full(6, 0.1))
    ckpt = tmp_path / "model.pt"
    torch.save(
        model_record(model, variant_spec(cfg, "flow"), None, target_mean=[0.0] * 6, target_scale=[1.0] * 6), ckpt
    )
    files = {}
    for i, split in enumerate(("val", "test")):
        f = write_tiny_split(tmp_path / "data", split, n_scans=3, n_frames=12, seed=i)
        files[split] = SplitFiles(str(f["cache"]), str(f["flow"]))

    preds = {s: tmp_path / "job" / f"{s}.h5" for s in files}
    capsys.readouterr()
    uncertainty_jobs.predict_job(cfg, ckpt, files, preds)
    log = capsys.readouterr().err
    for name in ("predict_uncertainty val", "predict_uncertainty test"):
        assert f"step {name}: " in log

    alone = {s: tmp_path / "alone" / f"{s}.h5" for s in files}
    for s in files:
        uncertainty_jobs.predict_uncertainty_job(cfg, ckpt, files[s], alone[s], s)
        with h5py.File(preds[s]) as a, h5py.File(alone[s]) as b:
            assert set(a["scans"]) == set(b["scans"])
            for key in b["scans"]:
                np.testing.assert_allclose(a[f"scans/{key}/sigma2"][()], b[f"scans/{key}/sigma2"][()], rtol=1e-12)
                assert np.ptp(b[f"scans/{key}/sigma2"][1:]) > 0  # K dropout passes that differ


def test_learned_prompts_name_the_cause_stages_causes_beside_the_rules(tmp_path):
    """generator 'learned': the gated prompts are the cause stage's most probable causes of the
    flagged frames, the rules stay as the 'gated_rules' row (the rules generator's gated prompts),
    and the figure and table show all three modes; without a cause stage the rules prompt, and say so."""
    from testkit.hitl import cause_scans
    from ultrasodm.core.errors import DataError
    from ultrasodm.hitl.prompts import NO_PROMPT, PROMPT_OF_CAUSE, cause_prompts
    from ultrasodm.uncertainty.acquisition import fit_cascade
    from ultrasodm.uncertainty.acquisition_model import as_cascade, load_classifier, save_classifier
    from ultrasodm.uncertainty.gate import gate_levels

    val_cache, val_pred, _ = _split(tmp_path, "val", 1)
    test_cache, test_pred, test_flow = _split(tmp_path, "test", 2)
    th, rep, fr = (tmp_path / k for k in ("th.json", "rep.json", "frames.csv"))
    uncertainty_jobs.calibrate_uncertainty_job(CFG, "v", 0, val_pred, val_cache, test_pred, test_cache, th, rep, fr)
    train = cause_scans(np.random.default_rng(0), range(4), history=10)
    stage1, stage2, cause, fit = fit_cascade(train, n_folds=2, history=10, cause_codes=tuple(PROMPT_OF_CAUSE))
    save_classifier(tmp_path / "acq.json", as_cascade(stage1, stage2, 10, 0.5, fit, cause))
    learned = {**CFG, "hitl": {"prompts": {**CFG["hitl"]["prompts"], "generator": "learned"}}}

    def run(cfg, name, classifier=None):
        paths = [tmp_path / f"{name}_{k}" for k in ("conf.csv", "summ.json", "frames.csv")]
        s = prompt_jobs.evaluate_prompts_job(
            cfg, "v", 0, test_pred, test_cache, test_flow, th, *paths, classifier=classifier
        )
        return s, paths

    s, (conf, summ, pf) = run(learned, "learned", tmp_path / "acq.json")
    rules, _ = run(CFG, "rules")
    assert s["generator"] == "learned" and s["modes"] == ["gated", "gated_rules", "ungated"]
    assert s["gated_rules"] == rules["gated"] and s["ungated"] == rules["ungated"]
    table = frame_table(test_pred, test_cache, test_flow, history=10)
    clf = load_classifier(tmp_path / "acq.json")
    levels = gate_levels(table["gate_score"].to_numpy(), load_thresholds(th).tau1, load_thresholds(th).tau2)
    expected = cause_prompts(clf.cause_probabilities(table, clf.held_diagnostics(table)), clf.cause.classes_, levels)
    frames = pd.read_csv(pf)
    assert frames["prompt_gated"].tolist() == [NO_PROMPT if p is None else p for p in expected]
    assert frames["prompt_gated"].nunique() >= 2 and "prompt_gated_rules" in frames
    acc = prompt_jobs.plot_prompts_job(
        {0: conf}, {0: summ}, tmp_path / "acc.csv", tmp_path / "c.png", tmp_path / "c.pdf"
    )
    rows = acc[acc["seed"].astype(str) == "0"].set_index("mode")
    assert list(rows.index) == ["gated", "gated_rules", "ungated"]
    assert rows["generator"].tolist() == ["learned", "rules", "rules"]
    assert rows.loc["gated_rules", "accuracy"] == rules["gated"]["accuracy"]

    with pytest.raises(DataError, match="'learned' needs the acquisition classifier file"):
        run(learned, "missing")
    save_classifier(tmp_path / "two.json", as_cascade(stage1, stage2, 10, 0.5, fit))  # no cause stage
    fallback, _ = run(learned, "fallback", tmp_path / "two.json")
    assert fallback["generator"] == "rules" and "no cause stage" in fallback["generator_note"]
    assert fallback["modes"] == ["gated", "ungated"] and fallback["gated"] == rules["gated"]
