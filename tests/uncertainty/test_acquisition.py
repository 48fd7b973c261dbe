"""The acquisition estimator: the decorrelation diagnostic, the classifier of acquisition failures
fitted on training frames, and its place in the estimator comparison (constructed data where the
failing frames are known)."""

import json

import h5py
import numpy as np
import pandas as pd
import pytest

from testkit.hitl import diagnostic_scans, event_split, left_wedge, speckle_scan
from ultrasodm.core.errors import DataError
from ultrasodm.data.preprocess import open_cache
from ultrasodm.hitl.compare import compare_estimators_job
from ultrasodm.uncertainty.acquisition import fit_cascade, fit_classifier
from ultrasodm.uncertainty.acquisition_features import (
    FRAME_INPUTS,
    INPUTS,
    design_matrix,
    diagnostic_table,
    spline_basis,
)
from ultrasodm.uncertainty.acquisition_model import (
    AcquisitionCascade,
    as_cascade,
    as_classifier,
    failure_probability,
    frame_scores,
    load_classifier,
    save_classifier,
    scan_scores,
)
from ultrasodm.uncertainty.diagnostics import NEUTRAL, decorrelation, relative_features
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


def test_elevational_decorrelation_sees_motion_across_the_plane_not_in_it():
    """An in-plane shift that the flow describes leaves the motion-compensated decorrelation near 0,
    while the plain decorrelation sees it; fresh speckle (the probe left the plane) raises both."""
    frames, _ = speckle_scan(N, H, W, 0)
    frames = np.clip(frames, 1, 255).astype(np.uint8)  # every pixel imaged
    shifted = np.roll(frames[10], 2, axis=1)  # content moves 2 px to the right
    frames[11] = shifted
    frames[12] = np.random.default_rng(5).uniform(1, 255, (H, W)).astype(np.uint8)
    flow = np.zeros((N - 1, 2, H, W), np.float32)
    flow[10, 0] = 2.0  # frame 10 -> 11: dx = +2 px (frame_10(x) = frame_11(x + 2))
    rel = relative_features(frames, flow, history=15)
    elev, plain = rel["elevational_decorrelation"], rel["decorrelation"]
    assert elev[0] == NEUTRAL["elevational_decorrelation"]
    # compensated: the in-plane shift hardly counts (both as sqrt(1 - NCC))
    assert plain[11] > 0.1 and elev[11] < 0.25 * np.sqrt(plain[11])
    assert elev[12] > 0.8 and rel["elevational_ratio"][12] > 3  # decorrelated speckle: sqrt(1 - ~0)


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
            "elevational_decorrelation": rng.lognormal(np.log(0.25), 0.2, n),
            "elevational_ratio": rng.lognormal(0, 0.2, n),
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


def test_each_frame_reads_the_frame_before_it_in_its_own_scan():
    """The previous-frame inputs are the row before's own inputs within a scan; a scan's first
    frame (frame 1) takes its own, so a table of many scans gives what each scan gives alone."""
    rng = np.random.default_rng(3)
    table = pd.concat([_table(rng, 6, 0.5).assign(key="a"), _table(rng, 5, 0.5).assign(key="b")], ignore_index=True)
    x = design_matrix(table)
    n = len(FRAME_INPUTS)
    assert x.shape == (11, len(INPUTS))
    own, previous = x[:, :n], x[:, n:]
    np.testing.assert_array_equal(previous[1:6], own[0:5])
    np.testing.assert_array_equal(previous[7:], own[6:10])
    np.testing.assert_array_equal(previous[[0, 6]], own[[0, 6]])  # each scan's frame 1
    alone = [design_matrix({c: g[c].to_numpy() for c in g.columns if c != "key"}) for _, g in table.groupby("key")]
    np.testing.assert_array_equal(x, np.vstack(alone))


def test_the_frame_before_finds_an_event_whose_own_frame_looks_normal():
    """Two-frame events that show only on their first frame (as a burst whose causal baseline
    catches up): the second frames are found through their previous-frame inputs."""

    def scans(rng, n_scans):
        parts = []
        for i in range(n_scans):
            t = _table(rng, 30, 0.0).assign(key=str(i))
            for start in (5, 15, 24):
                t.loc[start : start + 1, "event"] = 2
                t.loc[start, "brightness_ratio"] = 0.75
                t.loc[start, "side_asymmetry"] = -0.5
            parts.append(t)
        return pd.concat(parts, ignore_index=True)

    rng = np.random.default_rng(5)
    model = fit_classifier(scans(rng, 20), seed=0)
    held_out = scans(rng, 10)
    p = failure_probability(model, held_out)
    second = held_out["frame"].isin([7, 17, 26]).to_numpy()  # the event frames that look normal
    quiet = (held_out["event"] == 0).to_numpy()
    assert auroc_of(np.r_[p[second], p[quiet]], np.r_[np.ones(second.sum()), np.zeros(quiet.sum())]) > 0.95


