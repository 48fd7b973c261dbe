"""Report tables and figures: seed aggregation, best-bold, formats, and that the figures draw the data."""

from __future__ import annotations

import json
import math

import matplotlib
import numpy as np
import pandas as pd
import pytest

from testkit.config import tiny_config
from testkit.reporting import write_fake_runs
from ultrasodm.core.errors import DataError
from ultrasodm.models.variants import variant_display
from ultrasodm.reporting import collect, tables
from ultrasodm.reporting.figures import ablation_figure, training_curves_figure
from ultrasodm.reporting.tables import TABLE1, TABLE2, TUSREC_TABLE, Column, TableSpec
from ultrasodm.reporting.trajectories import centre_trajectory, choose_scans, load_trajectories, trajectory_figure
from ultrasodm.reporting.variants import ordered_variants, role_colour, variant_label

matplotlib.use("Agg")

VARIANTS = ["ultrasodm", "baseline", "my_ablation", "flow"]  # on purpose not the config's row order
# label, role and colour of the default config's variants, in its row order (the paper's)
DISPLAY = variant_display(tiny_config())
SEEDS = [0, 1]


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    root = write_fake_runs(tmp_path_factory.mktemp("runs"), VARIANTS, SEEDS)
    per_scan = {
        (v, str(s)): root / "results" / "metrics" / v / f"seed{s}" / "test_per_scan.csv"
        for v in VARIANTS
        for s in SEEDS
    }
    return root, per_scan


def _per_seed(rows):
    return pd.DataFrame(rows, columns=["variant", "seed", "DE", "GPE_score"])


def test_order_puts_paper_variants_first_and_extras_last():
    assert ordered_variants(["my_new", "ultrasodm", "linear", "baseline", "zzz"], DISPLAY) == [
        "linear",
        "baseline",
        "ultrasodm",
        "my_new",
        "zzz",
    ]
    assert variant_label("flow", DISPLAY) == "+ Optical flow"
    assert variant_label("flow", {"flow": {"label": "OF"}}) == "OF"
    assert variant_label("my_new", DISPLAY) == "my_new"
    assert role_colour("ultrasodm", DISPLAY) != role_colour("baseline", DISPLAY) != role_colour("linear", DISPLAY)


def test_rows_follow_the_config_entries_and_their_order_key():
    cfg = tiny_config(
        {
            "zeta": {"label": "Zeta", "role": "ablation", "components": {"encoder": "cnn"}},
            "alpha": {"components": {"encoder": "cnn"}, "order": 0.5},
        }
    )
    display = variant_display(cfg)
    names = list(display)
    # a new entry comes after the defaults; `order: 0.5` puts alpha between rows 0 and 1
    assert names[:3] == ["linear", "alpha", "cnn_of"] and names[-1] == "zeta"
    assert display["zeta"] == {"label": "Zeta", "role": "ablation", "colour": None}
    assert display["alpha"]["label"] == "alpha" and display["alpha"]["role"] == "extra"
    per_seed = _per_seed([["zeta", "0", 1.0, 0.5], ["alpha", "0", 2.0, 0.5], ["linear", "0", 3.0, 0.5]])
    s = tables.summarise_over_seeds(per_seed, [Column("DE", "DE", "mm")], display)
    assert list(s.index) == ["linear", "alpha", "zeta"]


def test_mean_and_sd_over_seeds():
    per_seed = _per_seed(
        [
            ["ultrasodm", "0", 1.0, 0.9],
            ["ultrasodm", "1", 3.0, 0.7],
            ["ultrasodm", "2", 2.0, np.nan],
            ["baseline", "0", 5.0, 0.1],
        ]
    )
    cols = [Column("DE", "DE", "mm"), Column("GPE_score", "GPE*", better="higher", decimals=3)]
    s = tables.summarise_over_seeds(per_seed, cols, DISPLAY)
    assert list(s.index) == ["baseline", "ultrasodm"]  # row order, not input order
    assert s.loc["ultrasodm", "DE_mean"] == pytest.approx(2.0)
    assert s.loc["ultrasodm", "DE_sd"] == pytest.approx(1.0)  # sample SD of 1, 3, 2
    assert s.loc["ultrasodm", "GPE_score_mean"] == pytest.approx(0.8)  # NaN seed skipped
    assert s.loc["ultrasodm", "GPE_score_n"] == 2
    assert math.isnan(s.loc["baseline", "DE_sd"])  # one seed: no SD
    assert tables.best_variants(s, cols[0]) == {"ultrasodm"}  # lowest DE
    assert tables.best_variants(s, cols[1]) == {"ultrasodm"}  # highest score
    alone = tables.summarise_over_seeds(per_seed[per_seed.variant == "baseline"], cols)
    assert tables.best_variants(alone, cols[0]) == set()  # one row: nothing to compare, nothing bold
    with pytest.raises(ValueError, match="more than once"):
        tables.summarise_over_seeds(pd.concat([per_seed, per_seed.iloc[:1]]), cols)


