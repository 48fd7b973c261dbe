"""Collecting Snakemake benchmark files into the runtime table (a second)."""

import json
import os

import pandas as pd
import pytest

from ultrasodm.bench.runtime import (
    collect_benchmarks,
    collect_runtime,
    match_benchmark,
    pattern_regex,
    read_benchmark,
    runtime_totals,
)
from ultrasodm.core.errors import DataError

HEADER = "s\th:m:s\tmax_rss\tmax_vms\tmax_uss\tmax_pss\tio_in\tio_out\tmean_load\tcpu_time\n"
PATTERNS = {
    "train_model": "benchmarks/models/{variant}/seed{seed}/train.tsv",
    "predict_scans": "benchmarks/predictions/{variant}/seed{seed}/{split}.tsv",
    "precompute_flow": "benchmarks/flow/{split}.tsv",
    "pretrain_contrastive": "benchmarks/contrastive/encoder.tsv",
}
CONSTRAINTS = {"variant": ["ultrasodm", "linear"], "seed": ["0", "1"], "split": ["train", "val", "test"]}


def write_tsv(path, rows, mtime=None):
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(HEADER + "".join("\t".join(map(str, r)) + "\n" for r in rows))
    if mtime is not None:
        os.utime(path, (mtime, mtime))


def test_pattern_regex_respects_constraints_and_own_regex():
    rx = pattern_regex("benchmarks/models/{variant}/seed{seed}/train.tsv", CONSTRAINTS)
    assert rx.match("benchmarks/models/ultrasodm/seed1/train.tsv").groupdict() == {"variant": "ultrasodm", "seed": "1"}
    assert rx.match("benchmarks/models/removed_variant/seed1/train.tsv") is None
    assert rx.match("benchmarks/models/ultrasodm/seed7/train.tsv") is None
    own = pattern_regex(r"b/{n,\d+}/{n}.tsv")
    assert own.match("b/12/12.tsv") and not own.match("b/12/13.tsv") and not own.match("b/x/x.tsv")
    assert match_benchmark("benchmarks/flow/test.tsv", PATTERNS, CONSTRAINTS) == ("precompute_flow", {"split": "test"})
    assert match_benchmark("benchmarks/other.tsv", PATTERNS, CONSTRAINTS) is None


def test_read_benchmark_means_time_and_maxes_memory(tmp_path):
    p = tmp_path / "b.tsv"
    write_tsv(
        p,
        [
            [10.0, "0:00:10", 500.5, 900, 400, 450, 1, 2, 90, 9.0],
            [20.0, "0:00:20", 700.0, 900, 400, 450, 1, 2, 95, 19.0],
        ],
    )
    assert read_benchmark(p) == {"s": 15.0, "max_rss_mb": 700.0, "cpu_time_s": 14.0, "repeats": 2}
    write_tsv(p, [[3.0, "0:00:03", "NA", "NA", "NA", "NA", "NA", "NA", "NA", "NA"]])
    r = read_benchmark(p)
    assert r["s"] == 3.0 and r["max_rss_mb"] != r["max_rss_mb"]  # NaN when Snakemake could not measure
    (tmp_path / "bad.tsv").write_text("not\ta benchmark\n")
    with pytest.raises(DataError, match="bad.tsv: not a Snakemake benchmark file"):
        read_benchmark(tmp_path / "bad.tsv")