def test_spline_basis_is_scikit_learns_and_constant_outside_the_range():
    from sklearn.preprocessing import SplineTransformer

    rng = np.random.default_rng(2)
    X = rng.normal(size=(300, 3))
    inside = rng.uniform(X.min(0), X.max(0), size=(50, 3))
    reference = SplineTransformer(n_knots=4, degree=3, extrapolation="constant").fit(X)
    np.testing.assert_allclose(spline_basis(inside, X.min(0), X.max(0), 4), reference.transform(inside), atol=1e-12)
    B = spline_basis(np.array([[-50.0, 50.0, 0.0]]), X.min(0), X.max(0), 4)
    edge = spline_basis(np.array([[X[:, 0].min(), X[:, 1].max(), 0.0]]), X.min(0), X.max(0), 4)
    np.testing.assert_allclose(B, edge)  # beyond the range: the value at its edge
    np.testing.assert_allclose(B.reshape(3, -1).sum(1), 1.0)  # each input's functions sum to 1


def test_spline_classifier_finds_failures_on_both_sides_of_normal():
    """Events at both ends of one diagnostic (the speed far below and far above its recent median),
    which a regression linear in it cannot separate and the spline basis can."""
    rng = np.random.default_rng(3)

    def table(n):
        t = _table(rng, n, 0.0)
        ev = rng.random(n) < 0.3
        t["event"] = ev.astype(np.int64) * 3
        t["speed_ratio"] = np.where(ev, rng.choice([0.2, 5.0], n), 1.0) * rng.lognormal(0, 0.3, n)
        return t

    train, held_out = table(600), table(400)
    linear = auroc_of(failure_probability(fit_classifier(train, seed=0), held_out), held_out["event"] > 0)
    spline = failure_probability(fit_classifier(train, seed=0, spline_knots=4), held_out)
    assert auroc_of(spline, held_out["event"] > 0) > 0.95 > linear + 0.1


def test_classifier_needs_frames_with_and_without_events():
    table = _table(np.random.default_rng(0), 100, 0.0)
    with pytest.raises(DataError, match="train.h5: the acquisition estimator needs"):
        fit_classifier(table, source="train.h5")


# ---------------------------------------------------------------- in the estimator comparison
SEEDS = ["0", "1"]
CFG = {
    "data": {"name": "tiny"},
    "hitl": {"prompts": {"history": 15, "generator": "learned"}},
    "uncertainty": {
        "k": 4,
        "calibration": {"n_bins": 5},
        "estimators": {
            "candidates": ["mc_dropout", "ensemble", "acquisition"],
            "select": "auroc_flag",
            "worst_quantile": 0.9,
            "acquisition": {"C": 1.0, "seed": 0, "hold_probability": 0.5, "hold_folds": 6},
        },
    },
}


def _split(tmp_path, name: str, seed: int):
    return event_split(tmp_path, name, seed, SEEDS, N, H, W)


