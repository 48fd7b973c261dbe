"""Uncertainty estimators: the pure scoring functions against hand-computed answers, and each
estimator on controlled data where the hard frames are known (tiny trained networks)."""

import numpy as np
import pytest
import torch

from ultrasodm.core.config import load_config
from ultrasodm.models.registry import build_from_spec
from ultrasodm.training.losses import gaussian_nll
from ultrasodm.uncertainty.estimators import (
    auroc_worst,
    available_estimators,
    choose_estimator,
    estimator_metrics,
    scan_scores,
    seed_variance,
)
from ultrasodm.uncertainty.heteroscedastic import aleatoric_sigma2
from ultrasodm.uncertainty.mc_dropout import mc_dropout_predict


def test_seed_variance_by_hand():
    p = np.zeros((2, 1, 6))
    p[0, 0, 3], p[1, 0, 3] = 1.0, 3.0  # mean 2, squared deviations 1 and 1
    p[1, 0, 0] = 0.2  # rad: mean 0.1, squared deviations 0.01 and 0.01
    assert seed_variance(p) == pytest.approx([1.01])
    with pytest.raises(ValueError):
        seed_variance(np.zeros((2, 3)))


def test_available_estimators():
    all4 = ["mc_dropout", "ensemble", "heteroscedastic", "combined"]
    assert available_estimators(all4, 3, True) == all4
    assert available_estimators(all4, 3, False) == ["mc_dropout", "ensemble"]
    assert available_estimators(all4, 1, True) == ["mc_dropout", "heteroscedastic"]
    with pytest.raises(ValueError, match="unknown estimator"):
        available_estimators(["bayes"], 3, True)


def test_scan_scores_combine_aleatoric_and_seed_variance():
    runs = []
    for s in range(2):
        lp = np.zeros((2, 6))
        lp[:, 3] = [s, 0.0]  # pair 1: seeds at 0 and 1 (variance 0.25); pair 2: agreement
        runs.append(
            {
                "k": {
                    "local_params_pred": lp,
                    "sigma2": np.array([0.0, 0.5, 0.6]),
                    "aleatoric": np.array([0.0, 1.0 + s, 2.0]),
                }
            }
        )
    out = scan_scores(runs, 1, ["mc_dropout", "ensemble", "heteroscedastic", "combined"])
    np.testing.assert_allclose(out["ensemble"]["k"], [0, 0.25, 0])
    np.testing.assert_allclose(out["heteroscedastic"]["k"], [0, 2.0, 2.0])  # seed 1's own
    np.testing.assert_allclose(out["combined"]["k"], [0, 1.5 + 0.25, 2.0])  # mean aleatoric + epistemic
    np.testing.assert_allclose(out["mc_dropout"]["k"], [0, 0.5, 0.6])
    with pytest.raises(ValueError, match="aleatoric"):
        scan_scores([{"k": {"sigma2": np.zeros(3)}}], 0, ["heteroscedastic"])


def test_auroc_worst_and_choice():
    rng = np.random.default_rng(0)
    err = rng.exponential(1.0, 1000)
    assert auroc_worst(err, err) == pytest.approx(1.0)
    assert auroc_worst(-err, err) == pytest.approx(0.0)
    assert abs(auroc_worst(rng.random(1000), err) - 0.5) < 0.1
    assert auroc_worst(np.ones(5), np.ones(5)) is None  # no frame above the quantile: undefined
    m = estimator_metrics(err + rng.normal(0, 0.1, 1000), err, 0.9, 4)
    assert m["auroc_worst"] > 0.9 and m["spearman"] > 0.9 and len(m["reliability"]) == 4
    val = {
        "mc_dropout": [{"auroc_worst": 0.6}, {"auroc_worst": 0.62}],
        "ensemble": [{"auroc_worst": 0.7}, {"auroc_worst": None}],
    }
    assert choose_estimator(val, "auroc_worst") == "ensemble"
    assert (
        choose_estimator({"mc_dropout": [{"spearman": None}], "ensemble": [{"spearman": None}]}, "spearman")
        == "mc_dropout"
    )


# ---- controlled data: pairs of a random texture shifted by 0, 2 or 4 px (label 0.5 mm / px in x) -----
H, W = 16, 24


def _pairs(n, rng, p_noise, p_blank):
    """(n, 2, H, W) frame pairs, (n, 1, 6) labels and the kind of each pair: 0 clean, 1 the second
    frame replaced by fresh noise (the motion cannot be seen: aleatoric), 2 both frames black
    (never seen in training: epistemic)."""
    tex = rng.random((n, H, W + 6)).astype(np.float32)
    dx = 2 * rng.integers(0, 3, n)
    a = tex[:, :, :W].copy()
    b = np.stack([tex[i, :, dx[i] : dx[i] + W] for i in range(n)])
    kind = np.where(rng.random(n) < p_noise, 1, 0)
    if p_blank:
        kind[(kind == 0) & (rng.random(n) < p_blank / (1 - p_noise))] = 2
    b[kind == 1] = rng.random(((kind == 1).sum(), H, W))
    a[kind == 2], b[kind == 2] = 0.0, 0.0
    y = np.zeros((n, 6), np.float32)
    y[:, 3], y[:, 0] = 0.5 * dx, 0.01 * dx
    return torch.from_numpy(np.stack([a, b], 1)), torch.from_numpy(y)[:, None], kind