def test_collect_table_totals_and_outputs(tmp_path):
    b = tmp_path / "benchmarks"
    t0 = 1_700_000_000
    write_tsv(b / "flow/train.tsv", [[30, "0:00:30", 300, 0, 0, 0, 0, 0, 0, 29]], mtime=t0 + 30)
    write_tsv(b / "models/ultrasodm/seed0/train.tsv", [[100, "0:01:40", 1200, 0, 0, 0, 0, 0, 0, 99]], mtime=t0 + 130)
    write_tsv(b / "models/linear/seed0/train.tsv", [[2, "0:00:02", 400, 0, 0, 0, 0, 0, 0, 1]], mtime=t0 + 40)
    write_tsv(b / "models/old_variant/seed0/train.tsv", [[50, "0:00:50", 1, 0, 0, 0, 0, 0, 0, 1]], mtime=t0)
    write_tsv(b / "contrastive/encoder.tsv", [[8, "0:00:08", 500, 0, 0, 0, 0, 0, 0, 7]], mtime=t0 + 20)
    table, skipped = collect_benchmarks(b, PATTERNS, CONSTRAINTS, base=tmp_path)
    assert skipped == ["benchmarks/models/old_variant/seed0/train.tsv"]
    assert list(table["rule"]) == ["precompute_flow", "pretrain_contrastive", "train_model", "train_model"]
    assert list(table["wildcards"]) == ["split=train", "", "variant=linear, seed=0", "variant=ultrasodm, seed=0"]
    totals = runtime_totals(table, budget_s=1800)
    assert totals["sum_s"] == 140 and totals["span_s"] == pytest.approx(130)  # t0 .. t0+130
    assert totals["within_budget"] and runtime_totals(table, budget_s=100)["within_budget"] is False
    # training = the pose networks and the contrastive encoder, each rule's part kept apart
    assert totals["training_s"] == 110 and totals["training_share"] == pytest.approx(110 / 140)
    assert totals["training_by_rule"] == {"train_model": 102, "pretrain_contrastive": 8}
    assert runtime_totals(table, training_rules=["precompute_flow"])["training_share"] == pytest.approx(30 / 140)
    speed = {
        "python_loop_s": 0.1,
        "numpy_matmul_s": 0.2,
        "torch_conv_s": 0.3,
        "import_torch_s": 4.0,
        "machine": {"cpu": "Test CPU"},
    }
    (tmp_path / "speed.json").write_text(json.dumps(speed))

    results = tmp_path / "results"
    for rel, size in {
        "cache/train.h5": 2_000_000,
        "cache/val.h5": 500_000,
        "flow/a/b.h5": 1_000_000,
        "note.txt": 10,
    }.items():
        (results / rel).parent.mkdir(parents=True, exist_ok=True)
        (results / rel).write_bytes(b"\0" * size)
    out = {k: tmp_path / f"runtime.{k}" for k in ("csv", "md", "png", "pdf", "json")}
    collect_runtime(
        b,
        PATTERNS,
        CONSTRAINTS,
        out["csv"],
        out["md"],
        out["png"],
        out["pdf"],
        out["json"],
        budget_s=1800,
        base=tmp_path,
        machine_speed_path=tmp_path / "speed.json",
        disk_root="results",
    )
    csv = pd.read_csv(out["csv"])
    assert list(csv.columns) == ["rule", "wildcards", "s", "max_rss_mb", "cpu_time_s"] and len(csv) == 4
    md = out["md"].read_text()
    assert "| train_model | 2 | 102.0 |" in md and "within budget" in md and "left out" in md
    assert "- training (train_model 102 s, pretrain_contrastive 8 s): 110 s, 79 % of the summed job time" in md
    assert "machine-speed reference (this run, one thread, Test CPU): Python loop 0.100 s" in md
    assert "`import torch` 4.00 s" in md
    per_rule = json.loads(out["json"].read_text())["per_rule"]
    assert per_rule[0]["rule"] == "train_model" and per_rule[0]["max_rss_mb"] == 1200
    assert out["png"].stat().st_size > 5_000
    # the bytes on disk of each stage of results/, largest first, the files at its top under "."
    assert "| `results/cache` | 2.5 |" in md and "| `results/.` | 0.0 |" in md and "| total | 3.5 |" in md
    assert md.index("`results/cache`") < md.index("`results/flow`")
    disk = json.loads(out["json"].read_text())["disk_bytes"]
    assert disk == {"root": "results", "folders": {"cache": 2_500_000, "flow": 1_000_000, ".": 10}}


def test_machine_speed_reference_times_fixed_workloads(tmp_path):
    from ultrasodm.bench.machine import measure_machine_speed, speed_line

    record = measure_machine_speed(tmp_path / "speed.json", repeats=1)
    assert json.loads((tmp_path / "speed.json").read_text()) == record
    for key in ("python_loop_s", "numpy_matmul_s", "torch_conv_s", "import_torch_s"):
        assert 0 < record[key] < 120, key
    assert record["threads"] == 1 and record["machine"]["logical_cpus"] >= 1
    assert "numpy matmul" in speed_line(record)