def test_ties_at_display_precision_are_all_bold():
    per_seed = _per_seed([["flow", "0", 1.001, 0.5], ["baseline", "0", 1.004, 0.5], ["linear", "0", 1.2, 0.4]])
    s = tables.summarise_over_seeds(per_seed, [Column("DE", "DE", "mm")])
    assert tables.best_variants(s, Column("DE", "DE", "mm")) == {"flow", "baseline"}


def test_formats_bold_the_best_and_carry_units():
    per_seed = _per_seed(
        [
            ["baseline", "0", 2.0, 0.5],
            ["baseline", "1", 2.5, 0.6],
            ["ultrasodm", "0", 1.0, 0.8],
            ["ultrasodm", "1", 1.5, 0.9],
        ]
    )
    spec = TableSpec(
        "t", "Table 9", "Test", (Column("DE", "DE", "mm"), Column("GPE_score", "GPE*", better="higher", decimals=3))
    )
    s = tables.summarise_over_seeds(per_seed, spec.columns, DISPLAY)
    md = tables.to_markdown(s, spec, DISPLAY).splitlines()
    assert md[0] == "| Method | DE (mm) \u2193 | GPE* \u2191 |"
    assert md[2] == "| Baseline (EfficientNet) | 2.25 (0.35) | 0.550 (0.071) |"
    assert md[3] == "| UltrasODM | **1.25 (0.35)** | **0.850 (0.071)** |"
    tex = tables.to_latex(s, spec, DISPLAY)
    assert r"UltrasODM & \textbf{1.25} (0.35) & \textbf{0.850} (0.071) \\" in tex
    assert r"DE (mm) $\downarrow$" in tex and r"\toprule" in tex
    html = tables.to_html(s, spec)
    assert "<td><b>1.25 (0.35)</b></td>" in html and "<td>2.25 (0.35)</td>" in html
    csv = tables.to_csv_frame(s, spec)
    assert list(csv.columns) == ["variant", "method", "n_seeds", "DE_mean", "DE_sd", "GPE_score_mean", "GPE_score_sd"]
    assert csv.loc[csv.variant == "ultrasodm", "DE_mean"].item() == pytest.approx(1.25)


def test_undefined_values_show_a_dash():
    assert tables.format_value(float("nan"), float("nan"), 2) == "\u2013"
    assert tables.format_value(1.23456, float("nan"), 2) == "1.23"
    assert tables.format_value(1.23456, 0.1, 1) == "1.2 (0.1)"


def test_per_seed_means_average_the_test_scans(runs):
    root, per_scan = runs
    cols = tables.metric_columns(tables.METRIC_TABLES)
    per_seed = collect.per_seed_means(per_scan, cols)
    assert len(per_seed) == len(VARIANTS) * len(SEEDS)
    table = pd.read_csv(per_scan[("flow", "1")])
    row = per_seed[(per_seed.variant == "flow") & (per_seed.seed == "1")].iloc[0]
    assert row["DE"] == pytest.approx(table["DE"].mean())
    assert row["DR"] == pytest.approx(table["FDR"].mean() / 100)  # Table 1's DR = FDR / 100
    assert row["GLE"] == pytest.approx(table["GLE"].mean())
    assert row["n_scans"] == len(table)


def test_metric_tables_on_real_per_scan_files(runs, tmp_path):
    from ultrasodm.reporting.jobs import make_metric_tables

    root, per_scan = runs
    outputs = {spec.name: tables.table_paths(tmp_path, spec.name) for spec in tables.METRIC_TABLES}
    summaries = make_metric_tables(per_scan, outputs, DISPLAY)
    t2 = pd.read_csv(tmp_path / "table2.csv")
    assert list(t2.variant) == ["baseline", "flow", "ultrasodm", "my_ablation"]
    # The fake drift shrinks with the variant's index in VARIANTS: flow (index 3) drifts least.
    assert t2.loc[t2.DE_mean.idxmin(), "variant"] == "flow"
    for spec in (TABLE1, TABLE2, TUSREC_TABLE):
        md = (tmp_path / f"{spec.name}.md").read_text()
        assert "Mean over 2 training seeds of the per-seed value (the mean over the test scans" in md
        assert md.count("**") >= 2 * len(spec.columns) + 2  # title + one bold cell per column
        assert (tmp_path / f"{spec.name}.tex").read_text().count(r"\textbf") >= len(spec.columns)
    flow_de = summaries["table2"].loc["flow"]
    seeds_de = [pd.read_csv(per_scan[("flow", str(s))])["DE"].mean() for s in SEEDS]
    assert flow_de["DE_mean"] == pytest.approx(np.mean(seeds_de))
    assert flow_de["DE_sd"] == pytest.approx(np.std(seeds_de, ddof=1))


