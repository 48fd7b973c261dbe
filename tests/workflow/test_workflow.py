"""The workflow as a user runs it: the default DAG plans, bad config stops early, a tiny run works."""

from __future__ import annotations

import json
import math
import subprocess
import sys

import pandas as pd
import pytest
import yaml

from testkit.config import REPO
from testkit.config import tiny_workflow_config as tiny_config
from testkit.workflow import prepare_workdir, snakemake


def test_default_dag_dry_run_plans_every_stage():
    proc = subprocess.run(
        [sys.executable, "-m", "snakemake", "-n", "--quiet", "rules"],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    planned = proc.stdout + proc.stderr
    for rule in [
        "simulate_dataset",
        "validate_dataset",
        "split_subjects",
        "preprocess",
        "precompute_flow",
        "pretrain_contrastive",
        "embed_frames",
        "group_frames",
        "init_tracking",
        "train_model",
        "predict_scans",
        "evaluate_predictions",
    ]:
        assert rule in planned, f"{rule} missing from the default DAG"


def test_default_dag_trains_every_variant_for_every_seed():
    cfg = yaml.safe_load((REPO / "config" / "config.yaml").read_text())
    proc = subprocess.run(
        [sys.executable, "-m", "snakemake", "-n", "--summary"],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    for variant in cfg["variants"]:
        for seed in cfg["seeds"]:
            assert f"results/metrics/{variant}/seed{seed}/test_summary.json" in proc.stdout


@pytest.mark.parametrize(
    "override, key",
    [
        ({"training": {"epocs": 3}}, "epocs"),
        ({"flow": {"method": "lucas-kanade"}}, "method"),
        ({"simulate": {"n_frames": 3}}, "n_frames"),
        ({"unknown_section": {}}, "unknown_section"),
    ],
)
def test_bad_config_stops_before_any_job(tmp_path, override, key):
    workdir = prepare_workdir(tmp_path, tiny_config(override))
    proc = snakemake(workdir, "--cores", "1", timeout=120)
    assert proc.returncode != 0
    assert key in proc.stderr + proc.stdout
    assert not (workdir / "results").exists(), "a job ran despite the invalid config"


def test_tiny_run_evaluates_every_variant(tiny_run):
    cfg = yaml.safe_load((tiny_run / "config" / "config.yaml").read_text())
    for variant in cfg["variants"]:
        for seed in cfg["seeds"]:
            run_dir = tiny_run / "results" / "metrics" / variant / f"seed{seed}"
            table = pd.read_csv(run_dir / "test_per_scan.csv")
            assert len(table) >= 1
            summary = json.loads((run_dir / "test_summary.json").read_text())
            blob = json.dumps(summary)
            assert "DE" in blob and "GPE" in blob
            de = table["DE"].to_numpy()
            assert all(math.isfinite(v) and v >= 0 for v in de), (variant, de)


def test_tiny_run_is_complete_nothing_left_to_do(tiny_run):
    proc = snakemake(tiny_run, "-n", timeout=120)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "Nothing to be done" in proc.stdout + proc.stderr


def test_tiny_run_runtime_table_covers_every_rule(tiny_run):
    """Every rule of the run but the collector itself is benchmarked, so the runtime table shows
    all of the reproduction's time, not only the costly rules."""
    proc = snakemake(tiny_run, "-n", "--forceall", "--quiet", "rules", timeout=120)
    assert proc.returncode == 0, proc.stderr[-3000:]
    planned = {
        line.split()[0]
        for line in (proc.stdout + proc.stderr).splitlines()
        if len(line.split()) == 2 and line.split()[1].isdigit()
    } - {"total"}
    assert {"train_model", "select_best_model", "embed_frames"} <= planned
    timed = set(pd.read_csv(tiny_run / "reports" / "tables" / "runtime.csv")["rule"])
    assert planned - timed == {"all", "collect_benchmarks"}