def test_comparison_fits_the_classifier_on_train_and_scores_the_events_without_gating(tmp_path):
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
        classifier_out=tmp_path / "acquisition.json",
    )
    assert rep["estimators"] == ["mc_dropout", "ensemble", "acquisition"]
    assert rep["acquisition"]["split"] == "train" and rep["acquisition"]["event_frames"]["2"] == 12
    test = {r["estimator"]: r for r in rep["summary"] if r["split"] == "test"}
    assert test["acquisition"]["auroc_event_mean"] > 0.95 and test["mc_dropout"]["auroc_event_mean"] < 0.8
    # the classifier reads simulator labels: it is scored, never the gate's estimator
    assert rep["chosen"] in ("mc_dropout", "ensemble")
    table = diagnostic_table(caches["test"], flows["test"], 15)
    with h5py.File(gates["test"]["0"], "r") as f:
        key = table["key"].iloc[0]
        g = f[f"scans/{key}"]
        assert np.array_equal(g["gate_score"][()], g[f"score_{rep['chosen']}"][()]) and "score_mc_dropout" in g
        gate = {k: f[f"scans/{k}/score_acquisition"][()] for k in f["scans"]}
    # the saved classifier reproduces the gate's scores (what the streaming loop loads), also on
    # frames and flow given as arrays (the reacquisition's re-rendered scans)
    clf = load_classifier(tmp_path / "acquisition.json")
    assert clf.history == 15 and clf.fit["split"] == "train"
    for k, v in scan_scores(clf, table).items():
        np.testing.assert_allclose(v, gate[k], rtol=1e-12, atol=1e-15)
    with open_cache(caches["test"]) as cache, h5py.File(flows["test"]) as fl:
        for k in cache.keys:
            frames = cache.read(k, ("frames",))["frames"]
            got = frame_scores(clf, frames, fl[f"scans/{k}/flow"][()], (cache.S_model[0, 0], cache.S_model[1, 1]), 15)
            np.testing.assert_allclose(got, gate[k], rtol=1e-12, atol=1e-15)
    # without the train split's diagnostics the estimator is no candidate
    rep2 = compare_estimators_job(CFG, "v", preds, {k: caches[k] for k in ("val", "test")}, tmp_path / "e2.json", gates)
    assert rep2["estimators"] == ["mc_dropout", "ensemble"]
    with pytest.raises(DataError, match="no candidate"):  # a classifier file it cannot write
        compare_estimators_job(
            CFG,
            "v",
            preds,
            {k: caches[k] for k in ("val", "test")},
            tmp_path / "e3.json",
            gates,
            classifier_out="x.json",
        )


@pytest.mark.parametrize("knots", [0, 4])  # linear, spline basis
@pytest.mark.parametrize("classes", [(0, 2), (0, 1, 2, 4)])  # binary (one coefficient row) and softmax
def test_saved_classifier_scores_as_the_fitted_one(tmp_path, classes, knots):
    rng = np.random.default_rng(1)
    table = _table(rng, 400, 0.3)
    bad = np.flatnonzero(table["event"] > 0)
    table.loc[bad, "event"] = rng.choice(classes[1:], len(bad))
    model = fit_classifier(table, seed=0, spline_knots=knots)
    save_classifier(tmp_path / "c.json", as_classifier(model, history=12, fit={"frames": 400}))
    clf = load_classifier(tmp_path / "c.json")
    assert clf.n_knots == knots and clf.coef.shape[1] == len(INPUTS) * (knots + 2 if knots else 1)
    held_out = _table(rng, 200, 0.3)
    np.testing.assert_allclose(failure_probability(clf, held_out), failure_probability(model, held_out), rtol=1e-12)
    np.testing.assert_allclose(clf.predict_proba(design_matrix(held_out)).sum(1), 1.0)
    assert list(clf.classes_) == list(classes) and clf.history == 12 and clf.fit == {"frames": 400}


def test_a_bad_classifier_file_is_one_data_error(tmp_path):
    path = tmp_path / "c.json"
    with pytest.raises(DataError, match="c.json: cannot read"):
        load_classifier(path)
    model = fit_classifier(_table(np.random.default_rng(0), 200, 0.3), seed=0)
    save_classifier(path, as_classifier(model, history=15))
    obj = json.loads(path.read_text())
    obj["coef"] = [row[:-1] for row in obj["coef"]]  # one input short
    path.write_text(json.dumps(obj))
    with pytest.raises(DataError, match=f"do not fit {len(INPUTS)} inputs"):
        load_classifier(path)
    path.write_text(json.dumps({**obj, "format": "pickle"}))
    with pytest.raises(DataError, match="not an acquisition classifier file"):
        load_classifier(path)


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


# ---------------------------------------------------------------- the cascade and its held baseline
def _long_contact_scans(rng, subjects, n=90, start=30, length=30, history=15) -> pd.DataFrame:
    """``diagnostic_scans`` of a steady sweep and one long contact loss (the left half and the frame
    darker) over frames start.. start+length-1. The running baseline (the median of ``history``
    frames) takes in the loss after about history / 2 frames."""

    def raw_of(n):
        event = np.zeros(n, dtype=np.int64)
        event[start : start + length] = 2
        dark = event > 0
        return event, {
            "brightness": 60 * np.where(dark, 0.75, 1.0) * rng.lognormal(0, 0.03, n),
            "log_left": 4.0 - np.where(dark, 0.5, 0.0) + rng.normal(0, 0.03, n),
            "log_right": 4.0 + rng.normal(0, 0.03, n),
            "sharpness": 30 * rng.lognormal(0, 0.1, n),
            "flow_speed": 0.4 * rng.lognormal(0, 0.2, n),
            "flow_dx": rng.normal(0, 0.05, n),
            "decorrelation": 0.01 * rng.lognormal(0, 0.3, n),
            "elevational_decorrelation": 0.25 * rng.lognormal(0, 0.2, n),
        }

    return diagnostic_scans(subjects, n, history, raw_of)