def test_run_paths_rejects_a_list_in_another_order(runs):
    _, per_scan = runs
    keys = list(per_scan)
    paths = [per_scan[k] for k in keys]
    assert collect.run_paths(paths, keys) == {k: str(per_scan[k]) for k in keys}
    with pytest.raises(ValueError, match="expected the file of variant"):
        collect.run_paths(paths[::-1], keys)


def test_bad_inputs_name_the_file(tmp_path):
    bad = tmp_path / "metrics" / "v" / "seed0" / "test_per_scan.csv"
    bad.parent.mkdir(parents=True)
    bad.write_text("DE,FD\n1,2\n")
    with pytest.raises(DataError, match="test_per_scan.csv: per-scan table has no 'key' column"):
        collect.per_seed_means({("v", "0"): bad}, [Column("DE", "DE")])
    stats = tmp_path / "train_stats.json"
    stats.write_text(json.dumps({"variant": "v"}))
    with pytest.raises(DataError, match="train_stats.json: training stats have no 'history'"):
        collect.training_histories({("v", "0"): stats})


def test_training_histories_skip_runs_without_a_loop(runs):
    root, _ = runs
    stats = {
        (v, str(s)): root / "results" / "models" / v / f"seed{s}" / "train_stats.json"
        for v in ["linear", *VARIANTS]
        for s in SEEDS
        if v != "linear" or s == 0
    }
    (root / "results" / "models" / "linear" / "seed0").mkdir(parents=True, exist_ok=True)
    (root / "results" / "models" / "linear" / "seed0" / "train_stats.json").write_text('{"history": []}')
    hist = collect.training_histories(stats)
    assert "linear" not in set(hist.variant)
    assert len(hist) == len(VARIANTS) * len(SEEDS) * 3
    fig = training_curves_figure(hist, DISPLAY)
    # One bold mean line per variant and one thin line per seed, in each panel.
    for ax in fig.axes:
        assert len(ax.lines) == len(VARIANTS) * (len(SEEDS) + 1)
    mean_line = [ln for ln in fig.axes[1].lines if ln.get_label() == "UltrasODM"][0]
    expected = hist[hist.variant == "ultrasodm"].groupby("epoch")["val_total"].mean()
    np.testing.assert_allclose(mean_line.get_ydata(), expected.to_numpy())


def test_ablation_bars_are_means_and_dots_are_seeds():
    per_seed = _per_seed(
        [
            ["baseline", "0", 2.0, 0.5],
            ["baseline", "1", 3.0, 0.5],
            ["ultrasodm", "0", 1.0, 0.5],
            ["ultrasodm", "1", 1.4, 0.5],
        ]
    )
    fig = ablation_figure(per_seed, [Column("DE", "DE", "mm")], DISPLAY)
    ax = fig.axes[0]
    widths = [p.get_width() for p in ax.patches]
    assert widths == pytest.approx([2.5, 1.2])  # row order: baseline, then UltrasODM
    dots = np.concatenate([c.get_offsets()[:, 0] for c in ax.collections])
    assert sorted(dots) == pytest.approx([1.0, 1.4, 2.0, 3.0])
    assert [t.get_text() for t in ax.get_yticklabels()] == ["Baseline (EfficientNet)", "UltrasODM"]


def test_centre_trajectory_and_scan_choice():
    S = np.diag([0.5, 0.25, 1.0, 1.0])
    T = np.repeat(np.eye(4)[None], 3, axis=0)
    T[1, :3, 3] = [1, 2, 3]
    T[2, :3, :3] = [[0, -1, 0], [1, 0, 0], [0, 0, 1]]  # 90 degrees about z
    p = centre_trajectory(T, S, (5, 9))  # centre pixel (5, 3) -> (2.5, 0.75, 0) mm
    np.testing.assert_allclose(p, [[2.5, 0.75, 0], [3.5, 2.75, 3], [-0.75, 2.5, 0]])
    keys = [f"sub{i:03d}__x" for i in range(10)]
    assert choose_scans(keys[::-1], 3) == ["sub000__x", "sub004__x", "sub009__x"]
    assert choose_scans(keys, 20) == keys
    assert choose_scans(keys, 3, ["sub002__x"]) == ["sub002__x"]
    with pytest.raises(DataError, match="no test scan"):
        choose_scans(keys, 3, ["sub099__x"])


