"""Streaming safety loop on the real UltrasODM network: per frame pose, gate score, level, prompt; the
chosen estimator's score and thresholds gate it, as offline."""

import h5py
import numpy as np
import pandas as pd
import pytest
import torch

from testkit.config import tiny_config
from testkit.hitl import event_split, left_wedge, speckle_scan, ultrasodm_model
from testkit.models import write_tiny_split
from ultrasodm.core.errors import DataError
from ultrasodm.core.geometry import params_to_matrix
from ultrasodm.data.preprocess import open_cache
from ultrasodm.hitl import uncertainty_jobs
from ultrasodm.hitl.prompts import CONTACT
from ultrasodm.hitl.stream import HITLStream, load_gate
from ultrasodm.models import build_model
from ultrasodm.models.registry import load_model, model_record
from ultrasodm.models.variants import variant_spec
from ultrasodm.predict.mc import mc_predict_split
from ultrasodm.training.data import SplitFiles
from ultrasodm.uncertainty.gate import LEVEL_NAMES, Thresholds, gate_levels

H, W, N = 48, 64, 20


def _run(thresholds, frames, seed=0):
    stream = HITLStream(ultrasodm_model(), thresholds, window=4, k=6, pixel_mm=(0.9, 0.9), seed=seed, history=10)
    rng = np.random.default_rng(0)
    emb = rng.normal(size=(len(frames), 8)).astype(np.float32)
    return [stream.push(frames[t], embedding=emb[t], group=0) for t in range(len(frames))]


@pytest.fixture(scope="module")
def scan():
    frames, _ = speckle_scan(N, H, W)
    frames[14][left_wedge(H, W)] *= 0.1  # frame 14 lost acoustic contact on its left side
    return np.clip(frames, 0, 255).astype(np.uint8)


def test_outputs_follow_the_gate_and_the_contact_frame_gets_its_prompt(scan):
    everything_flagged = Thresholds(0.0, 0.0)  # every frame critical: prompts come from the diagnostics
    out = _run(everything_flagged, scan)
    assert [o.frame for o in out] == list(range(N))
    assert out[0].sigma2 == 0.0 and out[0].prompt is None and np.array_equal(out[0].pose, np.eye(4))
    s2 = np.array([o.sigma2 for o in out[1:]])
    assert (s2 > 0).all()
    assert [o.level for o in out[1:]] == ["critical"] * (N - 1)
    assert out[14].prompt == CONTACT
    assert CONTACT not in [o.prompt for o in out[:14]]
    # the causal pose is the chain of the streamed local estimates
    chain = np.eye(4)
    for o in out[1:]:
        chain = chain @ params_to_matrix(o.local_params)
    np.testing.assert_allclose(out[-1].pose, chain, atol=1e-9)

    # Thresholds between the observed sigma^2: levels match the gate; safe frames get no prompt.
    tau1, tau2 = np.quantile(s2, [0.4, 0.8])
    again = _run(Thresholds(float(tau1), float(tau2)), scan)
    np.testing.assert_allclose([o.sigma2 for o in again[1:]], s2)  # same seed, same sigma^2
    expected = gate_levels(s2, tau1, tau2)
    assert [o.level for o in again[1:]] == [("safe", "caution", "critical")[c] for c in expected]
    assert all(o.prompt is None for o in again if o.level == "safe")
    assert all(o.prompt is not None for o in again[1:] if o.level != "safe")


# ------------------------------------------------------------- the chosen estimator gates the stream
CAL = {
    "rule": "quantile",
    "sigma2_quantiles": [0.7, 0.9],
    "acceptable_error_mm": None,
    "critical_error_mm": None,
    "acceptable_error_quantile": 0.8,
    "critical_error_quantile": 0.95,
    "n_bins": 5,
}


def _calibrate(tmp_path, cfg, preds, caches, **acq):
    """Rule calibrate_uncertainty's job (comparison, then every seed's calibration) -> its outputs."""
    seeds = list(preds["val"])
    gates = {split: {s: tmp_path / f"gate_{split}_{s}.h5" for s in seeds} for split in ("val", "test")}
    names = ("thresholds", "mc_thresholds", "prompt_thresholds", "reports", "frames")
    per_seed = {k: {s: tmp_path / f"{s}_{k}.out" for s in seeds} for k in names}
    rep = uncertainty_jobs.uncertainty_job(cfg, "v", preds, caches, tmp_path / "est.json", gates, per_seed, **acq)
    return rep, per_seed


