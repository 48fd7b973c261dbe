"""Applying a trained model to new scans (ultrasodm.submission.apply): the same inputs and numbers as the
pipeline's predict_scans, both TUS-REC layouts, MC-dropout + gate, refusal of a wrong checkpoint,
and the command line predict -> export -> score round trip."""

from __future__ import annotations

import json

import h5py
import numpy as np
import pandas as pd
import pytest
import torch

from testkit.config import tiny_config
from testkit.tinydata import H, W, make_tiny_dataset
from ultrasodm.cli import main as cli_main
from ultrasodm.core import geometry
from ultrasodm.core.errors import ConfigError, DataError
from ultrasodm.data import io
from ultrasodm.data.preprocess import preprocess_split
from ultrasodm.data.validate import run_validation
from ultrasodm.metrics import tusrec_metrics
from ultrasodm.models.registry import build_model, model_record
from ultrasodm.models.variants import variant_spec
from ultrasodm.predict import scan
from ultrasodm.predict.window import predict_scans
from ultrasodm.priors.contrastive import ContrastiveConfig, FrameEncoder, embed_cache, save_encoder
from ultrasodm.priors.flow import precompute_flow
from ultrasodm.priors.grouping import group_file
from ultrasodm.submission import apply, selection
from ultrasodm.training.data import SplitFiles
from ultrasodm.uncertainty.acquisition_features import INPUTS, diagnostic_table
from ultrasodm.uncertainty.acquisition_model import AcquisitionClassifier, save_classifier, scan_scores
from ultrasodm.uncertainty.gate import Thresholds, gate_levels, save_thresholds

MODEL_SIZE = (16, 24)  # model resolution (h, w); the tiny data are 24 x 32
E = 3  # contrastive embedding size


@pytest.fixture(scope="module")
def cfg():
    return tiny_config()


def _save_model(path, cfg, variant: str, seed: int = 0, record_variant=None):
    """A tiny untrained model of ``variant`` with a random (not zero) last layer, so its poses
    depend on the frames and MC-dropout has variance; saved like train_model does."""
    torch.manual_seed(seed)
    embedding_dim = E if variant.startswith("ultrasodm") else None
    model = build_model(variant, cfg, embedding_dim)
    with torch.no_grad():
        for p in model.regressor.parameters():
            p.normal_(0, 0.5)
    model.set_target_stats(np.array([0, 0, 0, 0, 0, 0.5]), np.full(6, 0.1))
    spec = variant_spec(cfg, record_variant or variant)
    torch.save(model_record(model, spec, embedding_dim, target_mean=[0.0] * 6, target_scale=[1.0] * 6), path)
    return path


def _save_encoder(path):
    torch.manual_seed(1)
    save_encoder(path, FrameEncoder(embedding_dim=E, width=4), ContrastiveConfig(), MODEL_SIZE)
    return path


# --------------------------------------------------------------------------- refusal
def test_first_state_mismatch_names_the_key():
    a = {"x.weight": torch.zeros(2, 3), "y": torch.zeros(1)}
    assert scan.first_state_mismatch(a, dict(a)) is None
    assert "'x.weight' has shape [3, 3]" in scan.first_state_mismatch(
        a, {"x.weight": torch.zeros(3, 3), "y": torch.zeros(1)}
    )
    assert "'y' is missing" in scan.first_state_mismatch(a, {"x.weight": torch.zeros(2, 3)})
    assert "'z' is in the checkpoint" in scan.first_state_mismatch(a, {**a, "z": torch.zeros(1)})


