"""Cross-validation tables: mean (SD) over folds and seeds together, every run kept."""

import numpy as np
import pandas as pd

from ultrasodm.metrics import write_per_scan_table
from ultrasodm.reporting.crossval import CROSSVAL_TABLES, crossval_tables
from ultrasodm.reporting.tables import table_paths


def _write_runs(root, values):
    """values: {(fold, variant, seed): [DE of each test scan]} -> per-scan CSVs."""
    paths = {}
    for (fold, variant, seed), des in values.items():
        path = root / fold / variant / f"seed{seed}" / "test_per_scan.csv"
        write_per_scan_table([{"key": f"s{i}", "DE": de, "FDR": 10.0 * de} for i, de in enumerate(des)], path)
        paths[(fold, variant, seed)] = path
    return paths


def test_mean_and_sd_are_over_every_fold_and_seed_of_a_variant(tmp_path):
    values = {
        ("fold0", "baseline", "0"): [1.0, 3.0],  # run mean 2
        ("fold0", "baseline", "1"): [4.0],  # 4
        ("fold1", "baseline", "0"): [6.0, 6.0, 6.0],  # 6
        ("fold1", "baseline", "1"): [8.0],  # 8
        ("fold0", "flow", "0"): [1.0],
        ("fold1", "flow", "0"): [2.0],
    }
    outputs = {spec.name: table_paths(tmp_path / "tables", spec.name) for spec in CROSSVAL_TABLES}
    written = crossval_tables(
        _write_runs(tmp_path, values), outputs, tmp_path / "runs.csv", {"flow": {}, "baseline": {}}
    )
    table1 = written["crossval_table1"]
    assert table1.loc["baseline", "DE_mean"] == 5.0
    assert np.isclose(table1.loc["baseline", "DE_sd"], np.std([2.0, 4.0, 6.0, 8.0], ddof=1))
    assert table1.loc["baseline", "n_seeds"] == 4 and table1.loc["flow", "n_seeds"] == 2
    assert np.isclose(table1.loc["flow", "DR_mean"], 0.15)  # DR = FDR / 100 of the per-run means
    runs = pd.read_csv(tmp_path / "runs.csv", dtype={"fold": str, "seed": str})
    assert list(runs["variant"]) == ["flow", "flow"] + ["baseline"] * 4  # the display's row order
    assert list(runs.loc[runs["variant"] == "baseline", "DE"]) == [2.0, 4.0, 6.0, 8.0]
    note = (tmp_path / "tables" / "crossval_table1.md").read_text()
    assert "Mean over 2 or 4 (fold, seed) runs" in note and "SD over runs" in note