def test_trajectory_figure_draws_gt_green_and_prediction_red(runs):
    root, _ = runs
    preds = {v: root / "results" / "predictions" / v / "seed0" / "test.h5" for v in ["baseline", "ultrasodm"]}
    data = load_trajectories(root / "results" / "cache" / "test.h5", preds, n_scans=2)
    assert len(data["scans"]) == 2
    fig = trajectory_figure(data, list(preds))
    assert len(fig.axes) == 4
    ax = fig.axes[1]  # first scan, UltrasODM
    gt, pred = ax.lines[0], ax.lines[1]
    assert gt.get_color() == "#2ca02c" and gt.get_linestyle() == "--"
    assert pred.get_color() == "#d62728" and pred.get_linestyle() == "--"
    xs, ys, zs = pred.get_data_3d()
    np.testing.assert_allclose(np.stack([xs, ys, zs], 1), data["pred"]["ultrasodm"][data["scans"][0]])
    de = pd.read_csv(root / "results" / "metrics" / "ultrasodm" / "seed0" / "test_per_scan.csv").set_index("key")
    assert f"DE {de.loc[data['scans'][0], 'DE']:.2f} mm" in ax.get_title()
    # Ground truth and prediction start together at frame 0 and differ later.
    assert np.allclose(data["gt"][data["scans"][0]][0], data["pred"]["ultrasodm"][data["scans"][0]][0])
    assert not np.allclose(data["gt"][data["scans"][0]][-1], data["pred"]["ultrasodm"][data["scans"][0]][-1])


# --------------------------------------------------------------------------- human in the loop
def _hitl_files(tmp_path, variant, seed, auroc_shift):
    """The HITL stage's per-run files, written by its own functions from known per-frame data."""
    from ultrasodm.core.utils import write_json
    from ultrasodm.hitl.prompts import confusion_matrix, prompt_accuracy
    from ultrasodm.hitl.reacquire_jobs import reacquisition_summary
    from ultrasodm.uncertainty.calibration import evaluate_thresholds
    from ultrasodm.uncertainty.gate import Thresholds

    rng = np.random.default_rng(seed)
    error = rng.gamma(2.0, 0.5, 400)
    sigma2 = error * auroc_shift + rng.normal(0, 1, 400)  # informative when auroc_shift is large
    th = Thresholds(
        float(np.quantile(sigma2, 0.7)),
        float(np.quantile(sigma2, 0.9)),
        {"acceptable_error_mm": 1.5, "critical_error_mm": 3.0},
    )
    paths = {k: tmp_path / k / variant / f"seed{seed}" / "out.json" for k in ("reports", "prompts", "reacq")}
    write_json(paths["reports"], evaluate_thresholds(sigma2, error, th))
    events = np.array([0] * 6 + [1] * 4)
    prompts = [None] * 5 + ["Slow down probe"] + ["Slow down probe"] * (2 + seed) + [None] * (2 - seed)
    write_json(paths["prompts"], {"gated": prompt_accuracy(confusion_matrix(events, prompts)[0])})
    table = pd.DataFrame(
        [
            {
                "seed": seed,
                "key": k,
                "condition": c,
                "reacquired_frames": 1,
                "reacquired_event_frames": 0,
                "critical_frames": 0,
                "FD": fd,
                "DE": fd / 2,
            }
            for k, base in (("a", 4.0), ("b", 6.0))
            for c, fd in (("before", base), ("reacquired", base - 1), ("random_control", base + 0.5))
        ]
    )
    write_json(paths["reacq"], {"conditions": reacquisition_summary(table)})
    return paths