def test_the_cascade_keeps_a_long_event_flagged_that_the_running_baseline_takes_in(tmp_path):
    rng = np.random.default_rng(0)
    train, test = _long_contact_scans(rng, range(6)), _long_contact_scans(rng, range(6, 9))
    single = fit_classifier(train, seed=0)
    stage1, stage2, _, fit = fit_cascade(train, seed=0, hold_probability=0.5, n_folds=3, history=15)
    assert fit["folds"] == 3 and fit["folds_out_of_fold"] == 3  # every subject scored out of fold
    cascade = as_cascade(stage1, stage2, history=15, hold_probability=0.5, fit=fit)
    late = (test["event"] > 0) & (test.groupby("key")["event"].cumsum() > 2 * 15)  # the loss's last frames
    quiet = test["event"] == 0
    for model, at_least in ((single, None), (cascade, 0.6)):
        p = failure_probability(model, test)
        tau = np.quantile(p[quiet], 0.95)  # 5 % false alarms
        flagged_late = float((p[late] >= tau).mean())
        if at_least is None:
            single_late = flagged_late
        else:
            assert flagged_late >= at_least and flagged_late > single_late + 0.3
    assert single_late < 0.3  # the running baseline has taken the loss in
    # the saved cascade scores as the fitted one
    save_classifier(tmp_path / "c.json", cascade)
    loaded = load_classifier(tmp_path / "c.json")
    assert isinstance(loaded, AcquisitionCascade) and loaded.history == 15 and loaded.hold_probability == 0.5
    np.testing.assert_allclose(failure_probability(loaded, test), failure_probability(cascade, test), rtol=1e-12)


def test_the_held_baseline_leaves_out_the_frames_it_is_told_to():
    """held_relative_features: each frame against the included frames before it only."""
    from ultrasodm.uncertainty.diagnostics import RAW_FEATURES, held_relative_features

    n = 8
    raw = {k: np.ones(n) for k in RAW_FEATURES}
    raw["brightness"] = np.array([10, 10, 10, 5, 5, 5, 10, 10], dtype=float)  # frames 3-5 dark
    include = raw["brightness"] > 7
    held = held_relative_features(raw, include, history=3)
    running = held_relative_features(raw, np.ones(n, bool), history=3)
    assert held["brightness_ratio"][0] == NEUTRAL["brightness_ratio"]
    np.testing.assert_allclose(held["brightness_ratio"][3:6], 0.5)  # the baseline stays bright
    assert running["brightness_ratio"][5] == pytest.approx(1.0)  # the running one has taken the dark in
    assert held["brightness_ratio"][6] == pytest.approx(1.0) and running["brightness_ratio"][6] == pytest.approx(2.0)


def test_a_bad_cascade_file_is_one_data_error(tmp_path):
    rng = np.random.default_rng(1)
    train = _long_contact_scans(rng, range(3), n=50, start=20, length=10)
    stage1, stage2, _, fit = fit_cascade(train, seed=0, n_folds=3, history=15)
    path = tmp_path / "c.json"
    save_classifier(path, as_cascade(stage1, stage2, 15, 0.5, fit))
    obj = json.loads(path.read_text())
    path.write_text(json.dumps({**obj, "hold_probability": 1.5}))
    with pytest.raises(DataError, match=r"c.json: hold_probability 1.5 is not in \(0, 1\)"):
        load_classifier(path)
    path.write_text(json.dumps({**obj, "stage2": obj["stage1"]}))  # the second stage's inputs are not the cascade's
    with pytest.raises(DataError, match="c.json: classifier inputs .* are not this version's"):
        load_classifier(path)
    path.write_text(json.dumps({k: v for k, v in obj.items() if k != "stage2"}))
    with pytest.raises(DataError, match="c.json: not a valid acquisition classifier"):
        load_classifier(path)


# ---------------------------------------------------------------- the cause stage (the learned prompts)
CAUSES = (1, 2, 4, 5)  # the event codes with a prompt (ultrasodm.hitl.prompts.PROMPT_OF_CAUSE)


