"""Cross-validation end to end on the tiny data: two folds each take the test role (one of them the
configured test fold, whose run is the workflow's own), every variant runs on both, and the tables'
mean (SD) is over the folds' and seeds' runs."""

import json
import re
import sqlite3

import numpy as np
import pandas as pd
import pytest

from testkit.config import tiny_workflow_config
from testkit.workflow import prepare_workdir, snakemake
from ultrasodm.metrics import read_per_scan_table

FOLDS = [0, 3]
# four folds of one subject; the configured layout tests fold 3, so fold 0's run trains on folds 1
# and 2 and validates on fold 3, and fold 3's run is the workflow's own
CROSSVAL = {
    "simulate": {"test_subjects": 0},
    "split": {
        "n_folds": 4,
        "train_folds": [0, 1],
        "val_folds": [2],
        "test_folds": [3],
        "test_subjects": "folds",
        "cross_validate": True,
        "cross_validate_folds": FOLDS,
    },
}
VARIANTS = ["linear", "baseline", "flow"]  # no network, the baseline and one buildup step


def _crossval_config() -> dict:
    cfg = tiny_workflow_config(CROSSVAL)
    cfg["variants"] = {name: cfg["variants"][name] for name in VARIANTS}
    cfg["variants"]["linear"]["seeds"] = [0, 1]
    return cfg


def test_a_folds_copy_of_a_rule_takes_the_threads_and_resources_set_for_the_rule(tmp_path):
    """The SLURM profile sets threads and resources by rule name: fold<k>_train_model must get
    what it sets for train_model (a GPU, its memory), or the folds would train without one."""
    workdir = prepare_workdir(tmp_path, _crossval_config())
    set_by_name = ("--set-threads", "train_model=5", "--set-resources", "train_model:mem_mb=1234")
    target = "reports/tables/crossval_runs.csv"
    proc = snakemake(workdir, "-n", "--cores", "8", target, *set_by_name, timeout=300)  # options taking lists last
    assert proc.returncode == 0, proc.stderr[-3000:]
    jobs = [block for block in proc.stdout.split("\n\n") if re.search(r"^rule fold\d_train_model:", block, re.M)]
    assert len(jobs) == len(VARIANTS) + 1  # fold 0's (fold 3's are train_model's own); linear trains two seeds
    for block in jobs:
        assert "threads: 5" in block and "mem_mb=1234" in block, block


@pytest.fixture(scope="module")
def crossval_run(tmp_path_factory):
    cfg = _crossval_config()
    workdir = prepare_workdir(tmp_path_factory.mktemp("crossval_run"), cfg)
    proc = snakemake(workdir, "--cores", "2", "reports/tables/crossval_runs.csv", "--quiet", "progress")
    (workdir / "snakemake.stderr").write_text(proc.stderr)
    if proc.returncode != 0:
        pytest.fail(f"cross-validation run failed (rc={proc.returncode}):\n{proc.stderr[-6000:]}")
    return workdir, cfg


def test_each_fold_tests_its_own_subjects_and_trains_on_others(crossval_run):
    workdir, _ = crossval_run
    paths = {0: "results/crossval/fold0/splits/split.json", 3: "results/splits/split.json"}
    splits = [json.loads((workdir / paths[k]).read_text()) for k in FOLDS]
    for k, split in zip(FOLDS, splits):
        assert split["test"] == split["folds"][k]
        assert not set(split["test"]) & (set(split["train"]) | set(split["val"]))
    assert splits[0]["folds"] == splits[1]["folds"]  # one fold layout, rotated
    assert not set(splits[0]["test"]) & set(splits[1]["test"])
    assert splits[0]["val"] == splits[1]["test"] and not (workdir / "results/crossval/fold3").exists()


def test_tables_are_the_mean_and_sd_over_every_fold_and_seed(crossval_run):
    workdir, cfg = crossval_run
    runs = pd.read_csv(workdir / "reports/tables/crossval_runs.csv", dtype={"fold": str, "seed": str})
    expected = {
        (f"fold{k}", v, str(s)) for k in FOLDS for v in VARIANTS for s in cfg["variants"][v].get("seeds", cfg["seeds"])
    }
    assert set(zip(runs["fold"], runs["variant"], runs["seed"])) == expected
    for row in runs.itertuples():
        run_dir = "results" if row.fold == "fold3" else f"results/crossval/{row.fold}"
        per_scan = read_per_scan_table(workdir / f"{run_dir}/metrics/{row.variant}/seed{row.seed}/test_per_scan.csv")
        assert np.isclose(row.DE, per_scan["DE"].mean())
    table1 = pd.read_csv(workdir / "reports/tables/crossval_table1.csv").set_index("variant")
    for variant in VARIANTS:
        des = runs.loc[runs["variant"] == variant, "DE"]
        assert (
            table1.loc[variant, "n_seeds"] == len(des) == 2 * len(cfg["variants"][variant].get("seeds", cfg["seeds"]))
        )
        assert np.isclose(table1.loc[variant, "DE_mean"], des.mean())
        assert np.isclose(table1.loc[variant, "DE_sd"], des.std(ddof=1))


def test_each_fold_tracks_its_runs_in_its_own_experiment(crossval_run):
    workdir, cfg = crossval_run
    db = workdir / "results" / "mlflow" / "mlflow.db"
    with sqlite3.connect(db) as con:
        rows = con.execute(
            "select e.name, count(*) from runs r join experiments e on r.experiment_id = e.experiment_id "
            "join tags t on t.run_uuid = r.run_uuid where t.key = 'stage' and t.value = 'models' group by e.name"
        ).fetchall()
    experiment = cfg["tracking"]["experiment"]
    trained = sum(len(cfg["variants"][v].get("seeds", cfg["seeds"])) for v in VARIANTS)  # one run per (variant, seed)
    assert dict(rows) == {f"{experiment}-crossval-fold0": trained, experiment: trained}  # fold 3: the run itself