def test_hitl_table_from_the_hitl_stage_outputs(tmp_path):
    from ultrasodm.reporting.jobs import make_hitl_table

    files = {
        (v, str(s)): _hitl_files(tmp_path, v, s, shift)
        for v, shift in (("ultrasodm", 3.0), ("flow", 0.0))
        for s in (0, 1)
    }
    pick = lambda kind: {k: p[kind] for k, p in files.items()}  # noqa: E731
    out = tables.table_paths(tmp_path / "tables", "hitl")
    summary = make_hitl_table(pick("reports"), out, pick("prompts"), pick("reacq"))
    per_seed = collect.hitl_per_seed(pick("reports"), pick("prompts"), pick("reacq"))
    u = summary.loc["ultrasodm"]
    # Prompt accuracy: 2 of 4 rapid-motion frames (seed 0), 3 of 4 (seed 1); one false prompt in 6.
    assert u["prompt_accuracy_mean"] == pytest.approx(62.5)
    assert u["false_prompt_rate_mean"] == pytest.approx(100 / 6)
    assert u["FD_before_mean"] == pytest.approx(5.0) and u["FD_after_mean"] == pytest.approx(4.0)
    assert u["FD_control_mean"] == pytest.approx(5.5)
    auroc = per_seed.loc[per_seed.variant == "ultrasodm", "auroc"]
    assert u["auroc_mean"] == pytest.approx(auroc.mean()) and u["auroc_sd"] == pytest.approx(auroc.std(ddof=1))
    assert u["auroc_mean"] > 0.8 > summary.loc["flow", "auroc_mean"]  # informative sigma^2 vs. noise
    md = (tmp_path / "tables" / "hitl.md").read_text()
    assert "| AUROC \u2191 |" in md and "FD after reacq. (mm)" in md
    assert f"**{u['auroc_mean']:.3f} ({u['auroc_sd']:.3f})**" in md
    # Real data: no prompts, no reacquisition -> those columns are left out.
    make_hitl_table(pick("reports"), {"csv": tmp_path / "real.csv"})
    assert [c for c in pd.read_csv(tmp_path / "real.csv").columns if c.endswith("_mean")] == [
        "auroc_mean",
        "auroc_worst_mean",
        "spearman_rho_mean",
    ]


def test_safety_loop_on_a_real_tiny_model(tmp_path):
    """MC-dropout predictions of an (untrained) tiny UltrasODM on a tiny split, the HITL stage's
    per-frame table and gate, then the figure with saliency maps of the chosen frames."""
    import torch
    from PIL import Image

    from testkit.config import tiny_config
    from testkit.models import write_tiny_split
    from ultrasodm.hitl.frames import frame_table
    from ultrasodm.models.registry import build_model, model_record
    from ultrasodm.models.variants import variant_spec
    from ultrasodm.predict.mc import mc_predict_split
    from ultrasodm.reporting.safety_loop import choose_frames, choose_scan, plot_safety_loop
    from ultrasodm.training.data import SplitFiles
    from ultrasodm.uncertainty.gate import LEVEL_NAMES, Thresholds, gate_levels, save_thresholds

    cfg = tiny_config()
    paths = write_tiny_split(tmp_path, "test", n_scans=2, n_frames=14)
    torch.manual_seed(0)
    model = build_model("ultrasodm", cfg, embedding_dim=3)
    torch.save(model_record(model, variant_spec(cfg, "ultrasodm"), 3, window=4), tmp_path / "model.pt")
    files = SplitFiles(paths["cache"], paths["flow"], paths["embedding"], paths["group"])
    mc_predict_split(tmp_path / "model.pt", files, tmp_path / "unc.h5", k=3, seed=0, window=4, split="test")
    frames = frame_table(tmp_path / "unc.h5", paths["cache"])
    th = Thresholds(*[float(q) for q in np.quantile(frames["gate_score"], [0.5, 0.85])])
    save_thresholds(tmp_path / "th.json", th)
    frames["level"] = [LEVEL_NAMES[c] for c in gate_levels(frames["gate_score"], th.tau1, th.tau2)]
    frames.to_csv(tmp_path / "frames.csv", index=False)

    key = choose_scan(frames)
    scan = frames[frames.key == key]
    picks = choose_frames(scan, 3)
    levels = scan.set_index("frame").loc[picks, "level"]
    assert set(levels) == set(scan["level"]) & {"safe", "caution", "critical"}  # one of each present level
    crit = scan[scan.level == "critical"]
    if len(crit):
        assert int(crit.sort_values("gate_score")["frame"].iloc[-1]) in picks  # the most uncertain critical frame
    png, pdf = tmp_path / "loop.png", tmp_path / "loop.pdf"
    shown = plot_safety_loop(
        tmp_path / "model.pt",
        files,
        tmp_path / "frames.csv",
        tmp_path / "th.json",
        [png, pdf],
        window=4,
        ig_steps=2,
        k=3,
        seed=0,
    )
    assert shown == {"scan": key, "frames": picks}
    pixels = np.asarray(Image.open(png).convert("L"), dtype=float)
    assert pixels.std() > 20 and pdf.stat().st_size > 10_000
