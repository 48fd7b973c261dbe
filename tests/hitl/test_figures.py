"""The HITL figures name the gate's estimator and its quantity: a variance sigma^2 for MC dropout
and its kin, a probability for the acquisition classifier; the saliency maps say they explain the
pose regressor (MC dropout) when another estimator gates."""

import numpy as np
import pandas as pd
import pytest

from ultrasodm.hitl import figures, prompt_jobs, reacquire_jobs
from ultrasodm.reporting.safety_loop import safety_loop_figure

REPORT = {
    "reliability": [{"sigma2_mean": m, "error_mean_mm": e, "error_se_mm": 0.1} for m, e in ((0.1, 1.0), (0.5, 2.0))],
    "auroc_unacceptable": 0.7,
    "tau1": 0.2,
    "tau2": 0.4,
    "acceptable_error_mm": 1.5,
    "critical_error_mm": 3.0,
}


def _texts(fig) -> str:
    parts = [t.get_text() for t in fig.texts]
    if fig._suptitle is not None:
        parts.append(fig._suptitle.get_text())
    for ax in fig.axes:
        parts += [ax.get_xlabel(), ax.get_ylabel(), ax.get_title()] + [t.get_text() for t in ax.texts]
    return "\n".join(parts)


def test_reliability_axes_name_the_estimators_quantity():
    acq = figures.reliability_figure({"seed 0": REPORT}, estimator="acquisition")
    assert "acquisition-failure probability" in acq.axes[0].get_xlabel() and "sigma" not in acq.axes[0].get_xlabel()
    mc = figures.reliability_figure({"seed 0": REPORT})
    assert "MC-dropout variance" in mc.axes[0].get_xlabel()
    comp = {
        "estimators": ["mc_dropout", "acquisition"],
        "chosen": "acquisition",
        "worst_quantile": 0.9,
        "summary": [],
        "splits": {
            "test": {n: [{"seed": 0, "reliability": REPORT["reliability"]}] for n in ("mc_dropout", "acquisition")}
        },
    }
    fig = figures.estimator_reliability_figure({"v": comp})
    labels = [ax.get_xlabel() for ax in fig.axes if ax.get_visible()]
    assert "MC-dropout variance" in labels[0] and "acquisition-failure probability" in labels[1]
    assert "[gate]" in fig.axes[1].get_title()


def _examples(n=2, size=(12, 16)):
    rng = np.random.default_rng(0)
    return {
        t: {"frame": rng.integers(0, 255, size), "saliency": rng.random(size), "heatmap": rng.random(size)}
        for t in range(2, 2 + n)
    }


@pytest.mark.parametrize("estimator", ["acquisition", "mc_dropout"])
def test_saliency_and_safety_loop_say_what_the_maps_explain(estimator):
    shown = [{**ex, "title": f"frame {t}"} for t, ex in _examples().items()]
    sal = _texts(figures.saliency_figure(shown, estimator))
    assert "pose regressor" in sal  # the heatmap column: MC dropout's gradient, always
    assert ("not the gate's score" in sal) == (estimator != "mc_dropout")

    scan = pd.DataFrame(
        {
            "key": "k",
            "frame": range(1, 9),
            "gate_score": [0.05, 0.1, 0.9, 0.2, 0.5, 0.95, 0.1, 0.3],
            "level": ["safe", "safe", "critical", "safe", "caution", "critical", "safe", "caution"],
            "event": [0, 0, 2, 0, 0, 2, 0, 0],
        }
    )
    fig = safety_loop_figure(scan, 0.3, 0.8, _examples(), estimator=estimator)
    text = _texts(fig)
    if estimator == "acquisition":
        assert fig.axes[0].get_ylabel() == "acquisition-failure probability $p_t$"
        assert "$p$ = 0.9" in text and "$\\sigma^2$ =" not in text and "not the gate's score" in text
    else:
        assert "MC-dropout variance" in fig.axes[0].get_ylabel() and "$\\sigma^2$ = 0.9" in text
        assert "not the gate's score" not in text


def test_prompt_and_reacquisition_figures_name_the_gate(tmp_path, monkeypatch):
    drawn = []
    monkeypatch.setattr(figures, "save_figure", lambda fig, *paths: drawn.append(_texts(fig)))
    conf = tmp_path / "conf.csv"
    pd.DataFrame(
        [{"mode": m, "event": "none", "prompt": "(no prompt)", "count": 3} for m in ("gated", "ungated")]
    ).to_csv(conf, index=False)
    acc = {"accuracy": 0.5, "accuracy_when_prompted": 0.5, "false_prompt_rate": 0.0, "per_event": {}}
    acc["by_event_frame"] = []
    summ = tmp_path / "summ.json"
    summ.write_text(
        pd.Series({"variant": "v", "seed": 0, "estimator": "acquisition", "gated": acc, "ungated": acc}).to_json()
    )
    prompt_jobs.plot_prompts_job({0: conf}, {0: summ}, tmp_path / "acc.csv", None, None)
    titles = " ".join(drawn[-1].split())  # the panel titles are wrapped
    assert "gate score of v: acquisition-failure classifier (acquisition-failure probability" in titles
    assert "sigma^2" not in drawn[-1]
    table = tmp_path / "per_scan.csv"
    rows = [
        {"variant": "v", "seed": 0, "estimator": "acquisition", "key": "k", "condition": c, "reacquired_frames": 2}
        | {"reacquired_event_frames": 1, "critical_frames": None, "FD": 3.0, "DE": 2.0, "MD": 1.0}
        for c in ("before", "reacquired")
    ]
    pd.DataFrame(rows).to_csv(table, index=False)
    reacquire_jobs.plot_reacquisition_job({0: table}, tmp_path / "r.csv", None, None)
    assert "critical frames of the v: acquisition-failure classifier" in drawn[-1]
