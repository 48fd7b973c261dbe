"""The ablation's report outputs (ultrasodm.reporting.effects) on small finished runs in the real
formats: the effects table pairs each row with its parent, and the drift curves end at FD."""

import numpy as np
import pandas as pd

from testkit.reporting import write_fake_runs
from ultrasodm.metrics.trajectory import drift_curve, trajectory_metrics
from ultrasodm.reporting.effects import ablation_effects, drift_curves_job

VARIANTS, SEEDS = ["baseline", "flow", "ultrasodm"], [0, 1]


def run_paths(root, name):
    return {(v, str(s)): root / "results" / name(v, s) for v in VARIANTS for s in SEEDS}


def test_effects_table_and_forest_plot_of_finished_runs(tmp_path):
    root = write_fake_runs(tmp_path, VARIANTS, SEEDS, n_scans=4)
    per_scan = run_paths(root, lambda v, s: f"metrics/{v}/seed{s}/test_per_scan.csv")
    out = {k: tmp_path / f"out.{k}" for k in ("csv", "md", "power", "summary")} | {
        "png": tmp_path / "forest.png",
        "pdf": tmp_path / "forest.pdf",
    }
    settings = {
        "metrics": ["DE", "GPE_score"],
        "contrasts": [["ultrasodm", "baseline"]],
        "bootstrap": 500,
        "confidence": 0.95,
        "seed": 0,
        "max_ci_width": {"DE": 100.0},
        "paper": {"variant": "ultrasodm", "reference": "baseline", "relative": {"DE": -12.1}},
    }
    effects = ablation_effects(
        per_scan,
        {"flow": "baseline", "ultrasodm": "flow"},
        {"flow": ["components.flow"], "ultrasodm": ["x"]},
        settings,
        out,
    )
    table = pd.read_csv(out["csv"])
    assert table[["variant", "parent", "kind"]].drop_duplicates().values.tolist() == [
        ["flow", "baseline", "step"],
        ["ultrasodm", "flow", "step"],
        ["ultrasodm", "baseline", "contrast"],
    ]
    # the fake runs drift less the later the variant: every step lowers DE, decided on 4 subjects
    de = effects[effects["metric"] == "DE"]
    assert (de["delta"] < 0).all() and (de["ci_high"] < 0).all() and (de["n_subjects"] == 4).all()
    assert "components.flow" in out["md"].read_text() and out["png"].stat().st_size > 0
    assert pd.read_csv(out["power"])["met"].all()
    summary = out["summary"].read_text()
    assert "| flow vs baseline | components.flow |" in summary and "better" in summary
    assert "| DE | -12.1 % |" in summary and "contrast" not in summary  # the paper's pair, not the steps


def test_drift_curves_end_at_fd_and_start_at_zero(tmp_path):
    root = write_fake_runs(tmp_path, VARIANTS, SEEDS, n_scans=3)
    predictions = run_paths(root, lambda v, s: f"predictions/{v}/seed{s}/test.h5")
    out = {"csv": tmp_path / "c.csv", "png": tmp_path / "c.png", "pdf": tmp_path / "c.pdf"}
    display = {v: {"label": v.upper()} for v in VARIANTS}
    curves = drift_curves_job(predictions, root / "results" / "cache" / "test.h5", out, display)
    assert list(dict.fromkeys(curves["variant"])) == VARIANTS and (curves["n_curves"] == 6).all()
    first = curves.groupby("variant").first()
    assert np.allclose(first["mean_mm"], 0.0)
    for v in VARIANTS:  # the last frame's mean drift is the mean FD of the per-scan tables
        fd = np.mean([pd.read_csv(root / f"results/metrics/{v}/seed{s}/test_per_scan.csv")["FD"].mean() for s in SEEDS])
        assert np.isclose(curves[curves["variant"] == v]["mean_mm"].iloc[-1], fd)


def test_drift_curve_is_the_fd_points_distance_frame_by_frame():
    rng = np.random.default_rng(0)
    from ultrasodm.core.geometry import chain_local, params_to_matrix

    T_gt = chain_local(params_to_matrix(rng.normal(0, 0.01, (9, 6)) + [0, 0, 0, 0, 0, 0.5]))
    T_pred = chain_local(params_to_matrix(rng.normal(0, 0.01, (9, 6)) + [0, 0, 0, 0, 0, 0.4]))
    S = np.diag([0.2, 0.2, 1.0, 1.0])
    curve = drift_curve(T_gt, T_pred, S, (30, 40))
    assert curve.shape == (10,) and curve[0] == 0.0
    assert np.isclose(curve[-1], trajectory_metrics(T_gt, T_pred, S, (30, 40))["FD"])
    assert curve[-1] > curve[1]  # a steady bias accumulates