def _train(seed, x, y, steps=400):
    torch.manual_seed(seed)
    arch = load_config()["training"]["architecture"]
    spec = {
        "name": "tiny",
        "model": "network",
        "heteroscedastic": True,
        "components": {
            "encoder": "cnn",
            "flow": "none",
            "tokens": "pool",
            "priors": False,
            "temporal": "none",
            "streams": [],
        },
        "architecture": {**arch, "dim": 16, "head_hidden": 16, "dropout": 0.2, "cnn": {"widths": [8, 16, 16]}},
    }
    model = build_from_spec(spec)
    sd = y.reshape(-1, 6).std(0).clamp_min(1e-3)
    model.set_target_stats(y.reshape(-1, 6).mean(0), sd)
    opt = torch.optim.Adam(model.parameters(), 5e-3)
    g = torch.Generator().manual_seed(seed)
    for _ in range(steps):
        idx = torch.randint(0, len(x), (32,), generator=g)
        out = model({"frames": x[idx]})
        loss = (((out["params"] - y[idx]) / sd) ** 2).mean() + gaussian_nll(out["params"], y[idx], out["log_var"], sd)
        opt.zero_grad()
        loss.backward()
        opt.step()
    return model.eval()


@pytest.fixture(scope="module")
def controlled():
    torch.set_num_threads(1)
    rng = np.random.default_rng(0)
    x, y, _ = _pairs(1000, rng, p_noise=0.15, p_blank=0.0)  # noisy pairs in training, no black ones
    xt, yt, kind = _pairs(300, rng, p_noise=0.15, p_blank=0.15)
    models = [_train(s, x, y) for s in range(3)]
    with torch.no_grad():
        preds = np.stack([m({"frames": xt})["params"][:, 0].numpy() for m in models])
        ens = seed_variance(preds)
        het = aleatoric_sigma2(models[0], {"frames": xt})[:, 0].numpy()
        mc = mc_dropout_predict(models[0], {"frames": xt}, 10, 0)[1][:, 0].numpy()
    err = np.abs(preds[0][:, 3] - yt[:, 0, 3].numpy())
    return {"kind": kind, "err": err, "ensemble": ens, "heteroscedastic": het, "combined": ens + het, "mc_dropout": mc}


def _auroc(c, score, hard_kind):
    from sklearn.metrics import roc_auc_score

    keep = np.isin(c["kind"], [0, hard_kind])  # clean frames against one kind of hard frames
    return roc_auc_score(c["kind"][keep] == hard_kind, np.asarray(c[score])[keep])


def test_hard_frames_are_the_bad_ones(controlled):
    # (a hard pair whose true shift is the middle one gets the mean right by luck: AUROC < 1)
    err, kind = controlled["err"], controlled["kind"]
    assert err[kind == 1].mean() > 2 * err[kind == 0].mean() and err[kind == 2].mean() > 2 * err[kind == 0].mean()
    assert _auroc(controlled, "err", 1) > 0.65 and _auroc(controlled, "err", 2) > 0.75


def test_heteroscedastic_head_flags_frames_whose_motion_cannot_be_seen(controlled):
    # noisy pairs were in training with their labels: the head learned they are unpredictable
    assert _auroc(controlled, "heteroscedastic", 1) > 0.75
    assert _auroc(controlled, "combined", 1) > 0.8


def test_ensemble_flags_both_kinds(controlled):
    # the seeds disagree on the noisy pairs and on black pairs they never saw
    assert _auroc(controlled, "ensemble", 1) > 0.8
    assert _auroc(controlled, "ensemble", 2) > 0.85


def test_event_aurocs():
    """auroc_flag counts the worst decile and the event frames as positives; without events it is
    auroc_worst."""
    from ultrasodm.uncertainty.estimators import estimator_metrics

    rng = np.random.default_rng(0)
    err = rng.uniform(0, 1, 200)
    events = np.zeros(200, int)
    events[:30] = 1
    err[:30] = 0.1  # the event frames are not the worst ones
    score = (events > 0).astype(float) + 0.01 * rng.uniform(0, 1, 200)
    m = estimator_metrics(score, err, 0.9, 5, events)
    assert m["auroc_event"] == pytest.approx(1.0)
    assert 0.5 < m["auroc_flag"] < 0.9  # finds the events, not the worst decile
    plain = estimator_metrics(score, err, 0.9, 5)
    assert plain["auroc_flag"] == plain["auroc_worst"] and "auroc_event" not in plain