def _stream_levels(stream, cache_path, flow_path, extra=None):
    """Every test scan pushed frame by frame with the pipeline's flow: {(key, t): (level, score)} for t >= 1."""
    out = {}
    with open_cache(cache_path) as cache, h5py.File(flow_path, "r") as flows:
        for key in cache.keys:
            frames = cache.read(key, ("frames",))["frames"]
            flow = flows[f"scans/{key}/flow"][()].astype(np.float32)
            stream.reset()
            for t in range(len(frames)):
                kw = extra(key, t) if extra else {}
                o = stream.push(frames[t], flow=flow[t - 1] if t else None, **kw)
                if t:
                    out[(key, t)] = (o.level, o.score)
    return out


def _offline(frames_csv, score="gate_score", thresholds=None):
    """{(key, t): (level, score)} of the offline per-frame table: its gate's levels, or those of
    ``thresholds`` on the ``score`` column."""
    table = pd.read_csv(frames_csv, dtype={"key": str})
    levels = table["level"]
    if thresholds is not None:
        levels = [LEVEL_NAMES[c] for c in gate_levels(table[score].to_numpy(), thresholds.tau1, thresholds.tau2)]
    return {(k, int(t)): (lv, s) for k, t, lv, s in zip(table["key"], table["frame"], levels, table[score])}


def test_stream_gates_with_the_acquisition_classifier_as_offline(tmp_path):
    """The acquisition estimator's prompt thresholds (``hitl.prompts.gate: acquisition``): the
    stream, with the saved classifier and those thresholds, gives every test frame the offline score
    and level (no MC passes needed)."""
    seeds = ["0", "1"]
    caches, flows, preds = {}, {}, {}
    for split, seed in (("train", 0), ("val", 1), ("test", 2)):
        caches[split], flows[split], p = event_split(tmp_path, split, seed, seeds)
        if split != "train":
            preds[split] = p
    cfg = {
        "data": {"name": "tiny"},
        "hitl": {
            "prompts": {"history": 15, "generator": "learned", "gate": "acquisition", "false_alarm_rates": [0.3, 0.1]}
        },
        "uncertainty": {
            "k": 4,
            "calibration": CAL,
            "estimators": {
                "candidates": ["mc_dropout", "acquisition"],
                "select": "auroc_flag",
                "worst_quantile": 0.9,
                "acquisition": {"C": 1.0, "seed": 0, "hold_probability": 0.5, "hold_folds": 6},
            },
        },
    }
    rep, per_seed = _calibrate(
        tmp_path,
        cfg,
        preds,
        {k: caches[k] for k in ("val", "test")},
        train_cache=caches["train"],
        flows=flows,
        classifier_out=tmp_path / "acquisition.json",
    )
    assert rep["chosen"] == "mc_dropout"  # the classifier reads simulator labels: it never gates
    th, clf = load_gate(per_seed["prompt_thresholds"]["0"], tmp_path / "acquisition.json")
    assert th.details["estimator"] == "acquisition" and clf.history == 15
    with open_cache(caches["test"]) as cache:
        pixel_mm = (cache.S_model[0, 0], cache.S_model[1, 1])
    stream = HITLStream(ultrasodm_model(), th, window=4, k=0, pixel_mm=pixel_mm, classifier=clf)
    emb = np.random.default_rng(0).normal(size=(40, 8)).astype(np.float32)
    streamed = _stream_levels(stream, caches["test"], flows["test"], lambda key, t: {"embedding": emb[t], "group": 0})
    offline = _offline(per_seed["frames"]["0"], score="score_acquisition", thresholds=th)
    assert streamed.keys() == offline.keys()
    assert [streamed[k][0] for k in offline] == [offline[k][0] for k in offline]
    np.testing.assert_allclose([streamed[k][1] for k in offline], [offline[k][1] for k in offline], rtol=1e-9)
    assert len({v[0] for v in offline.values()}) >= 2  # the levels are not all alike

    # without its classifier, the acquisition gate is refused
    with pytest.raises(DataError, match="needs its classifier"):
        load_gate(per_seed["prompt_thresholds"]["0"])
    with pytest.raises(ValueError, match="need its classifier"):
        HITLStream(ultrasodm_model(), th, window=4, k=0, pixel_mm=pixel_mm)
    with pytest.raises(ValueError, match="differs from the classifier's 15"):
        HITLStream(ultrasodm_model(), th, window=4, k=0, pixel_mm=pixel_mm, classifier=clf, history=30)
    # an estimator that needs every seed's network is not streamed: refused, not gated on sigma^2
    ensemble = Thresholds(0.1, 0.2, details={"estimator": "ensemble"})
    with pytest.raises(ValueError, match="'ensemble' is not streamed"):
        HITLStream(ultrasodm_model(), ensemble, window=4, k=4, pixel_mm=pixel_mm)