def test_the_cause_stage_names_the_cause_of_unseen_subjects_frames(tmp_path):
    """Fitted on the event frames of the training subjects alone, the cause stage tells contact
    loss, rapid motion and a slip apart on the event frames of other subjects; the saved file
    (format /4) gives the same probabilities."""
    from testkit.hitl import cause_scans

    rng = np.random.default_rng(0)
    train, test = cause_scans(rng, range(6)), cause_scans(rng, range(6, 9))
    stage1, stage2, cause, fit = fit_cascade(train, seed=0, n_folds=3, history=15, cause_codes=CAUSES)
    assert list(cause.classes_) == [1, 2, 4]  # the causes the frames hold (no slip to the right)
    assert fit["cause_frames"] == {"1": 6 * 8, "2": 6 * 10, "4": 6 * 2, "5": 0}
    cascade = as_cascade(stage1, stage2, 15, 0.5, fit, cause)
    p = cascade.cause_probabilities(test, cascade.held_diagnostics(test))
    assert p.shape == (len(test), 3)
    np.testing.assert_allclose(p.sum(1), 1.0)
    events = test["event"].to_numpy()
    named = np.array([1, 2, 4])[p.argmax(1)]
    for code in (1, 2, 4):
        assert (named[events == code] == code).mean() >= 0.8, code
    save_classifier(tmp_path / "c.json", cascade)
    loaded = load_classifier(tmp_path / "c.json")
    assert json.loads((tmp_path / "c.json").read_text())["format"].endswith("/4")
    np.testing.assert_allclose(loaded.cause_probabilities(test, loaded.held_diagnostics(test)), p, rtol=1e-12)


def test_a_cause_stage_of_one_cause_names_it_and_of_none_is_absent(tmp_path):
    rng = np.random.default_rng(1)
    train = _long_contact_scans(rng, range(3), n=50, start=20, length=10)  # contact loss only
    stage1, stage2, cause, fit = fit_cascade(train, seed=0, n_folds=3, history=15, cause_codes=CAUSES)
    cascade = as_cascade(stage1, stage2, 15, 0.5, fit, cause)
    save_classifier(tmp_path / "c.json", cascade)
    loaded = load_classifier(tmp_path / "c.json")
    assert list(loaded.cause.classes_) == [2]
    np.testing.assert_array_equal(loaded.cause_probabilities(train, loaded.held_diagnostics(train)), 1.0)
    # no frame of a cause with a prompt (only code 3, a gain change): no cause stage
    gain = train.assign(event=np.where(train["event"] > 0, 3, 0))
    *_, none, fit = fit_cascade(gain, seed=0, n_folds=3, history=15, cause_codes=CAUSES)
    assert none is None and fit["cause_frames"]["2"] == 0
    without = as_cascade(stage1, stage2, 15, 0.5, fit)
    save_classifier(tmp_path / "n.json", without)
    assert load_classifier(tmp_path / "n.json").cause is None
    with pytest.raises(ValueError, match="no cause stage"):
        without.cause_probabilities(train, without.held_diagnostics(train))


def test_a_two_stage_file_still_loads_and_a_bad_cause_stage_is_one_data_error(tmp_path):
    from testkit.hitl import cause_scans

    train = cause_scans(np.random.default_rng(2), range(3), n=70)
    stage1, stage2, cause, fit = fit_cascade(train, seed=0, n_folds=3, history=15, cause_codes=CAUSES)
    path = tmp_path / "c.json"
    save_classifier(path, as_cascade(stage1, stage2, 15, 0.5, fit, cause))
    obj = json.loads(path.read_text())
    two_stage = {k: v for k, v in obj.items() if k != "cause"} | {"format": "ultrasodm.acquisition-classifier/3"}
    path.write_text(json.dumps(two_stage))
    old = load_classifier(path)
    assert isinstance(old, AcquisitionCascade) and old.cause is None
    np.testing.assert_allclose(
        failure_probability(old, train), failure_probability(as_cascade(stage1, stage2, 15, 0.5, fit), train)
    )
    path.write_text(json.dumps({k: v for k, v in obj.items() if k != "cause"}))  # /4 names its cause stage
    with pytest.raises(DataError, match="c.json: not a valid acquisition classifier"):
        load_classifier(path)
    with_none_class = {**obj["cause"], "classes": [0, 2, 4]}  # a cause stage names causes, not 'no event'
    path.write_text(json.dumps({**obj, "cause": with_none_class}))
    with pytest.raises(DataError, match=r"c.json: acquisition classifier arrays do not fit .* classes \[0, 2, 4\]"):
        load_classifier(path)