def test_checkpoint_whose_config_does_not_match_its_weights_is_refused(tmp_path, cfg, capsys):
    """Weights of the baseline variant stored with the config of cnn_of: refused in one line."""
    bad = _save_model(tmp_path / "bad.pt", cfg, "baseline", record_variant="cnn_of")
    with pytest.raises(DataError, match=r"bad\.pt: weights do not match the config of variant 'cnn_of'.*'"):
        scan.load_checkpoint(bad)
    root = make_tiny_dataset(tmp_path / "d", n_subjects=1, n_frames=6)
    code = cli_main(
        [
            "predict",
            "--checkpoint",
            str(bad),
            "--data",
            str(root),
            "--out",
            str(tmp_path / "o"),
            "--image-size",
            *map(str, MODEL_SIZE),
        ]
    )
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 1 and len(err) == 1 and "bad.pt: weights do not match" in err[0]
    assert not (tmp_path / "o" / "predictions.h5").exists()
    good = _save_model(tmp_path / "good.pt", cfg, "cnn_of")
    model, record = scan.load_checkpoint(good)
    assert record["variant"] == "cnn_of" and not model.training
    # the model resolution comes from the checkpoint when it records one (train_model does)
    with pytest.raises(ConfigError, match=r"good\.pt: the checkpoint does not record its image size"):
        scan.ScanPredictor(good, scan.ApplySettings())
    record["image_size"] = list(MODEL_SIZE)
    torch.save(record, tmp_path / "sized.pt")
    assert scan.ScanPredictor(tmp_path / "sized.pt", scan.ApplySettings()).image_size == tuple(MODEL_SIZE)


def test_gate_needs_mc_and_priors_need_the_encoder(tmp_path, cfg):
    ckpt = _save_model(tmp_path / "m.pt", cfg, "ultrasodm")
    with pytest.raises(ConfigError, match="encoder"):
        scan.ScanPredictor(ckpt, scan.ApplySettings(image_size=MODEL_SIZE))
    save_thresholds(tmp_path / "t.json", Thresholds(0.1, 0.2))
    with pytest.raises(ConfigError, match="MC-dropout"):
        scan.ScanPredictor(
            ckpt,
            scan.ApplySettings(
                image_size=MODEL_SIZE, encoder=_save_encoder(tmp_path / "e.pt"), calibration=tmp_path / "t.json"
            ),
        )
    # another estimator's thresholds: the acquisition estimator's gate its classifier's score, so
    # they need the classifier; no single model gives the seed ensemble's score
    encoder = _save_encoder(tmp_path / "e.pt")
    for estimator, message in (
        ("acquisition", r"acquisition\.json: thresholds of the 'acquisition' estimator: give its classifier"),
        ("ensemble", r"ensemble\.json: thresholds of the 'ensemble' estimator, which one model"),
    ):
        save_thresholds(tmp_path / f"{estimator}.json", Thresholds(0.9, 0.99, details={"estimator": estimator}))
        settings = scan.ApplySettings(
            image_size=MODEL_SIZE, encoder=encoder, calibration=tmp_path / f"{estimator}.json", mc_samples=4
        )
        with pytest.raises(ConfigError, match=message):
            scan.ScanPredictor(ckpt, settings)


def test_gate_calibration_uses_the_chosen_estimator_where_it_applies(tmp_path):
    """apply_best_model's thresholds: the gate's estimator when one model gives its score here
    (MC dropout, the acquisition classifier), else MC dropout's."""
    paths = {}
    for name in ("mc_dropout", "acquisition", "ensemble"):
        paths[name] = tmp_path / f"{name}.json"
        save_thresholds(paths[name], Thresholds(0.1, 0.2, details={"estimator": name}))
    mc = {"0": paths["mc_dropout"]}
    assert apply.gate_calibration("0", {"0": paths["acquisition"]}, mc, "best") == paths["acquisition"]
    assert apply.gate_calibration("0", {"0": paths["ensemble"]}, mc, "best") == paths["mc_dropout"]
    assert apply.gate_calibration("0", None, None, "best") is None
    with pytest.raises(DataError, match=r"best: no gate thresholds for seed 1"):
        apply.gate_calibration("1", {"0": paths["ensemble"]}, mc, "best")