def _mc_predicted_splits(tmp_path, cfg):
    """A random-weight UltrasODM (tmp_path/model.pt) and its MC-dropout predictions of a tiny
    validation and test split with a window of two frames (one window per pair: the streamed
    sigma^2 is the offline one) -> (files, preds, caches) keyed by split."""
    torch.manual_seed(0)
    model = build_model("ultrasodm", cfg, 3)
    with torch.no_grad():
        for p in model.regressor.parameters():
            p.normal_(0, 0.5)
    torch.save(model_record(model, variant_spec(cfg, "ultrasodm"), 3), tmp_path / "model.pt")
    files, preds, caches = {}, {}, {}
    for split, seed in (("val", 1), ("test", 2)):
        files[split] = write_tiny_split(tmp_path / split, split, n_frames=12, seed=seed)
        preds[split] = {"0": tmp_path / f"{split}.h5"}
        caches[split] = files[split]["cache"]
        mc_predict_split(
            tmp_path / "model.pt", SplitFiles(**files[split]), preds[split]["0"], k=4, seed=3, window=2, batch_size=1
        )
    return files, preds, caches


def test_stream_gates_with_mc_dropout_as_offline_when_it_is_chosen(tmp_path):
    """MC dropout the only candidate: the offline path (mc_predict_split, comparison, calibration)
    and the stream with the same thresholds give every test frame the same level. With a window of
    two frames each pair has one window, so the causal sigma^2 is the offline one (batch size 1:
    the same dropout masks)."""
    cfg = tiny_config()
    cfg["uncertainty"]["calibration"] = CAL
    cfg["uncertainty"]["estimators"]["candidates"] = ["mc_dropout"]
    files, preds, caches = _mc_predicted_splits(tmp_path, cfg)
    rep, per_seed = _calibrate(tmp_path, cfg, preds, caches)
    assert rep["chosen"] == "mc_dropout"
    th, clf = load_gate(per_seed["thresholds"]["0"])
    assert clf is None and th.details["estimator"] == "mc_dropout"
    loaded, _ = load_model(tmp_path / "model.pt")
    stream = HITLStream(loaded, th, window=2, k=4, seed=3, pixel_mm=(1.0, 1.0))
    f = files["test"]
    with h5py.File(f["embedding"]) as em, h5py.File(f["group"]) as gr:
        emb = {k: em[f"scans/{k}/embedding"][()] for k in em["scans"]}
        grp = {k: gr[f"scans/{k}/group"][()] for k in gr["scans"]}
    streamed = _stream_levels(
        stream, f["cache"], f["flow"], lambda key, t: {"embedding": emb[key][t], "group": int(grp[key][t])}
    )
    offline = _offline(per_seed["frames"]["0"])
    assert streamed.keys() == offline.keys()
    np.testing.assert_allclose([streamed[k][1] for k in offline], [offline[k][1] for k in offline], rtol=1e-4)
    assert [streamed[k][0] for k in offline] == [offline[k][0] for k in offline]
    assert len({v[0] for v in offline.values()}) == 3


def test_stream_prompts_name_the_cause_stages_cause_as_offline(tmp_path):
    """A cascade with a cause stage of three causes (fitted on constructed diagnostics): streamed
    frame by frame, with its own gate or with the MC-dropout one, every test frame gets the prompt
    the offline path names (``prompts.cause_prompts`` over the whole scan's diagnostics)."""
    from testkit.hitl import cause_scans
    from ultrasodm.hitl.prompts import PROMPT_OF_CAUSE, cause_prompts
    from ultrasodm.priors.flow import flow_estimator, scan_flow
    from ultrasodm.uncertainty.acquisition import fit_cascade
    from ultrasodm.uncertainty.acquisition_features import diagnostic_table
    from ultrasodm.uncertainty.acquisition_model import as_cascade

    train = cause_scans(np.random.default_rng(0), range(4))
    stage1, stage2, cause, fit = fit_cascade(train, n_folds=2, history=15, cause_codes=tuple(PROMPT_OF_CAUSE))
    cascade = as_cascade(stage1, stage2, 15, 0.5, fit, cause)
    cache, flow, _ = event_split(tmp_path, "test", 2, ["0"])
    with open_cache(cache) as c, h5py.File(flow, "w") as fl:  # the pipeline's flow, not a resting probe's
        for key in c.keys:
            fl[f"scans/{key}/flow"] = scan_flow(c.read(key, ("frames",))["frames"], flow_estimator("dis"))
    table = diagnostic_table(cache, flow, 15)
    scores = cascade.failure_probability(table)
    proba = cascade.cause_probabilities(table, cascade.held_diagnostics(table))
    assert len(set(proba.argmax(1))) >= 2  # the frames' causes are not all one
    with open_cache(cache) as c:
        pixel_mm = (c.S_model[0, 0], c.S_model[1, 1])
    emb = np.random.default_rng(0).normal(size=(40, 8)).astype(np.float32)
    gates = {
        "acquisition": Thresholds(*map(float, np.quantile(scores, [0.5, 0.8])), details={"estimator": "acquisition"}),
        "mc_dropout": Thresholds(0.0, 0.0),  # every frame flagged: the prompt of every frame's cause
    }
    for estimator, th in gates.items():
        stream = HITLStream(ultrasodm_model(), th, window=4, k=2, pixel_mm=pixel_mm, classifier=cascade)
        assert stream.prompts == "learned"
        streamed = []
        with open_cache(cache) as c, h5py.File(flow) as fl:
            for key in c.keys:
                frames, fw = c.read(key, ("frames",))["frames"], fl[f"scans/{key}/flow"][()].astype(np.float32)
                stream.reset()
                out = [
                    stream.push(frames[t], flow=fw[t - 1] if t else None, embedding=emb[t], group=0)
                    for t in range(len(frames))
                ]
                streamed += [o.prompt for o in out[1:]]
        levels = gate_levels(scores, th.tau1, th.tau2) if estimator == "acquisition" else np.full(len(table), 2)
        assert streamed == cause_prompts(proba, cascade.cause.classes_, levels), estimator
    # the rules on request; learned prompts without a cause stage are refused
    assert (
        HITLStream(
            ultrasodm_model(),
            gates["mc_dropout"],
            window=4,
            k=2,
            pixel_mm=pixel_mm,
            classifier=cascade,
            prompts="rules",
        ).prompts
        == "rules"
    )
    with pytest.raises(ValueError, match="need an acquisition cascade with its cause stage"):
        HITLStream(ultrasodm_model(), gates["mc_dropout"], window=4, k=2, pixel_mm=pixel_mm, prompts="learned")


def test_stream_gates_with_the_error_model_as_offline(tmp_path):
    """The label-free error model (its saved file, the MC-dropout sigma^2 and motion of a window of
    one pair, the frame diagnostics and their causal context): streamed frame by frame it gives
    every test frame the offline score of the gate files and the level of thresholds on it."""
    from ultrasodm.uncertainty.error_model import load_error_model

    cfg = tiny_config()
    cfg["uncertainty"]["calibration"] = CAL
    cfg["uncertainty"]["estimators"]["candidates"] = ["mc_dropout", "error_model"]
    cfg["uncertainty"]["estimators"]["error_model"].update(min_samples_leaf=5, context_windows=[2, 4])
    files, preds, caches = _mc_predicted_splits(tmp_path, cfg)
    flows = {split: files[split]["flow"] for split in ("val", "test")}
    _calibrate(tmp_path, cfg, preds, caches, flows=flows, error_model_out=tmp_path / "em.pkl")
    with h5py.File(tmp_path / "gate_test_0.h5") as f:
        offline = {k: f[f"scans/{k}/score_error_model"][()] for k in f["scans"]}
    s = np.concatenate([v[1:] for v in offline.values()])
    assert np.ptp(s) > 0
    th = Thresholds(*map(float, np.quantile(s, [0.5, 0.8])), details={"estimator": "error_model"})
    loaded, _ = load_model(tmp_path / "model.pt")
    em_model = load_error_model(tmp_path / "em.pkl")
    with pytest.raises(ValueError, match="need its error model"):
        HITLStream(loaded, th, window=2, k=4, seed=3, pixel_mm=(1.0, 1.0))
    stream = HITLStream(loaded, th, window=2, k=4, seed=3, pixel_mm=(1.0, 1.0), error_model=em_model)
    f = files["test"]
    with h5py.File(f["embedding"]) as em, h5py.File(f["group"]) as gr:
        emb = {k: em[f"scans/{k}/embedding"][()] for k in em["scans"]}
        grp = {k: gr[f"scans/{k}/group"][()] for k in gr["scans"]}
    with open_cache(f["cache"]) as cache:
        pixel_mm = (cache.S_model[0, 0], cache.S_model[1, 1])
    stream.pixel_mm = pixel_mm  # the diagnostics in mm, as the offline table computes them
    streamed = _stream_levels(
        stream, f["cache"], f["flow"], lambda key, t: {"embedding": emb[key][t], "group": int(grp[key][t])}
    )
    keys = sorted(streamed)
    np.testing.assert_allclose([streamed[k][1] for k in keys], [offline[k[0]][k[1]] for k in keys], rtol=1e-3)
    levels = {k: LEVEL_NAMES[gate_levels(np.array([offline[k[0]][k[1]]]), th.tau1, th.tau2)[0]] for k in keys}
    assert [streamed[k][0] for k in keys] == [levels[k] for k in keys]