def test_acquisition_gate_on_raw_scans_scores_what_the_hitl_gate_scores(tmp_path, cfg):
    """The acquisition gate of apply (a variant without flow: the diagnostics' flow is computed for
    them) gives, from the raw scans, the classifier's scores of the preprocess cache and the
    precomputed flow (what calibrate_uncertainty gates), and levels by the thresholds."""
    root = make_tiny_dataset(tmp_path / "data", n_subjects=2, n_frames=12, seed=3)
    report = tmp_path / "report.json"
    run_validation(root, report, min_frames=4)
    split = tmp_path / "split.json"
    split.write_text(json.dumps({"train": ["000"], "val": [], "test": ["001"]}))
    cache, flow = tmp_path / "cache.h5", tmp_path / "flow.h5"
    preprocess_split(report, split, "test", cache, MODEL_SIZE)
    precompute_flow(cache, flow, cfg["flow"])
    rng = np.random.default_rng(0)
    n = len(INPUTS)
    clf = AcquisitionClassifier(
        inputs=INPUTS,
        classes_=np.array([0, 1]),
        mean=np.zeros(n),
        scale=np.ones(n),
        coef=rng.normal(0, 1.0, (1, n)),
        intercept=np.zeros(1),
        history=5,
    )
    save_classifier(tmp_path / "acquisition.json", clf)
    expected = scan_scores(clf, diagnostic_table(cache, flow, history=5))
    tau1, tau2 = np.quantile(np.concatenate([v[1:] for v in expected.values()]), [0.3, 0.7])
    save_thresholds(tmp_path / "t.json", Thresholds(float(tau1), float(tau2), details={"estimator": "acquisition"}))
    settings = scan.ApplySettings(
        image_size=MODEL_SIZE,
        window=4,
        flow=cfg["flow"],
        calibration=tmp_path / "t.json",
        acquisition=tmp_path / "acquisition.json",
    )
    ckpt = _save_model(tmp_path / "model.pt", cfg, "baseline")
    apply.predict_root(ckpt, root, tmp_path / "out", settings, subjects=["001"], progress=False)
    ours = apply.read_prediction_file(tmp_path / "out")
    assert sorted(ours) == sorted(expected) and len(ours) == 2
    for key, got in ours.items():
        assert "sigma2" not in got  # no MC dropout: the gate does not need it
        np.testing.assert_allclose(got["gate_score"], expected[key], rtol=0, atol=1e-12)
        np.testing.assert_array_equal(got["level"], gate_levels(expected[key], tau1, tau2))
    assert len({int(v) for got in ours.values() for v in got["level"][1:]}) > 1  # the thresholds split the frames
    with h5py.File(tmp_path / "out" / "predictions.h5", "r") as f:
        assert f.attrs["gate_estimator"] == "acquisition"


# --------------------------------------------------------------------------- same path as the pipeline
def test_predictions_from_raw_scans_equal_the_pipeline_predictions(tmp_path, cfg):
    """Raw training-layout scans through apply (resize + flow + embeddings + groups on the fly)
    give the predict_scans rule's trajectories from the preprocess cache and precomputed priors."""
    root = make_tiny_dataset(tmp_path / "data", n_subjects=3, n_frames=12, seed=2)
    report = tmp_path / "report.json"
    run_validation(root, report, min_frames=4)
    split = tmp_path / "split.json"
    split.write_text(json.dumps({"train": ["000"], "val": ["001"], "test": ["002"]}))
    files = {k: tmp_path / f"{k}.h5" for k in ("cache", "flow", "embedding", "group")}
    preprocess_split(report, split, "test", files["cache"], MODEL_SIZE)
    precompute_flow(files["cache"], files["flow"], cfg["flow"])
    encoder = _save_encoder(tmp_path / "encoder.pt")
    embed_cache(encoder, files["cache"], files["embedding"])
    group_file(files["embedding"], files["group"], cfg["grouping"])
    ckpt = _save_model(tmp_path / "model.pt", cfg, "ultrasodm")
    predict_scans(
        ckpt,
        SplitFiles(*(str(files[k]) for k in ("cache", "flow", "embedding", "group"))),
        tmp_path / "pipeline.h5",
        window=4,
        stride=2,
        batch_size=3,
    )

    settings = scan.ApplySettings(
        image_size=MODEL_SIZE,
        window=4,
        stride=2,
        batch_size=3,
        flow=cfg["flow"],
        grouping=cfg["grouping"],
        encoder=encoder,
    )
    table = apply.predict_root(ckpt, root, tmp_path / "out", settings, subjects=["002"], progress=False)
    ours = apply.read_prediction_file(tmp_path / "out")
    theirs = apply.read_prediction_file(tmp_path / "pipeline.h5")
    assert sorted(ours) == sorted(theirs) == ["sub002__LH_Par_L_DtP", "sub002__RH_Per_C_PtD"]
    assert list(table["key"]) == sorted(ours)
    for key in ours:
        T = ours[key]["global_pred"]
        assert T.shape == (12, 4, 4)
        np.testing.assert_allclose(T, theirs[key]["global_pred"], rtol=0, atol=1e-9)
        assert np.abs(T[-1, :3, 3]).max() > 0.5  # a real trajectory, not identities


# --------------------------------------------------------------------------- command line round trip
def test_predict_export_score_on_the_validation_test_layout(tmp_path, cfg, capsys):
    """`ultrasodm predict` (MC-dropout + gate) on the eval layout, then `export` and `score`:
    scores equal tusrec_metrics from the predicted transforms and the data's ground truth."""
    root = make_tiny_dataset(tmp_path / "val", n_subjects=1, n_frames=10, seed=4, layout="eval", first_subject=50)
    ckpt = _save_model(tmp_path / "model.pt", cfg, "flow_mamba")
    out = tmp_path / "pred"
    args = [
        "predict",
        "--checkpoint",
        str(ckpt),
        "--data",
        str(root),
        "--out",
        str(out),
        "--image-size",
        *map(str, MODEL_SIZE),
        "--window",
        "4",
        "--mc",
        "3",
        "--mc-seed",
        "7",
    ]
    assert cli_main(args) == 0
    first = apply.read_prediction_file(out)
    keys = sorted(first)
    assert keys == ["sub050__LH_Par_L_DtP", "sub050__RH_Per_C_PtD"]
    sigma2 = np.concatenate([first[k]["sigma2"][1:] for k in keys])
    assert all(first[k]["sigma2"][0] == 0 for k in keys) and (sigma2 > 0).all()
    assert "level" not in first[keys[0]]

    tau1, tau2 = np.quantile(sigma2, [0.3, 0.7])
    save_thresholds(tmp_path / "thresholds.json", Thresholds(float(tau1), float(tau2)))
    capsys.readouterr()
    assert cli_main(args + ["--calibration", str(tmp_path / "thresholds.json")]) == 0
    second = apply.read_prediction_file(out)
    for k in keys:  # the same seed gives the same passes; levels follow the gate rule
        np.testing.assert_array_equal(second[k]["sigma2"], first[k]["sigma2"])
        np.testing.assert_array_equal(second[k]["level"], gate_levels(first[k]["sigma2"], tau1, tau2))
    summary = pd.read_csv(out / "summary.csv")
    assert list(summary["key"]) == keys and set(summary["n_frames"]) == {10}
    np.testing.assert_allclose(summary[["share_safe", "share_caution", "share_critical"]].sum(axis=1), 1.0)

    assert cli_main(["export", "--pred", str(out), "--data", str(root), "--out", str(tmp_path / "ex")]) == 0
    with h5py.File(tmp_path / "ex" / f"{keys[0]}.h5", "r") as f:
        assert f["GP"].shape == (9, 3, H * W) and f["GP"].dtype == np.float32  # ORIGINAL 24 x 32 pixels
        assert f["GL"].shape == (3, 4)
    assert cli_main(["score", "--pred", str(tmp_path / "ex"), "--data", str(root)]) == 0
    scores = pd.read_csv(tmp_path / "ex" / "scores.csv", dtype={"key": str}).set_index("key")
    S, C = io.read_calib(root / "calib_matrix.csv")
    for ref in io.list_scans(root):
        scan = io.load_scan(ref)
        direct = tusrec_metrics(
            geometry.global_transforms(scan.tforms, C), second[ref.key]["global_pred"], S, (H, W), scan.landmarks
        )
        for name in ("GPE", "GLE", "LPE", "LLE", "final_score"):
            assert scores.loc[ref.key, name] == pytest.approx(direct[name], rel=1e-5), name


def test_select_best_seed(tmp_path):
    def summary(seed, final, gpe):
        p = tmp_path / f"s{seed}.json"
        p.write_text(json.dumps({"metrics": {"final_score": {"mean": final}, "GPE": {"mean": gpe}}}))
        return p

    paths = {"0": summary(0, 0.2, 3.0), "1": summary(1, 0.5, 4.0), "2": summary(2, 0.5, 2.0)}
    best = selection.select_best_seed(paths, "final_score")
    assert best["seed"] == "1" and best["value"] == 0.5  # highest score; tie -> first listed
    assert selection.select_best_seed(paths, "GPE")["seed"] == "2"  # lowest error
    with pytest.raises(DataError, match="no metric 'DE'"):
        selection.select_best_seed(paths, "DE")


# --------------------------------------------------------------------------- the rule's job
@pytest.mark.parametrize("keep_exports", [False, True])
def test_apply_variant_job_selects_predicts_exports_and_scores(tmp_path, cfg, capsys, keep_exports):
    """Rule apply_best_model: the best validation seed's model on the raw test scans (as
    predict_root), its export scored; the export is deleted unless apply.keep_exports."""
    import copy

    from ultrasodm.submission.jobs import apply_variant_job

    job_cfg = copy.deepcopy(cfg)
    job_cfg.update(tracking=None)
    job_cfg["preprocess"]["image_size"] = list(MODEL_SIZE)
    job_cfg["apply"].update(keep_exports=keep_exports, select_metric="final_score")
    root = make_tiny_dataset(tmp_path / "data", n_subjects=3, n_frames=10, seed=3)
    report = tmp_path / "report.json"
    run_validation(root, report, min_frames=4)
    split = tmp_path / "split.json"
    split.write_text(json.dumps({"train": ["000"], "val": ["001"], "test": ["002"]}))
    models = {s: _save_model(tmp_path / f"model{s}.pt", cfg, "flow_mamba", seed=int(s)) for s in ("0", "1")}
    summaries = {}
    for s, score in (("0", 0.2), ("1", 0.6)):
        summaries[s] = tmp_path / f"val{s}.json"
        summaries[s].write_text(json.dumps({"metrics": {"final_score": {"mean": score}}}))
    out = tmp_path / "apply" / "test"
    capsys.readouterr()
    summary = apply_variant_job(
        job_cfg,
        "flow_mamba",
        "test",
        summaries,
        models,
        root,
        split,
        tmp_path / "apply" / "best.json",
        out,
        out / "scores.csv",
        out / "scores.json",
        report_path=report,
    )
    log = capsys.readouterr().err
    for name in ("select_best_model", "apply_best_model", "export_predictions", "score_exports"):
        assert f"step {name}: " in log
    assert json.loads((tmp_path / "apply" / "best.json").read_text())["seed"] == "1"
    assert summary["seed"] == 1 and summary["n_scans"] == 2

    settings = scan.settings_from_config(job_cfg)
    apply.predict_root(models["1"], root, tmp_path / "alone", settings, subjects=["002"], progress=False)
    ours, alone = apply.read_prediction_file(out), apply.read_prediction_file(tmp_path / "alone")
    assert sorted(ours) == sorted(alone) == ["sub002__LH_Par_L_DtP", "sub002__RH_Per_C_PtD"]
    for key in ours:
        np.testing.assert_allclose(ours[key]["global_pred"], alone[key]["global_pred"], rtol=0, atol=1e-12)
    scores = pd.read_csv(out / "scores.csv", dtype={"key": str})
    assert sorted(scores["key"]) == sorted(ours) and np.isfinite(scores["final_score"]).all()
    left = sorted(p.name for p in out.iterdir())
    kept = ["export"] if keep_exports else []
    assert left == sorted(["predictions.h5", "summary.csv", "scores.csv", "scores.json", *kept])
    if keep_exports:
        assert sorted(p.stem for p in (out / "export").glob("*.h5")) == sorted(ours)
        with h5py.File(next((out / "export").glob("*.h5"))) as f:
            assert f["GP"].compression == job_cfg["apply"]["compression"] == "lzf"  # a kept export is packed
    else:
        # the throwaway export is not packed: the scores are those of a compressed export, exactly
        from ultrasodm.submission.export import export_predictions
        from ultrasodm.submission.score import score_dir

        export_predictions(out / "predictions.h5", root, tmp_path / "lzf", chunk_frames=4, compression="lzf")
        packed, _ = score_dir(tmp_path / "lzf", root, chunk_frames=4)
        cols = [c for c in packed.columns if c != "key"]
        packed = packed.set_index(packed["key"].astype(str)).loc[scores["key"], cols].reset_index(drop=True)
        pd.testing.assert_frame_equal(scores[cols], packed, check_exact=True, check_dtype=False)


def test_only_a_kept_export_is_compressed():
    from ultrasodm.submission.jobs import export_compression

    assert export_compression({"compression": "gzip", "keep_exports": True}) == "gzip"
    assert export_compression({"compression": "gzip", "keep_exports": False}) == "none"
    assert export_compression({}) == "none"
